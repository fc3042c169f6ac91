"""The safety shield from Python (python/thinkproprio/shield.py) against the CLI's check-path --json, exactly, on
analytic scenes; the motion model from a converted model's metadata; misuse; one scene shared by two threads.
Run by ctest (CMakeLists.txt: python_shield) with THINKPROPRIO_LIBRARY, TP_CLI, TP_SOURCE_DIR and TP_TMP set."""
import ctypes
import json
import os
import subprocess
import sys
import tempfile
import threading
import unittest

import numpy as np

SRC = os.environ["TP_SOURCE_DIR"]
sys.path.insert(0, os.path.join(SRC, "python"))
import thinkproprio  # noqa: E402
import thinkproprio.shield as shield  # noqa: E402

CLI = os.environ["TP_CLI"]
TMP = tempfile.mkdtemp(prefix="python-shield.", dir=os.environ.get("TP_TMP"))

# A 1 mm wall at x = 0.1 and a post, inside a workspace that ends at z = 0.9 (as tests/shield_cli_test.cpp's).
SCENE = os.path.join(TMP, "scene.json")
with open(SCENE, "w") as f:
    json.dump({"workspace": {"min": [-0.5, -0.5, 0], "max": [0.5, 0.5, 0.9]},
               "obstacles": [{"name": "wall", "type": "box", "size": [0.001, 1, 1], "position": [0.1, 0, 0.5]},
                             {"name": "post", "type": "cylinder", "radius": 0.03, "height": 0.4,
                              "position": [0, 0.12, 0.5], "rotation": [0.3, 0, 0]}]}, f)
PROPRIO = [0, 0, 0.5, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, -1]


def sh(args):
    r = subprocess.run(args, capture_output=True, text=True)
    if r.returncode != 0:
        raise AssertionError("%s failed (%d): %s %s" % (args, r.returncode, r.stdout, r.stderr))
    return r.stdout


def chunk(row, n=10):
    return np.array([row] * n, dtype=np.float32)


def check_path(proprio, actions, cli_args):
    path = os.path.join(TMP, "chunk.json")
    with open(path, "w") as f:
        json.dump(actions.tolist(), f)
    return json.loads(sh([CLI, "check-path", "--scene", SCENE, "--proprio", ",".join(repr(float(v)) for v in proprio),
                          "--actions", path, "--json"] + cli_args))


class AgainstTheCli(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.scene = shield.Scene(SCENE)

    def test_struct_layouts_match_the_c_compiler(self):
        prog = os.path.join(TMP, "shield_sizes.c")
        with open(prog, "w") as f:
            f.write('#include <stddef.h>\n#include <stdio.h>\n#include "thinkproprio.h"\nint main(void) {\n'
                    'printf("%zu %zu %zu %zu %zu %zu %zu\\n", sizeof(tp_shield_params), sizeof(tp_shield_step),\n'
                    'sizeof(tp_shield_result), offsetof(tp_shield_params, policy), offsetof(tp_shield_params, tool_size),\n'
                    'offsetof(tp_shield_step, orientation), offsetof(tp_shield_result, steps));\nreturn 0; }\n')
        exe = os.path.join(TMP, "shield_sizes")
        sh(["cc", "-std=c99", "-I", os.path.join(SRC, "include"), prog, "-o", exe])
        want = [int(v) for v in sh([exe]).split()]
        got = [ctypes.sizeof(shield._ShieldParams), ctypes.sizeof(shield._ShieldStep),
               ctypes.sizeof(shield._ShieldResult), shield._ShieldParams.policy.offset,
               shield._ShieldParams.tool_size.offset, shield._ShieldStep.orientation.offset,
               shield._ShieldResult.steps.offset]
        self.assertEqual(got, want)

    def test_default_params_are_calvins(self):
        p = shield.default_params()
        self.assertEqual(p["position_index"], (0, 1, 2))
        self.assertEqual(p["orientation_index"], (3, 4, 5))
        self.assertEqual((p["translation_scale"], p["rotation_scale"], p["frame"]), (0.02, 0.05, "world"))
        self.assertEqual((p["gripper_action_index"], p["gripper_state_index"]), (6, 14))
        self.assertEqual((p["tool_shape"], p["tool_size"][0], p["policy"]), ("sphere", 0.05, "report"))
        self.assertTrue(p["check_swept"])

    def test_verdicts_equal_check_path_json(self):
        self.assertEqual(self.scene.obstacle_names, ["wall", "post"])
        turning = chunk([1, 0.4, 0, 0.5, -0.3, 1, 1])
        turning[5:, 6] = -1
        cases = [
            # (proprio, chunk, Python parameters, the same for check-path)
            (PROPRIO, chunk([1, 0, 0, 0, 0, 0, 1]), {"tool_size": (0.01,), "policy": "truncate"},
             ["--tool", "sphere:0.01", "--policy", "truncate"]),
            (PROPRIO, turning, {"tool_shape": "box", "tool_size": (0.08, 0.02, 0.1), "tool_offset": (0, 0, 0.03),
                                "frame": "tool", "policy": "stop"},
             ["--tool", "box:0.08,0.02,0.1", "--tool-offset", "0,0,0.03", "--frame", "tool", "--policy", "stop"]),
            ([0, 0, 0.78] + PROPRIO[3:], chunk([0.2, 0.1, 1, 0, 0, 0, 1]), {"tool_shape": "capsule",
             "tool_size": (0.02, 0.06), "clearance": 0.005, "check_swept": False},
             ["--tool", "capsule:0.02,0.06", "--clearance", "0.005", "--no-swept"]),
            (PROPRIO, chunk([-0.1, 0.5, 0, 0, 0, 0, 1]), {"translation_scale": 0.03, "orientation_index": None},
             ["--translation-scale", "0.03", "--orientation-index", "none"]),
        ]
        n_unsafe, met = 0, set()
        for proprio, a, params, cli_args in cases:
            with self.subTest(cli_args=cli_args):
                v = self.scene.check(proprio, a, **params)
                want = check_path(proprio, a, cli_args)
                self.assertEqual(v.steps, want["steps"])
                self.assertEqual(v.safe, want["safe"])
                self.assertEqual(v.first_unsafe_step, want["first_unsafe_step"])
                self.assertEqual(v.actions.tolist(), want["actions"])
                self.assertEqual(v.modified, v.actions.tolist() != a.tolist())
                n_unsafe += not v.safe
                met |= {s["obstacle"] for s in v.steps if s["collision"]}
                met |= {"workspace" for s in v.steps if s["outside_workspace"]}
        self.assertEqual(n_unsafe, len(cases))  # every case meets something: both obstacles and the workspace
        self.assertEqual(met, {"wall", "post", "workspace"})

    def test_the_first_case_in_numbers(self):
        # The wall case of tests/shield_cli_test.cpp: first unsafe at step 4 (x = 0.10), step 5 by its sweep only;
        # truncate holds step 3's gripper command.
        a = chunk([1, 0, 0, 0, 0, 0, 1])
        v = self.scene.check(PROPRIO, a, tool_size=(0.01,), policy="truncate")
        self.assertEqual(v.first_unsafe_step, 4)
        self.assertEqual(v.steps[4]["obstacle"], "wall")
        self.assertAlmostEqual(v.steps[4]["depth"], 0.0105, delta=1e-9)
        self.assertTrue(v.steps[5]["swept_only"])
        self.assertTrue((v.actions[4:, :6] == 0).all() and (v.actions[:4] == a[:4]).all())
        self.assertTrue(v.modified)
        self.assertTrue((a == chunk([1, 0, 0, 0, 0, 0, 1])).all())  # the caller's array is not touched

    def test_one_scene_shared_by_two_threads(self):
        a = chunk([1, 0.3, -0.2, 0.2, 0, 0.1, 1])
        starts = [[0.02 * i, 0.01 * i, 0.5] + PROPRIO[3:] for i in range(-4, 4)]
        want = [self.scene.check(q, a, policy="truncate") for q in starts]
        errors = []

        def work():
            try:
                for _ in range(20):
                    for q, w in zip(starts, want):
                        v = self.scene.check(q, a, policy="truncate")
                        if v.steps != w.steps or v.actions.tolist() != w.actions.tolist():
                            errors.append("differs")
            except Exception as e:  # noqa: BLE001 (reported by the test)
                errors.append(repr(e))

        threads = [threading.Thread(target=work) for _ in range(2)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        self.assertEqual(errors, [])


class FromAModel(unittest.TestCase):
    def test_motion_model_from_the_metadata(self):
        ckpt = os.path.join(TMP, "tiny.safetensors")
        sh([CLI, "synth", "--config", "tiny", "--seed", "5", "--out", ckpt])
        motion = os.path.join(TMP, "motion.json")
        with open(motion, "w") as f:
            json.dump({"translation_scale": 0.01, "frame": "tool", "gripper_state_index": None}, f)
        gguf = os.path.join(TMP, "motion.gguf")
        sh([CLI, "convert", ckpt, "--out", gguf, "--motion", motion, "--quiet",
            "--tokenizer", os.path.join(SRC, "tests", "data", "florence2", "tokenizer.json")])
        with thinkproprio.Model(gguf) as model:
            p = shield.default_params(model)
            self.assertEqual((p["translation_scale"], p["frame"], p["gripper_state_index"]), (0.01, "tool", None))
            self.assertEqual(p["rotation_scale"], 0.05)  # not in the file: the default
            scene = shield.Scene(SCENE)
            a = chunk([1, 0, 0, 0, 0, 0, 1])
            self.assertEqual(scene.check(PROPRIO, a, model=model, tool_size=(0.01,)).first_unsafe_step, 8)
            # The keyword arguments still win over the model's.
            self.assertEqual(scene.check(PROPRIO, a, model=model, tool_size=(0.01,), translation_scale=0.02,
                                         frame="world").first_unsafe_step, 4)


class Misuse(unittest.TestCase):
    def test_bad_scene_files_raise_naming_the_obstacle_and_field(self):
        bad = os.path.join(TMP, "bad.json")
        with open(bad, "w") as f:
            f.write('{"obstacles": [{"name": "post", "type": "cylinder", "radius": 0.1, "height": -1}]}')
        with self.assertRaises(thinkproprio.Error) as e:
            shield.Scene(bad)
        self.assertEqual(e.exception.status, thinkproprio.ERR_INPUT)
        for needle in ("bad.json", "obstacle 'post'", "'height'"):
            self.assertIn(needle, e.exception.message)
        with self.assertRaises(thinkproprio.Error) as e:
            shield.Scene(os.path.join(TMP, "no-such-scene.json"))
        self.assertIn("no-such-scene.json", e.exception.message)

    def test_bad_arguments_and_inputs(self):
        scene = shield.Scene(SCENE)
        a = chunk([1, 0, 0, 0, 0, 0, 1])
        with self.assertRaisesRegex(ValueError, "shape"):
            scene.check(PROPRIO, a[0])
        with self.assertRaisesRegex(ValueError, "shape"):
            scene.check(PROPRIO, chunk([1, 0, 0, 0, 0, 0, 1], n=65))
        with self.assertRaisesRegex(TypeError, "unknown parameter polcy"):
            scene.check(PROPRIO, a, polcy="stop")
        with self.assertRaisesRegex(ValueError, "policy: 'halt' is not one of report, truncate, stop"):
            scene.check(PROPRIO, a, policy="halt")
        with self.assertRaisesRegex(ValueError, "tool_shape"):
            scene.check(PROPRIO, a, tool_shape="cone")
        with self.assertRaises(thinkproprio.Error) as e:  # the C API's checks: a negative radius
            scene.check(PROPRIO, a, tool_size=(-0.1,))
        self.assertEqual(e.exception.status, thinkproprio.ERR_INVALID_ARGUMENT)
        with self.assertRaises(thinkproprio.Error) as e:  # proprio[14] is needed by the default mapping
            scene.check(PROPRIO[:9], a)
        self.assertEqual(e.exception.status, thinkproprio.ERR_INVALID_ARGUMENT)
        self.assertIn("gripper_state_index = 14", e.exception.message)
        q = list(PROPRIO)
        q[1] = float("nan")
        with self.assertRaises(thinkproprio.Error) as e:
            scene.check(q, a)
        self.assertEqual(e.exception.status, thinkproprio.ERR_INPUT)
        self.assertIn("proprio[1]", e.exception.message)
        a[3, 4] = np.inf
        with self.assertRaises(thinkproprio.Error) as e:
            scene.check(PROPRIO, a)
        self.assertIn("actions[3][4]", e.exception.message)
        scene.close()
        with self.assertRaisesRegex(ValueError, "closed"):
            scene.check(PROPRIO, chunk([1, 0, 0, 0, 0, 0, 1]))


if __name__ == "__main__":
    unittest.main(verbosity=2)
