#!/usr/bin/env python3
"""The decision logic of scripts/bench_compare.py (`make bench-compare`), without running any engine: each missing
tool is skipped with a reason, an ONNX export that does not compute the reference is refused, the targets table
reports only what was measured, and the tables print with a peer that has no selector. The end-to-end run on the
tiny model is tests/bench_compare_test.cpp."""
import json
import os
import sys
import tempfile
import unittest
from unittest import mock

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, os.path.join(ROOT, "scripts"))
import bench_compare as bc  # noqa: E402

STAGES_MS = {"vision": 500.0, "selector": 0.9, "encoder": 40.0, "action": 45.0, "total": 600.0}


def ours(fmt, **ms):
    m = dict(STAGES_MS, **ms)
    return {"format": fmt, "median_ms": m, "kept": 38, "peak_rss_mib": 1000.0, "actions": [0.0],
            "action_bytes": 1e9, "kernels": "avx512bf16"}


def peer(name, **ms):
    m = {k: 3 * v for k, v in STAGES_MS.items()}
    m.update(ms)
    return {"median_ms": m, "kept": 38, "peak_rss_mib": 2000.0, "action_bytes": 2e9, "peer": name, "threads": 2}


class FakeChild:
    def __init__(self, out, rc=0):
        self.out, self.err, self.rc, self.peak_rss_mib = out, "", rc, 123.0

    def check(self, what):
        return self

    def json(self):
        return json.loads(self.out)


class Skipping(unittest.TestCase):
    def test_torch_missing(self):
        self.assertIn("no python at", bc.torch_available("/nonexistent/python3"))
        self.assertIn("no python at", bc.torch_available(""))

    def test_node_missing(self):
        with tempfile.TemporaryDirectory() as d, mock.patch.object(bc.shutil, "which", lambda name: None):
            pkg, why = bc.ort_package(d, True)
        self.assertIsNone(pkg)
        self.assertEqual(why, "node not found on PATH")

    def test_package_not_installed_without_install(self):
        with tempfile.TemporaryDirectory() as d, mock.patch.object(bc.shutil, "which", lambda name: "/usr/bin/" + name):
            pkg, why = bc.ort_package(d, False)
        self.assertIsNone(pkg)
        self.assertIn("onnxruntime-node is not installed", why)

    def test_npm_missing(self):
        which = lambda name: None if name == "npm" else "/usr/bin/" + name
        with tempfile.TemporaryDirectory() as d, mock.patch.object(bc.shutil, "which", which):
            pkg, why = bc.ort_package(d, True)
        self.assertIsNone(pkg)
        self.assertEqual(why, "npm not found on PATH")

    def test_openblas_without_apt(self):
        with tempfile.TemporaryDirectory() as d, mock.patch.object(bc.shutil, "which", lambda name: None):
            lib, why = bc.openblas_dir(d)
        self.assertIsNone(lib)
        self.assertEqual(why, "apt-get / dpkg not found")

    def test_unknown_format_and_peer(self):
        with tempfile.TemporaryDirectory() as d:
            os.makedirs(os.path.join(d, "bin"))
            open(os.path.join(d, "bin", "thinkproprio"), "w").close()
            with self.assertRaises(SystemExit) as e:
                bc.main(["--build", d, "--formats", "f32,int3"])
            self.assertIn("unknown format int3", str(e.exception))
            with self.assertRaises(SystemExit) as e:
                bc.main(["--build", d, "--peers", "tensorflow"])
            self.assertIn("unknown peer tensorflow", str(e.exception))
        with self.assertRaises(SystemExit) as e:
            bc.main(["--build", "/nonexistent-build"])
        self.assertIn("not found (build first", str(e.exception))


class OnnxChecks(unittest.TestCase):
    def result(self, token_diff):
        chk = {"visual_tokens": {"max_abs_diff": token_diff, "ref_max_abs": 20.0},
               "encoder_output": {"max_abs_diff": 1e-6, "ref_max_abs": 3.0},
               "actions": {"max_abs_diff": 2e-6, "ref_max_abs": 1.0}}
        return json.dumps({"median_ms": {"vision": 1.0, "encoder": 1.0, "action": 1.0, "total": 3.0}, "kept": 38,
                           "onnxruntime": "1.31.1", "max_abs_diff_vs_torch_f32": 2e-6, "checks_vs_torch_f32": chk})

    def test_matching_export_is_timed(self):
        with mock.patch.object(bc, "Child", lambda *a, **k: FakeChild(self.result(1e-5))):
            r = bc.run_ort("/pkg", "/onnx", 2, 1, 0)
        self.assertIsNone(r["median_ms"]["selector"])  # no selector stage: printed as "-", never as 0
        self.assertEqual(r["kept"], 38)

    def test_wrong_export_is_refused(self):
        # 0.3 against a reference scale of 20: within 1 % would be 0.2
        with mock.patch.object(bc, "Child", lambda *a, **k: FakeChild(self.result(0.3))):
            with self.assertRaises(RuntimeError) as e:
                bc.run_ort("/pkg", "/onnx", 2, 1, 0)
        self.assertIn("visual_tokens", str(e.exception))
        self.assertIn("does not compute the reference", str(e.exception))

    def test_export_never_overwrites_a_foreign_folder(self):
        inputs = {"token_ids": [0, 2], "proprio": "0", "noise": [0.5]}
        with tempfile.TemporaryDirectory() as d:
            ckpt = os.path.join(d, "c.safetensors")
            img = os.path.join(d, "i.png")
            for f in (ckpt, img):
                open(f, "w").close()
            inputs.update(static=img, gripper=img)
            foreign = os.path.join(d, "photos")
            os.makedirs(foreign)
            open(os.path.join(foreign, "keep.jpg"), "w").close()
            with self.assertRaises(RuntimeError) as e:
                bc.ensure_onnx("/nonexistent/python3", ckpt, inputs, foreign, {})
            self.assertIn("not overwriting", str(e.exception))
            self.assertTrue(os.path.exists(os.path.join(foreign, "keep.jpg")))

    def test_key_has_no_paths(self):
        # the same checkpoint and inputs in another tree (a hard link, a copy of the images) give the same key
        with tempfile.TemporaryDirectory() as d:
            a, b = os.path.join(d, "a.png"), os.path.join(d, "b.png")
            for f in (a, b):
                with open(f, "wb") as fh:
                    fh.write(b"\x89PNG same bytes")
            ckpt = os.path.join(d, "c.safetensors")
            open(ckpt, "w").close()
            link = os.path.join(d, "link.safetensors")
            os.link(ckpt, link)
            k1 = bc.onnx_key(ckpt, {"token_ids": [0], "proprio": "0", "noise": [0.25], "static": a, "gripper": a})
            k2 = bc.onnx_key(link, {"token_ids": [0], "proprio": "0", "noise": [0.25], "static": b, "gripper": b})
            self.assertEqual(k1, k2)
            k3 = bc.onnx_key(ckpt, {"token_ids": [0], "proprio": "0", "noise": [0.5], "static": a, "gripper": a})
            self.assertNotEqual(k1, k3)


class Tables(unittest.TestCase):
    def res(self):
        return {"ours": {f: ours(f) for f in ("f32", "bf16", "q8_0")},
                "peers": {"ort-fp32": dict(peer("ort-fp32"), **{"median_ms": dict(peer("ort-fp32")["median_ms"],
                                                                                   selector=None)})},
                "skipped": {}}

    def test_targets_only_what_was_measured(self):
        rows = {text: (measured, met) for text, measured, met in bc.target_rows(self.res())}
        self.assertEqual(rows["thinkproprio bf16 total <= 800 ms"], ("600 ms", True))
        self.assertEqual(rows["thinkproprio f32 action <= 120 ms"], ("45.0 ms", True))
        self.assertEqual(rows["thinkproprio q8_0 selector <= 1 ms"], ("0.90 ms", True))
        self.assertEqual(rows["thinkproprio f32 total at least 1.25x faster than ONNX Runtime fp32"], ("3.00x", True))
        self.assertFalse(any("PyTorch" in t for t in rows))  # not measured: no row, never a guess
        res = self.res()
        res["ours"]["q8_0"]["median_ms"]["action"] = 50.5
        res["peers"]["ort-fp32"]["median_ms"]["total"] = 1000.0
        rows = {text: (measured, met) for text, measured, met in bc.target_rows(res)}
        self.assertEqual(rows["thinkproprio q8_0 action <= 50 ms"], ("50.5 ms", False))
        self.assertEqual(rows["thinkproprio q8_0 total at least 2x faster than ONNX Runtime fp32"], ("1.67x", False))

    def test_tables_print_with_a_peer_without_selector(self):
        peaks = {"results": [{"threads": 2, "f32_fma_gflops": 440.0, "bf16_dot_gflops": 880.0, "int8_dot_gops": 940.0,
                              "read_gbps": 70.0}]}
        work = {s: {"flop": 1e9} for s in ("vision", "selector", "encoder", "action")}
        work.update(action_streamed_bytes_f32=2e9, action_once_bytes_f32=1e8, action_per_step_bytes_f32=4.7e8)
        lines = []
        with mock.patch.object(bc, "log", lines.append):
            bc.print_tables(self.res(), peaks, work, 2)
            bc.print_targets(self.res(), "tiny", 2)
        text = "\n".join(lines)
        self.assertIn("| ONNX Runtime fp32 | 1500 | - | 120 | 135 | 1800 | 38 | 2000 MiB |", text)
        self.assertIn("| ONNX Runtime fp32 | f32 | 3.00 | - | 3.00 | 3.00 | 3.00 | 3.00 |", text)
        self.assertIn("not checked for this run", text)


if __name__ == "__main__":
    unittest.main()
