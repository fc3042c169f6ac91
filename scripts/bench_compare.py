#!/usr/bin/env python3
"""`make bench-compare`: thinkproprio against PyTorch and ONNX Runtime, side by side, on the same model and inputs.

On the full-size synthetic model (`thinkproprio synth --config full --seed 1`, made once and cached in BUILD/full-size
as scripts/full_size.sh does; `--config tiny` uses the tiny one instead), in one run, on the same observation (the demo
images, one instruction, one robot state, the initial noise of seed 0) and thread count, times:
  thinkproprio f32, bf16, q8_0, q4_0   `thinkproprio bench MODEL.gguf --json`, one process per format
  PyTorch fp32                        tests/reference/time_reference.py, Debian's torch 1.13 with Debian's OpenBLAS
                                      (libopenblas0-openmp, unpacked into BUILD/openblas and put first on
                                      LD_LIBRARY_PATH: torch's default netlib BLAS takes minutes per step)
  PyTorch bf16                        the same with every tensor cast to bfloat16 (oneDNN bf16 matrix products);
                                      its selector runs in float32
  ONNX Runtime fp32                   the reference's stages exported with torch.onnx.export
                                      (tests/reference/export_onnx.py, cached; one graph per velocity evaluation,
                                      the runner does the Euler steps), run by onnxruntime-node
                                      (scripts/ort-bench, pinned by its package-lock.json, `npm ci --ignore-scripts`):
                                      intra-op threads = --threads, sequential, spinning off
and prints per stage (vision, selector, encoder, action head, total) the median ms, each peer's ratio to
thinkproprio, achieved GFLOP/s and GB/s against this machine's peaks (`thinkproprio peaks`), kept tokens, peak RSS,
the thread count and the CPU flags. Then the accuracy of each format against f32 over recorded observations
(tests/data/episodes, the committed copy of ../shared/testdata/episodes: max / mean |action error| and how often
the kept set changes).

A peer whose tool is missing (torch, node, the npm package) is skipped with a line saying so, never faked.
Needs only python3 itself; torch is looked for in --torch-python (default /usr/bin/python3).
"""
import argparse
import hashlib
import json
import os
import shlex
import shutil
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
STAGES = ("vision", "selector", "encoder", "action", "total")
FORMATS = ("f32", "bf16", "q8_0", "q4_0")
# conversion of each format: --type (2-D matrices) and --embed-type (the word embedding)
FORMAT_TYPES = {"f32": ("f32", "f32"), "bf16": ("bf16", "bf16"), "q8_0": ("q8_0", "q8_0"), "q4_0": ("q4_0", "q8_0")}
PEERS = ("torch-fp32", "torch-bf16", "ort-fp32")
PEER_LABEL = {"torch-fp32": "PyTorch fp32 (OpenBLAS)", "torch-bf16": "PyTorch bf16 (oneDNN)",
              "ort-fp32": "ONNX Runtime fp32"}
ORT_CHECK_REL = 1e-2  # ONNX Runtime's stage outputs against PyTorch fp32's, relative to max(1, the reference's scale)
PEER_MATCH = {"torch-fp32": "f32", "torch-bf16": "bf16", "ort-fp32": "f32"}  # our format of the same precision


def log(msg):
    print(msg, flush=True)


class Child:
    """A finished child process: exit code, output, wall time and peak RSS (MiB, from wait4)."""

    def __init__(self, cmd, env=None, cwd=None):
        self.cmd = cmd
        with tempfile.TemporaryFile() as out, tempfile.TemporaryFile() as err:
            t = time.perf_counter()
            p = subprocess.Popen(cmd, stdout=out, stderr=err, env=env, cwd=cwd)
            _, status, ru = os.wait4(p.pid, 0)
            p.returncode = os.waitstatus_to_exitcode(status)
            self.wall = time.perf_counter() - t
            self.rc = p.returncode
            self.peak_rss_mib = ru.ru_maxrss / 1024.0
            out.seek(0)
            err.seek(0)
            self.out = out.read().decode("utf-8", "replace")
            self.err = err.read().decode("utf-8", "replace")

    def check(self, what):
        if self.rc != 0:
            tail = "\n".join((self.out + self.err).strip().splitlines()[-15:])
            raise RuntimeError("%s failed (exit %d): %s\n%s" % (what, self.rc, " ".join(map(shlex.quote, self.cmd)), tail))
        return self

    def json(self):
        return json.loads(self.out.strip().splitlines()[-1])


def newer(path, than):
    return os.path.exists(path) and os.path.getmtime(path) >= os.path.getmtime(than)


def file_sha256(path):
    h = hashlib.sha256()
    with open(path, "rb") as f:
        h.update(f.read())
    return h.hexdigest()


def ensure_models(cli, model_dir, config, formats, reconvert=False):
    """The synthetic checkpoint (cached) and one GGUF per format, converted when missing or older than the checkpoint
    (or always, with reconvert: after a change of the converter's output). Pre-packing happens at load, so a GGUF
    made by an older build of the same format version stays valid; a file the runtime cannot load fails `bench`."""
    os.makedirs(model_dir, exist_ok=True)
    name = "full" if config == "full" else "tiny"
    ckpt = os.path.join(model_dir, name + ".safetensors")
    if not os.path.exists(ckpt):
        seed = "1" if config == "full" else "7"
        log("bench-compare: synthesising the %s checkpoint (once; cached in %s)" % (config, model_dir))
        Child([cli, "synth", "--config", config, "--seed", seed, "--out", ckpt]).check("synth")
    tok = os.path.join(ROOT, "tests/data/florence2/tokenizer.json")
    ggufs = {}
    for f in formats:
        t, e = FORMAT_TYPES[f]
        path = os.path.join(model_dir, "%s-%s.gguf" % (name, f))
        if reconvert or not newer(path, ckpt):
            log("bench-compare: converting %s (--type %s --embed-type %s)" % (os.path.basename(path), t, e))
            Child([cli, "convert", ckpt, "--out", path, "--type", t, "--embed-type", e, "--tokenizer", tok,
                   "--quiet"]).check("convert " + f)
        ggufs[f] = path
    return ckpt, ggufs


def machine_state():
    with open("/proc/loadavg") as f:
        load = f.read().split()[:3]
    cpu = "unknown CPU"
    with open("/proc/cpuinfo") as f:
        for line in f:
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    return {"load_average": [float(x) for x in load], "cpu": cpu, "cores": os.cpu_count()}


def torch_available(python):
    if not python or not os.path.exists(python):
        return "no python at %s" % python
    c = Child([python, "-c", "import torch, numpy; print(torch.__version__)"])
    return None if c.rc == 0 else "torch is not importable by %s" % python


def openblas_dir(build):
    """Debian's libopenblas0-openmp unpacked under BUILD/openblas (apt-get download + dpkg -x once)."""
    lib = os.path.join(build, "openblas/root/usr/lib/x86_64-linux-gnu/openblas-openmp")
    if os.path.exists(os.path.join(lib, "libblas.so.3")):
        return lib, None
    d = os.path.join(build, "openblas")
    os.makedirs(d, exist_ok=True)
    if not shutil.which("apt-get") or not shutil.which("dpkg"):
        return None, "apt-get / dpkg not found"
    c = Child(["apt-get", "download", "libopenblas0-openmp"], cwd=d)
    debs = [x for x in os.listdir(d) if x.endswith(".deb")]
    if c.rc != 0 or not debs:
        return None, "apt-get download libopenblas0-openmp failed: " + (c.err.strip().splitlines() or ["?"])[-1]
    for deb in debs:
        Child(["dpkg", "-x", os.path.join(d, deb), os.path.join(d, "root")]).check("dpkg -x " + deb)
    return (lib, None) if os.path.exists(os.path.join(lib, "libblas.so.3")) else (None, "no libblas.so.3 in the .deb")


def torch_env(blas):
    env = dict(os.environ)
    if blas:
        env["LD_LIBRARY_PATH"] = blas + (":" + env["LD_LIBRARY_PATH"] if env.get("LD_LIBRARY_PATH") else "")
    # steady 2-thread times (glibc keeps large buffers instead of unmapping them per op), and no OpenMP spin-waiting
    # (the other engines do not spin either: ours sleeps after 50 us, ONNX Runtime runs with spinning off)
    env.update({"MALLOC_MMAP_THRESHOLD_": "33554432", "MALLOC_TRIM_THRESHOLD_": "4294967296",
                "MALLOC_TOP_PAD_": "268435456", "OMP_WAIT_POLICY": "PASSIVE"})
    return env


def run_torch(python, ckpt, inputs, threads, steps, warmup, dtype, env):
    with tempfile.TemporaryDirectory() as tmp:
        out = os.path.join(tmp, "t.json")
        cmd = [python, os.path.join(ROOT, "tests/reference/time_reference.py"), "--ckpt", ckpt, "--threads", str(threads),
               "--steps", str(steps), "--warmup", str(warmup), "--dtype", dtype,
               "--token-ids=" + ",".join(map(str, inputs["token_ids"])),
               "--noise=" + ",".join("%.9g" % v for v in inputs["noise"]),
               "--proprio=" + inputs["proprio"], "--static", inputs["static"], "--gripper", inputs["gripper"],
               "--json", out]
        c = Child(cmd, env=env).check("time_reference.py --dtype " + dtype)
        with open(out) as f:
            r = json.load(f)
    res = [x for x in r["results"] if x["threads"] == threads and not x["kv_cache"]][0]
    return {"median_ms": {s: res["median_ms"][s] for s in STAGES}, "kept": len(r["kept"]) if r.get("kept") else None,
            "actions": [v for row in r["actions"] for v in row], "peak_rss_mib": c.peak_rss_mib,
            "info": {"torch": r["torch"], "blas_libs": r["blas_libs"]}, "threads": threads}


def onnx_key(ckpt, inputs):
    """What an ONNX export depends on: the checkpoint (size and mtime: it is 4 GB; no path, so a hard-linked copy in
    another tree matches), the inputs by value (images by content) and the two scripts that write it by content."""
    return {"ckpt_size": os.path.getsize(ckpt), "ckpt_mtime": os.path.getmtime(ckpt),
            "token_ids": inputs["token_ids"], "proprio": inputs["proprio"],
            "noise": ["%.9g" % v for v in inputs["noise"]],
            "static_sha256": file_sha256(inputs["static"]), "gripper_sha256": file_sha256(inputs["gripper"]),
            "exporter_sha256": file_sha256(os.path.join(ROOT, "tests/reference/export_onnx.py")),
            "reference_sha256": file_sha256(os.path.join(ROOT, "tests/reference/thinkproprio_ref.py"))}


def ensure_onnx(python, ckpt, inputs, onnx_dir, env):
    key = onnx_key(ckpt, inputs)
    stamp = os.path.join(onnx_dir, "key.json")
    if os.path.exists(stamp):
        with open(stamp) as f:
            if json.load(f) == key:
                return
    if os.path.isdir(onnx_dir) and os.listdir(onnx_dir) and not os.path.exists(os.path.join(onnx_dir, "manifest.json")):
        raise RuntimeError("%s is not empty and holds no earlier export (manifest.json): not overwriting it" % onnx_dir)
    log("bench-compare: exporting the reference's stages to ONNX (once per checkpoint and inputs; %s)" % onnx_dir)
    shutil.rmtree(onnx_dir, ignore_errors=True)
    os.makedirs(onnx_dir)
    Child([python, os.path.join(ROOT, "tests/reference/export_onnx.py"), "--ckpt", ckpt, "--out", onnx_dir,
           "--static", inputs["static"], "--gripper", inputs["gripper"],
           "--token-ids=" + ",".join(map(str, inputs["token_ids"])), "--proprio=" + inputs["proprio"],
           "--noise=" + ",".join("%.9g" % v for v in inputs["noise"])], env=env).check("export_onnx.py")
    with open(stamp, "w") as f:
        json.dump(key, f)


def ort_package(build, allow_install):
    """BUILD/ort-bench with scripts/ort-bench's pinned onnxruntime-node installed; (dir, None) or (None, why)."""
    if not shutil.which("node"):
        return None, "node not found on PATH"
    d = os.path.join(build, "ort-bench")
    src = os.path.join(HERE, "ort-bench")
    os.makedirs(d, exist_ok=True)
    for f in ("package.json", "package-lock.json", "ort_bench.mjs"):
        shutil.copy2(os.path.join(src, f), os.path.join(d, f))
    if os.path.exists(os.path.join(d, "node_modules/onnxruntime-node/package.json")):
        return d, None
    if not allow_install:
        return None, "onnxruntime-node is not installed in %s (run without --no-npm-install, or npm ci there)" % d
    if not shutil.which("npm"):
        return None, "npm not found on PATH"
    log("bench-compare: npm ci --ignore-scripts in %s (onnxruntime-node, once)" % d)
    c = Child(["npm", "ci", "--ignore-scripts", "--no-audit", "--no-fund"], cwd=d)
    if c.rc != 0:
        return None, "npm ci failed: " + (c.err.strip().splitlines() or ["?"])[-1]
    return d, None


def run_ort(pkg, onnx_dir, threads, steps, warmup):
    c = Child(["node", os.path.join(pkg, "ort_bench.mjs"), "--dir", onnx_dir, "--threads", str(threads), "--steps",
               str(steps), "--warmup", str(warmup)], cwd=pkg).check("ort_bench.mjs")
    r = c.json()
    # The graphs must compute what PyTorch fp32 computes (a stale or wrong export would time something else): each
    # stage's output within 1 % of the reference's scale (f32 against f32 differ by rounding, ~1e-5 here).
    for what, chk in r["checks_vs_torch_f32"].items():
        if not chk["max_abs_diff"] <= ORT_CHECK_REL * max(1.0, chk["ref_max_abs"]):
            raise RuntimeError("ONNX Runtime's %s differ from PyTorch fp32's by %.3g (reference scale %.3g): the export "
                               "in %s does not compute the reference; delete it to export again"
                               % (what, chk["max_abs_diff"], chk["ref_max_abs"], onnx_dir))
    med = dict(r["median_ms"])
    med["selector"] = None  # not exported: the ONNX peer starts the encoder from PyTorch's selected sequence
    return {"median_ms": med, "kept": r["kept"], "peak_rss_mib": c.peak_rss_mib, "threads": threads,
            "info": {"onnxruntime": r["onnxruntime"], "max_abs_diff_vs_torch_f32": r["max_abs_diff_vs_torch_f32"],
                     "checks_vs_torch_f32": r["checks_vs_torch_f32"]}}


def fmt_ms(v):
    return "-" if v is None else ("%.0f" % v if v >= 100 else "%.1f" % v if v >= 1 else "%.2f" % v)


def print_tables(res, peaks, work, threads):
    rows = [("thinkproprio " + f, res["ours"][f]) for f in res["ours"]]
    rows += [(PEER_LABEL[p], res["peers"][p]) for p in PEERS if p in res["peers"]]
    log("\n| %d threads, median ms | vision | selector | encoder | action head | total | kept | peak RSS |" % threads)
    log("|---|---|---|---|---|---|---|---|")
    for name, r in rows:
        m = r["median_ms"]
        log("| %s | %s | %s | %s | %s | %s | %s | %.0f MiB |" % (name, *(fmt_ms(m.get(s)) for s in STAGES),
                                                               "-" if r.get("kept") is None else r["kept"],
                                                               r["peak_rss_mib"]))
    if res["peers"]:
        best = min(res["ours"].values(), key=lambda r: r["median_ms"]["total"])
        best_name = [f for f in res["ours"] if res["ours"][f] is best][0]
        log("\n| peer ms / thinkproprio ms | vs | vision | selector | encoder | action head | total | total vs our fastest (%s) |"
            % best_name)
        log("|---|---|---|---|---|---|---|---|")
        for p in PEERS:
            if p not in res["peers"]:
                continue
            ours = res["ours"].get(PEER_MATCH[p])
            if ours is None:
                continue
            pm, om = res["peers"][p]["median_ms"], ours["median_ms"]
            ratio = lambda s: "-" if pm.get(s) is None or not om.get(s) else "%.2f" % (pm[s] / om[s])
            log("| %s | %s | %s | %s | %s | %s | %s | %.2f |" % (PEER_LABEL[p], PEER_MATCH[p], *(ratio(s) for s in STAGES),
                                                               pm["total"] / best["median_ms"]["total"]))
    # Roofline: achieved rates against the measured peaks.
    pk = [x for x in peaks["results"] if x["threads"] == threads][0]
    native = {"f32": ("f32_fma_gflops", "f32 FMA"), "bf16": ("bf16_dot_gflops", "bf16 dot"),
              "q8_0": ("int8_dot_gops", "int8 dot"), "q4_0": ("int8_dot_gops", "int8 dot")}
    log("\nPeaks measured now with `thinkproprio peaks` (%d threads): f32 FMA %.0f GFLOP/s, bf16 vdpbf16ps %.0f GFLOP/s, "
        "int8 vpdpbusd %.0f GOP/s, read %.1f GB/s" % (threads, pk["f32_fma_gflops"], pk["bf16_dot_gflops"],
                                                       pk["int8_dot_gops"], pk["read_gbps"]))
    log("Work per step (tools/stage_work.h, model FLOPs): vision %.3g GFLOP (2 views), selector %.3g, encoder %.3g, "
        "action head %.3g; action-head weights per chunk: %.0f MB at f32 (%.0f MB read once, %.0f MB per Euler step)"
        % (work["vision"]["flop"] * 1e-9, work["selector"]["flop"] * 1e-9, work["encoder"]["flop"] * 1e-9,
           work["action"]["flop"] * 1e-9, work["action_streamed_bytes_f32"] * 1e-6, work["action_once_bytes_f32"] * 1e-6,
           work["action_per_step_bytes_f32"] * 1e-6))
    log("\n| achieved | vision GFLOP/s | encoder GFLOP/s | action head GB/s | action head GFLOP/s | selector GFLOP/s |")
    log("|---|---|---|---|---|---|")
    for name, r in rows:
        m = r["median_ms"]
        fmt = r.get("format")
        key, label = native.get(fmt or PEER_MATCH.get(r.get("peer"), "f32"), native["f32"])
        peak = pk[key]
        wbytes = r["action_bytes"]
        rate = lambda s: work[s]["flop"] / (m[s] * 1e6) if m.get(s) else None
        cell = lambda v, p: "-" if v is None else ("%.0f (%.0f %% of %s)" % (v, 100 * v / p, label) if p else "%.0f" % v)
        gbs = wbytes / (m["action"] * 1e6) if m.get("action") else None
        log("| %s | %s | %s | %s | %s | %s |" % (
            name, cell(rate("vision"), peak), cell(rate("encoder"), peak),
            "-" if gbs is None else "%.1f (%.0f %% of read)" % (gbs, 100 * gbs / pk["read_gbps"]),
            "-" if rate("action") is None else "%.1f" % rate("action"),
            "-" if rate("selector") is None else "%.1f" % rate("selector")))


# Issue 8's targets (full size, 224 px, 2 threads, median per chunk): (our format, stage, what, the bound).
# "ms": our median at most the bound; "x peer": the peer's total at least bound times ours.
TARGETS = [
    ("bf16", "total", "ms", 800), ("q8_0", "total", "ms", 800),
    ("bf16", "total", "x ort-fp32", 2.0), ("bf16", "total", "x torch-bf16", 2.0),
    ("q8_0", "total", "x ort-fp32", 2.0), ("q8_0", "total", "x torch-bf16", 2.0),
    ("f32", "total", "x ort-fp32", 1.25), ("f32", "total", "x torch-fp32", 3.0),
    ("f32", "action", "ms", 120), ("bf16", "action", "ms", 50), ("q8_0", "action", "ms", 50),
    ("f32", "selector", "ms", 1.0), ("bf16", "selector", "ms", 1.0), ("q8_0", "selector", "ms", 1.0),
]


def target_rows(res):
    """One row per target whose numbers were measured in this run: (text, measured, met); the others are left out."""
    rows = []
    for fmt, stage, what, bound in TARGETS:
        ours = res["ours"].get(fmt)
        if ours is None or ours["median_ms"].get(stage) is None:
            continue
        mine = ours["median_ms"][stage]
        if what == "ms":
            rows.append(("thinkproprio %s %s <= %g ms" % (fmt, stage, bound), "%s ms" % fmt_ms(mine), mine <= bound))
        else:
            peer = what.split(" ", 1)[1]
            if peer not in res["peers"]:
                continue
            ratio = res["peers"][peer]["median_ms"][stage] / mine
            rows.append(("thinkproprio %s %s at least %gx faster than %s" % (fmt, stage, bound, PEER_LABEL[peer]),
                         "%.2fx" % ratio, ratio >= bound))
    return rows


def print_targets(res, config, threads):
    if config != "full" or threads != 2:
        log("\nIssue 8's targets are stated for the full-size model on 2 threads: not checked for this run")
        return
    log("\n| target (full size, 2 threads, median) | measured | met |")
    log("|---|---|---|")
    for text, measured, met in target_rows(res):
        log("| %s | %s | %s |" % (text, measured, "yes" if met else "NO"))


def accuracy(cli, ggufs, episodes_dir, n_obs, threads):
    eps = sorted(os.path.join(episodes_dir, d) for d in os.listdir(episodes_dir)
                 if os.path.isdir(os.path.join(episodes_dir, d)))
    total = 0
    for d in eps:
        with open(os.path.join(d, "proprio.txt")) as f:
            total += sum(1 for line in f if line.strip())
    stride = max(1, -(-total // n_obs))  # ceil: the observations spread over every episode
    runs = {}
    for f, path in ggufs.items():
        cmd = [cli, "bench", path, "--threads", str(threads), "--warmup", "0", "--json", "--episode-stride", str(stride),
               "--max-observations", str(n_obs)]
        for d in eps:
            cmd += ["--episode", d]
        runs[f] = Child(cmd).check("bench --episode (%s)" % f).json()["observations"]
    base = runs["f32"]
    out = {}
    for f, obs in runs.items():
        errs, changed, symdiff = [], 0, 0
        for a, b in zip(base, obs):
            errs += [abs(x - y) for x, y in zip(a["actions"], b["actions"])]
            changed += a["kept"] != b["kept"]
            symdiff += len(set(a["kept"]) ^ set(b["kept"]))
        n = len(obs)
        out[f] = {"observations": n, "max_abs": max(errs), "mean_abs": sum(errs) / len(errs),
                  "kept_changed": changed, "kept_changed_rate": changed / n, "mean_symmetric_difference": symdiff / n,
                  "mean_kept": sum(len(o["kept"]) for o in obs) / n}
    log("\nAccuracy against thinkproprio f32 over %d recorded observations (%s, every %d-th step, the step's noise "
        "seed): clamped actions, and the union of kept tokens" % (len(base), ", ".join(os.path.basename(e) for e in eps),
                                                                 stride))
    log("| format | max abs action error | mean abs action error | kept set changed | mean tokens changed | mean kept |")
    log("|---|---|---|---|---|---|")
    for f, a in out.items():
        if f == "f32":
            continue
        log("| %s | %.3g | %.3g | %d of %d (%.0f %%) | %.2f | %.1f |" % (f, a["max_abs"], a["mean_abs"], a["kept_changed"],
                                                                     a["observations"], 100 * a["kept_changed_rate"],
                                                                     a["mean_symmetric_difference"], a["mean_kept"]))
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--build", default=os.path.join(ROOT, "build"), help="build folder (default: build)")
    ap.add_argument("--config", default="full", choices=["full", "tiny"])
    ap.add_argument("--model-dir", help="where the checkpoint and GGUFs are cached (default BUILD/full-size, or "
                                        "BUILD/bench-compare-tiny for --config tiny)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--steps", type=int, default=5, help="timed steps per engine (median reported)")
    ap.add_argument("--warmup", type=int, default=1)
    ap.add_argument("--reconvert", action="store_true", help="convert every format again even if its GGUF is cached")
    ap.add_argument("--formats", default=",".join(FORMATS))
    ap.add_argument("--peers", default=",".join(PEERS), help="comma-separated subset of %s, or none" % ",".join(PEERS))
    ap.add_argument("--torch-python", default="/usr/bin/python3")
    ap.add_argument("--no-npm-install", action="store_true", help="skip ONNX Runtime unless already installed")
    ap.add_argument("--accuracy", type=int, default=20, help="observations for the accuracy table (0: none)")
    ap.add_argument("--episodes", default=os.path.join(ROOT, "tests", "data", "episodes"),
                    help="recorded episodes for the accuracy table (default: the committed copy of "
                         "../shared/testdata/episodes in tests/data/episodes)")
    ap.add_argument("--onnx-dir", help="where the ONNX export is cached (default BUILD/bench-compare/onnx-CONFIG); "
                                       "re-exported when its key.json does not match the checkpoint and inputs")
    ap.add_argument("--json", help="also write every number here")
    ap.add_argument("--quick", action="store_true", help="short peak measurements (for the test; not for numbers)")
    a = ap.parse_args(argv)
    build = os.path.abspath(a.build)
    cli = os.path.join(build, "bin", "thinkproprio")
    if not os.path.exists(cli):
        sys.exit("bench-compare: %s not found (build first: make build)" % cli)
    formats = [f for f in a.formats.split(",") if f]
    peers = [] if a.peers == "none" else [p for p in a.peers.split(",") if p]
    for f in formats:
        if f not in FORMATS:
            sys.exit("bench-compare: unknown format %s (one of %s)" % (f, ", ".join(FORMATS)))
    for p in peers:
        if p not in PEERS:
            sys.exit("bench-compare: unknown peer %s (one of %s)" % (p, ", ".join(PEERS)))
    if "f32" not in formats:
        formats.insert(0, "f32")  # the accuracy baseline and the fp32 peers' counterpart
    model_dir = a.model_dir or os.path.join(build, "full-size" if a.config == "full" else "bench-compare-tiny")

    state_before = machine_state()
    log("== bench-compare: %s model, %d threads, median of %d steps after %d warm-up" % (a.config, a.threads, a.steps,
                                                                                      a.warmup))
    log("machine: %s, %d cores; load average before: %s" % (state_before["cpu"], state_before["cores"],
                                                            " ".join("%.2f" % x for x in state_before["load_average"])))
    ckpt, ggufs = ensure_models(cli, model_dir, a.config, formats, a.reconvert)
    quick = ["--seconds", "0.02", "--repeats", "1", "--read-mib", "64"] if a.quick else []
    peaks = Child([cli, "peaks", "--threads", str(a.threads), "--json"] + quick).check("peaks").json()
    log("CPU flags: %s" % peaks["cpu_flags"])

    res = {"ours": {}, "peers": {}, "skipped": {}}
    work = None
    inputs = None
    for f in formats:
        c = Child([cli, "bench", ggufs[f], "--threads", str(a.threads), "--steps", str(a.steps), "--warmup",
                   str(a.warmup), "--json"]).check("bench " + f)
        j = c.json()
        row = [x for x in j["thinkproprio"] if x["threads"] == a.threads][0]
        w = j["work"]
        res["ours"][f] = {"format": f, "median_ms": {s: row["median_ms"][s] for s in STAGES}, "kept": j["kept"],
                          "peak_rss_mib": c.peak_rss_mib, "actions": j["actions"],
                          "selector_fallback_rows": j.get("selector_fallback_rows"),
                          "action_bytes": w["action_streamed_bytes"], "kernels": j["machine"]["kernels"]}
        log("thinkproprio %-5s total %s ms (kept %d, peak RSS %.0f MiB)" % (f, fmt_ms(row["median_ms"]["total"]),
                                                                            j["kept"], c.peak_rss_mib))
        if f == "f32":
            work, inputs = w, j["inputs"]

    def skip(p, why):
        res["skipped"][p] = why
        log("skipped %s: %s" % (PEER_LABEL[p], why))

    torch_missing = torch_available(a.torch_python) if any(p.startswith(("torch", "ort")) for p in peers) else None
    blas, blas_why = (None, None)
    if any(p.startswith("torch") for p in peers) and not torch_missing:
        blas, blas_why = openblas_dir(build)
    steps_per = {"once": work["action_once_bytes_f32"], "step": work["action_per_step_bytes_f32"]}
    euler = work["euler_steps"]
    for p in peers:
        if p.startswith("torch"):
            if torch_missing:
                skip(p, torch_missing)
                continue
            if p == "torch-fp32" and not blas and a.config == "full":
                skip(p, "no OpenBLAS (%s); torch's own netlib BLAS takes minutes per full-size step" % blas_why)
                continue
            dtype = "float32" if p == "torch-fp32" else "bfloat16"
            r = run_torch(a.torch_python, ckpt, inputs, a.threads, a.steps, a.warmup, dtype, torch_env(blas))
            scale = 1.0 if dtype == "float32" else 0.5
            r["action_bytes"] = scale * euler * (steps_per["once"] + steps_per["step"])  # recomputes K / V per step
            r["peer"] = p
            res["peers"][p] = r
            log("%s total %s ms" % (PEER_LABEL[p], fmt_ms(r["median_ms"]["total"])))
        elif p == "ort-fp32":
            if torch_missing:
                skip(p, "the ONNX export needs torch: " + torch_missing)
                continue
            pkg, why = ort_package(build, not a.no_npm_install)
            if not pkg:
                skip(p, why)
                continue
            onnx_dir = a.onnx_dir or os.path.join(build, "bench-compare", "onnx-" + a.config)
            ensure_onnx(a.torch_python, ckpt, inputs, onnx_dir, torch_env(blas))
            r = run_ort(pkg, onnx_dir, a.threads, a.steps, a.warmup)
            r["action_bytes"] = euler * (steps_per["once"] + steps_per["step"])  # one velocity graph run per step
            r["peer"] = p
            res["peers"][p] = r
            chk = r["info"]["checks_vs_torch_f32"]
            log("%s total %s ms (largest difference from PyTorch fp32: visual tokens %.2g, encoder output %.2g, "
                "actions %.2g)" % (PEER_LABEL[p], fmt_ms(r["median_ms"]["total"]), chk["visual_tokens"]["max_abs_diff"],
                                   chk["encoder_output"]["max_abs_diff"], chk["actions"]["max_abs_diff"]))
    state_after = machine_state()
    print_tables(res, peaks, work, a.threads)
    print_targets(res, a.config, a.threads)
    log("\nSame observation for every engine: %s / %s, instruction \"%s\", proprio %s, noise of seed 0; "
        "thinkproprio kernels: %s; ONNX Runtime has no selector (its encoder starts from PyTorch fp32's sequence); "
        "PyTorch and ONNX Runtime recompute the cross-attention K / V at every Euler step (as FLOWER does), so their "
        "action-head bytes count them per step." % (os.path.relpath(inputs["static"], ROOT), os.path.relpath(inputs["gripper"], ROOT),
                                  inputs["instruction"], inputs["proprio"], res["ours"]["f32"]["kernels"]))
    ref_actions = res["peers"].get("torch-fp32", {}).get("actions")
    if ref_actions:
        diffs = ["thinkproprio %s %.2g" % (f, max(abs(x - y) for x, y in zip(r["actions"], ref_actions)))
                 for f, r in res["ours"].items()]
        if "torch-bf16" in res["peers"]:
            diffs.append("PyTorch bf16 %.2g" % max(abs(x - y) for x, y in zip(res["peers"]["torch-bf16"]["actions"],
                                                                              ref_actions)))
        if "ort-fp32" in res["peers"]:
            diffs.append("ONNX Runtime fp32 %.2g" % res["peers"]["ort-fp32"]["info"]["max_abs_diff_vs_torch_f32"])
        log("max |actions - PyTorch fp32 actions| (same observation and noise): " + ", ".join(diffs))
    for p, why in res["skipped"].items():
        log("skipped %s: %s" % (PEER_LABEL[p], why))
    log("load average after: %s" % " ".join("%.2f" % x for x in state_after["load_average"]))
    acc = None
    if a.accuracy > 0:
        if os.path.isdir(a.episodes):
            acc = accuracy(cli, ggufs, a.episodes, a.accuracy, a.threads)
        else:
            log("skipped the accuracy table: no episodes folder at %s" % a.episodes)
    if a.json:
        with open(a.json, "w") as f:
            json.dump({"config": a.config, "threads": a.threads, "steps": a.steps, "warmup": a.warmup,
                       "machine_before": state_before, "machine_after": state_after, "peaks": peaks, "work": work,
                       "inputs": inputs, "results": res, "accuracy": acc}, f, indent=1)
    return 0


if __name__ == "__main__":
    try:
        sys.exit(main())
    except RuntimeError as e:
        sys.exit("bench-compare: %s" % e)
