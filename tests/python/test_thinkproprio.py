"""The Python module (python/thinkproprio) against the C API (examples/predict.c) and the CLI (thinkproprio run
--json), bitwise, on the golden case synth-tiny-224-0's inputs; strided views, batches, misuse and two threads.
Run by ctest (CMakeLists.txt: python_module) with THINKPROPRIO_LIBRARY, TP_CLI, TP_EXAMPLE_PREDICT, TP_SOURCE_DIR and
TP_TMP set."""
import ctypes
import json
import os
import re
import subprocess
import sys
import tempfile
import threading
import unittest

import numpy as np

SRC = os.environ["TP_SOURCE_DIR"]
sys.path.insert(0, os.path.join(SRC, "python"))
import thinkproprio  # noqa: E402

CLI = os.environ["TP_CLI"]
PREDICT_C = os.environ["TP_EXAMPLE_PREDICT"]
GOLDEN = os.path.join(SRC, "tests", "data", "golden", "synth-tiny-224-0")
TMP = tempfile.mkdtemp(prefix="python-module.", dir=os.environ.get("TP_TMP"))


def sh(args, env=None):
    r = subprocess.run(args, capture_output=True, text=True, env=env)
    if r.returncode != 0:
        raise AssertionError("%s failed (%d): %s %s" % (args, r.returncode, r.stdout, r.stderr))
    return r.stdout


def write_ppm(path, rgb):
    h, w, _ = rgb.shape
    with open(path, "wb") as f:
        f.write(b"P6\n%d %d\n255\n" % (w, h) + np.ascontiguousarray(rgb).tobytes())


class Golden:
    """The golden case's model (synth + convert at f32, as policy_golden_test makes it) and inputs."""

    def __init__(self):
        meta = json.load(open(os.path.join(GOLDEN, "meta.json")))
        ckpt = os.path.join(TMP, "synth.safetensors")
        sh([CLI] + [ckpt if a == "<path>" else a for a in meta["synth_args"]])
        self.model_path = os.path.join(TMP, "model-f32.gguf")
        sh([CLI, "convert", ckpt, "--out", self.model_path, "--type", "f32", "--embed-type", "f32", "--quiet",
            "--tokenizer", os.path.join(SRC, "tests", "data", "florence2", "tokenizer.json")])
        self.static = np.load(os.path.join(GOLDEN, "static_u8.npy"))
        self.gripper = np.load(os.path.join(GOLDEN, "gripper_u8.npy"))
        self.noise_path = os.path.join(GOLDEN, "noise.npy")
        self.noise = np.load(self.noise_path)
        self.instruction = meta["instruction"]
        self.proprio = [float(v) for v in meta["proprio"]]
        self.static_ppm = os.path.join(TMP, "static.ppm")
        self.gripper_ppm = os.path.join(TMP, "gripper.ppm")
        write_ppm(self.static_ppm, self.static)
        write_ppm(self.gripper_ppm, self.gripper)
        self.proprio_text = ",".join(repr(v) for v in self.proprio)


G = None


def setUpModule():
    global G
    G = Golden()


def parse_predict(out):
    """examples/predict.c's (and predict.py's) output: a header, the rows, "kept N visual tokens: ..."."""
    lines = out.strip().split("\n")
    rows = [[np.float32(float(v)) for v in l.split()] for l in lines[1:-1]]
    kept = [int(v) for v in lines[-1].split(":", 1)[1].split()]
    return np.array(rows, dtype=np.float32), kept


class AgainstCApiAndCli(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.model = thinkproprio.Model(G.model_path)
        cls.ctx = cls.model.context(threads=2)

    def test_struct_layouts_match_the_c_compiler(self):
        prog = os.path.join(TMP, "sizes.c")
        with open(prog, "w") as f:
            f.write('#include <stddef.h>\n#include <stdio.h>\n#include "thinkproprio.h"\nint main(void) {\n'
                    'printf("%zu %zu %zu %zu %zu %zu %zu %zu\\n", sizeof(tp_image), sizeof(tp_observation),\n'
                    'sizeof(tp_context_params), sizeof(tp_result), offsetof(tp_observation, seed),\n'
                    'offsetof(tp_context_params, abort_callback_data), offsetof(tp_result, ms_total),\n'
                    'sizeof(tp_model_params));\n'
                    'return 0; }\n')
        exe = os.path.join(TMP, "sizes")
        sh(["cc", "-std=c99", "-I", os.path.join(SRC, "include"), prog, "-o", exe])
        want = [int(v) for v in sh([exe]).split()]
        m = thinkproprio
        got = [ctypes.sizeof(m._Image), ctypes.sizeof(m._Observation), ctypes.sizeof(m._ContextParams),
               ctypes.sizeof(m._Result), m._Observation.seed.offset, m._ContextParams.abort_callback_data.offset,
               m._Result.ms_total.offset, ctypes.sizeof(m._ModelParams)]
        self.assertEqual(got, want)

    def test_model_queries(self):
        self.assertEqual((self.model.action_window, self.model.action_dim, self.model.proprio_dim), (10, 7, 15))
        self.assertEqual(self.model.image_size, 224)
        self.assertEqual(self.model.max_kept_tokens, 100)
        self.assertGreater(self.model.vocab_size, 50000)
        self.assertEqual(self.model.meta("general.architecture"), "thinkproprio")
        self.assertIsNone(self.model.meta("no.such.key"))
        self.assertIn("general.architecture", self.model.meta_keys())
        cmake = open(os.path.join(SRC, "CMakeLists.txt")).read()
        self.assertEqual(thinkproprio.version(), re.search(r"project\(thinkproprio VERSION ([0-9.]+)", cmake).group(1))
        self.assertIn("isa=", thinkproprio.system_info())

    def test_seeded_predict_equals_the_c_example_bitwise(self):
        r = self.ctx.predict(G.static, G.gripper, G.instruction, G.proprio, seed=7)
        c_actions, c_kept = parse_predict(sh([PREDICT_C, G.model_path, G.static_ppm, G.gripper_ppm, G.instruction,
                                              G.proprio_text, "7"]))
        np.testing.assert_array_equal(r.actions, c_actions)
        self.assertEqual(r.actions.dtype, np.float32)
        self.assertEqual(r.actions.shape, (10, 7))
        self.assertEqual(r.kept["union"].tolist(), c_kept)

    def test_golden_noise_predict_equals_the_cli_bitwise(self):
        r = self.ctx.predict(G.static, G.gripper, G.instruction, G.proprio, noise=G.noise)
        j = json.loads(sh([CLI, "run", G.model_path, "--static", G.static_ppm, "--gripper", G.gripper_ppm,
                           "--instruction", G.instruction, "--proprio", G.proprio_text, "--noise", G.noise_path,
                           "--json"]))
        np.testing.assert_array_equal(r.actions, np.array(j["actions"], dtype=np.float32))
        np.testing.assert_array_equal(r.actions_preclamp, np.array(j["actions_preclamp"], dtype=np.float32))
        self.assertEqual(r.kept["instruction"].tolist(), j["kept"]["lang"])
        self.assertEqual(r.kept["proprio"].tolist(), j["kept"]["prop"])
        self.assertEqual(r.kept["union"].tolist(), j["kept"]["union"])
        self.assertEqual(r.token_ids.tolist(), j["token_ids"])
        self.assertEqual(r.proprio_ids.tolist(), j["proprio_ids"])
        self.assertEqual(r.n_encoder_tokens, j["n_encoder_tokens"])
        self.assertEqual(r.nfe, 4)
        self.assertEqual(set(r.timings_ms), set(j["timings_ms"]))
        # the golden case's recorded selection (from the float64 reference)
        meta = json.load(open(os.path.join(GOLDEN, "meta.json")))
        self.assertEqual(len(r.kept["union"]), meta["counts"]["union"])

    def test_module_run_mirrors_the_cli_run_json(self):
        args = ["run", G.model_path, "--static", G.static_ppm, "--gripper", G.gripper_ppm, "--instruction",
                G.instruction, "--proprio", G.proprio_text, "--seed", "3", "--json"]
        env = dict(os.environ, PYTHONPATH=os.path.join(SRC, "python"))
        py = json.loads(sh([sys.executable, "-m", "thinkproprio"] + args, env=env))
        cli = json.loads(sh([CLI] + args))
        for k in ("actions", "actions_preclamp", "kept", "token_ids", "proprio_ids", "n_encoder_tokens"):
            self.assertEqual(py[k], cli[k], k)
        self.assertEqual(set(py["timings_ms"]), set(cli["timings_ms"]))

    def test_strided_and_copied_views_give_the_same_chunk(self):
        want = self.ctx.predict(G.static, G.gripper, G.instruction, G.proprio, seed=1).actions
        big = np.zeros((240, 250, 3), dtype=np.uint8)
        big[5:229, 9:233] = G.static
        view = big[5:229, 9:233]  # rows 750 bytes apart: passed in place with that stride
        self.assertFalse(view.flags["C_CONTIGUOUS"])
        np.testing.assert_array_equal(self.ctx.predict(view, G.gripper, G.instruction, G.proprio, seed=1).actions, want)
        flipped = np.ascontiguousarray(G.gripper[::-1])[::-1]  # negative row stride: copied
        np.testing.assert_array_equal(self.ctx.predict(G.static, flipped, G.instruction, G.proprio, seed=1).actions, want)
        chw = np.ascontiguousarray(G.static.transpose(2, 0, 1)).transpose(1, 2, 0)  # planar: copied
        np.testing.assert_array_equal(self.ctx.predict(chw, G.gripper, G.instruction, G.proprio, seed=1).actions, want)

    def test_batch_equals_single_predicts(self):
        seeds = [0, 5, 9]
        singles = [self.ctx.predict(G.static, G.gripper, G.instruction, G.proprio, seed=s) for s in seeds]
        batch = self.ctx.predict_batch([G.static] * 3, [G.gripper] * 3, [G.instruction] * 3, [G.proprio] * 3,
                                       seeds=seeds)
        self.assertEqual(len(batch), 3)
        for a, b in zip(singles, batch):
            np.testing.assert_array_equal(a.actions, b.actions)
            np.testing.assert_array_equal(a.actions_preclamp, b.actions_preclamp)
            self.assertEqual(a.kept["union"].tolist(), b.kept["union"].tolist())
        self.assertFalse(np.array_equal(batch[0].actions, batch[1].actions))

    def test_two_threads_with_two_contexts_on_one_model_give_the_serial_results(self):
        seeds = list(range(6))
        serial = [self.ctx.predict(G.static, G.gripper, G.instruction, G.proprio, seed=s).actions for s in seeds]
        got = [None] * 6
        errors = []

        def work(t):
            try:
                with self.model.context(threads=1 + t) as ctx:
                    for i in range(t, 6, 2):
                        got[i] = ctx.predict(G.static, G.gripper, G.instruction, G.proprio, seed=seeds[i]).actions
            except Exception as e:  # reported below, not lost in the thread
                errors.append(e)

        threads = [threading.Thread(target=work, args=(t,)) for t in range(2)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        self.assertEqual(errors, [])
        for i in range(6):
            np.testing.assert_array_equal(got[i], serial[i], "observation %d" % i)


class Misuse(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.model = thinkproprio.Model(G.model_path)
        cls.ctx = cls.model.context()

    def predict(self, static=None, gripper=None, proprio=None, **kw):
        return self.ctx.predict(G.static if static is None else static, G.gripper if gripper is None else gripper,
                                G.instruction, G.proprio if proprio is None else proprio, **kw)

    def test_wrong_dtype_and_shape(self):
        with self.assertRaisesRegex(TypeError, "static: expected dtype uint8, got float32"):
            self.predict(static=G.static.astype(np.float32))
        with self.assertRaisesRegex(ValueError, r"gripper: expected an H x W x 3 \(RGB\) array, got shape \(224, 224, 4\)"):
            self.predict(gripper=np.zeros((224, 224, 4), dtype=np.uint8))
        with self.assertRaisesRegex(TypeError, "static: expected a numpy array"):
            self.predict(static=[[1, 2, 3]])
        with self.assertRaisesRegex(ValueError, "noise: expected 70 values"):
            self.predict(noise=np.zeros(69, dtype=np.float32))

    def test_library_errors_carry_the_status_and_message(self):
        with self.assertRaises(thinkproprio.Error) as e:
            self.predict(static=np.zeros((224, 200, 3), dtype=np.uint8))
        self.assertEqual(e.exception.status, thinkproprio.ERR_INPUT)
        self.assertIn("static image: image is 200x224 px; the model needs a square image", str(e.exception))
        bad = list(G.proprio)
        bad[4] = float("nan")
        with self.assertRaises(thinkproprio.Error) as e:
            self.predict(proprio=bad)
        self.assertEqual(e.exception.status, thinkproprio.ERR_INPUT)
        self.assertIn("index 4", e.exception.message)
        with self.assertRaises(thinkproprio.Error) as e:
            self.predict(proprio=bad[:3])
        self.assertIn("proprio", e.exception.message)
        missing = os.path.join(TMP, "no-such-model.gguf")
        with self.assertRaises(thinkproprio.Error) as e:
            thinkproprio.Model(missing)
        self.assertEqual(e.exception.status, thinkproprio.ERR_FILE_NOT_FOUND)
        self.assertIn(missing, e.exception.message)
        self.assertIn("file not found", str(e.exception))
        # the context is still usable after errors
        self.assertEqual(self.predict(seed=2).actions.shape, (10, 7))

    def test_non_finite_never_comes_back_as_actions(self):
        # regression (issue 14): 3e38 in the noise made every action NaN, returned as a success
        z = np.array(G.noise, dtype=np.float32).copy().reshape(-1)
        z[12] = 3e38
        with self.assertRaises(thinkproprio.Error) as e:
            self.predict(noise=z)
        self.assertEqual(e.exception.status, thinkproprio.ERR_INPUT)
        self.assertIn("noise: value at index 12", e.exception.message)
        # a NaN in one encoder weight: ERR_NONFINITE naming the first stage that produced one
        info = json.loads(sh([CLI, "inspect", G.model_path, "--json"]))
        t = next(t for t in info["tensors"] if t["name"] == "t.blk.0.ffn_up.weight")
        self.assertEqual(t["type"], "f32")
        data = bytearray(open(G.model_path, "rb").read())
        at = info["data_offset"] + t["offset"] + 40
        data[at:at + 4] = np.array([np.nan], dtype=np.float32).tobytes()
        bad = os.path.join(TMP, "nan-weight.gguf")
        with open(bad, "wb") as f:
            f.write(bytes(data))
        ctx = thinkproprio.Model(bad).context()
        with self.assertRaises(thinkproprio.Error) as e:
            ctx.predict(G.static, G.gripper, G.instruction, G.proprio)
        self.assertEqual(e.exception.status, thinkproprio.ERR_NONFINITE)
        self.assertIn("in the encoder output", e.exception.message)
        self.assertIn("no actions were produced", e.exception.message)

    def test_verify_names_a_changed_tensor(self):
        thinkproprio.Model(G.model_path, verify=True).close()  # convert stored the checksums; intact file loads
        info = json.loads(sh([CLI, "inspect", G.model_path, "--json"]))
        t = info["tensors"][len(info["tensors"]) // 2]
        data = bytearray(open(G.model_path, "rb").read())
        data[info["data_offset"] + t["offset"] + t["bytes"] // 2] ^= 0x04
        bad = os.path.join(TMP, "flipped.gguf")
        with open(bad, "wb") as f:
            f.write(bytes(data))
        thinkproprio.Model(bad).close()  # verify is opt-in
        with self.assertRaises(thinkproprio.Error) as e:
            thinkproprio.Model(bad, verify=True)
        self.assertEqual(e.exception.status, thinkproprio.ERR_CORRUPT)
        self.assertIn("tensor '%s'" % t["name"], e.exception.message)

    def test_read_image_rejects_a_broken_ppm(self):
        p = os.path.join(TMP, "short.ppm")
        with open(p, "wb") as f:
            f.write(b"P6\n10 10\n255\n" + b"\0" * 20)
        with self.assertRaisesRegex(ValueError, "short.ppm: not a complete binary PPM"):
            thinkproprio.read_image(p)
        np.testing.assert_array_equal(thinkproprio.read_image(G.static_ppm), G.static)


if __name__ == "__main__":
    unittest.main(verbosity=2)
