#!/usr/bin/env python3
"""Per-stage wall-clock timing of ONE control step of thinkproprio_ref.py (float32 by default; --dtype bfloat16 casts
every tensor to bfloat16, so torch 1.13 runs the matrix products through oneDNN's bf16 kernels, while the selector
still runs in float32 on float32 copies of its inputs so that it keeps the same tokens).

Standalone benchmark helper; it does not change the reference.  The stages mirror ThinkProprioRef.run():
  preprocess : pixel normalisation of both views (the reference does it in float64, then casts),
               prompt-id truncation, proprio binning (numpy float64)
  vision     : encode_image(static) + encode_image(gripper) (DaViT + pos embeds + projection + LN), concat
  selector   : embedding lookups (H_l, H_q), selector() (incl. its numpy argmax round trip),
               ctx_token(), e_flow, building the encoder sequence
  encoder    : bart_encoder()
  action     : context() (cond_norm + cond_linear) + num_sampling_steps Euler steps of velocity() + clamp
Tokenization (node tokenize.mjs) is done once, outside the timed step, unless --token-ids is given.

--kv-cache additionally times a variant in which the cross-attention K/V projections of the (step-invariant)
context are computed once per control step instead of once per Euler step (FLOWER's own code recomputes them,
as the reference does); it wraps the module-level `linear` only, the model code is unchanged.

Example (Debian python, torch 1.13):
  /usr/bin/python3 tests/reference/time_reference.py --ckpt build/full-size/full.safetensors \
      --threads 2,1 --steps 3 --warmup 1 --kv-cache --json /tmp/timing.json
"""
import argparse
import json
import os
import resource
import sys
import time

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import thinkproprio_ref as ref  # noqa: E402

STAGES = ("preprocess", "vision", "selector", "encoder", "action", "total")
DEFAULT_PROPRIO = "0.02,-0.01,0.05,3.14,0.0,1.57,0.06,0.0,-0.48,0.0,-1.99,-0.02,1.5,0.79,1.0"

_CTX = [None]
_KV_CACHE = {}
_orig_linear = ref.linear


def _linear_kv_cached(x, w, b=None):
    if _CTX[0] is not None and x is _CTX[0]:
        key = id(w)
        r = _KV_CACHE.get(key)
        if r is None:
            r = _orig_linear(x, w, b)
            _KV_CACHE[key] = r
        return r
    return _orig_linear(x, w, b)


def timed_step(m, s_u8, g_u8, token_ids, proprio, noise, kv_cache=False):
    c = m.cfg
    pc = time.perf_counter
    t0 = pc()
    px_s = ref.preprocess_u8(s_u8, m.dtype)
    px_g = ref.preprocess_u8(g_u8, m.dtype)
    ids = ref.truncate_ids(token_ids, c["max_text_length"])
    if not m.flower_mode:
        pids, _, _ = ref.proprio_bins(proprio, c)
    t1 = pc()
    es = m.encode_image(px_s)
    eg = m.encode_image(px_g)
    Hv = torch.cat([es["tokens"], eg["tokens"]], dim=0)
    t2 = pc()
    shared = m.P("vlm.language_model.model.shared.weight")
    Hl = shared[torch.tensor(ids, dtype=torch.long)]
    ef = m.e_flow()
    kept = None
    if m.flower_mode:
        seq = torch.cat([Hv, ef[None], Hl], dim=0)
    else:
        Hq = shared[torch.tensor(pids, dtype=torch.long)]
        if m.dtype == torch.bfloat16:
            sel = m.selector(Hv.float(), Hl.float(), Hq.float())
        else:
            sel = m.selector(Hv, Hl, Hq)
        kept = sel["kept"]
        K = torch.tensor(kept, dtype=torch.long)
        ctx_tok = m.ctx_token(Hv)
        seq = torch.cat([Hv[K], ctx_tok[None], ef[None], Hq, Hl], dim=0)
    t3 = pc()
    feats = m.bart_encoder(seq)
    t4 = pc()
    ctx = m.context(feats)
    if kv_cache:
        _KV_CACHE.clear()
        _CTX[0] = ctx
    z = torch.as_tensor(np.asarray(noise), dtype=m.dtype).clone()
    steps = c["num_sampling_steps"]
    dt = 1.0 / steps
    for i in range(steps, 0, -1):
        v, _ = m.velocity(z, i / steps, ctx)
        z = z - dt * v
    actions = z.clamp(-1, 1)
    t5 = pc()
    if kv_cache:
        _CTX[0] = None
        _KV_CACHE.clear()
    ms = dict(zip(STAGES, [(t1 - t0) * 1e3, (t2 - t1) * 1e3, (t3 - t2) * 1e3, (t4 - t3) * 1e3,
                           (t5 - t4) * 1e3, (t5 - t0) * 1e3]))
    return ms, actions, kept, int(seq.shape[0])


def vm_status():
    out = {}
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(("VmRSS", "VmHWM")):
                k, v = line.split(":")
                out[k] = int(v.split()[0]) / 1024.0  # MiB
    return out


def reset_hwm():
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        return True
    except OSError:
        return False


def main(argv=None):
    here = os.path.dirname(os.path.abspath(__file__))
    root = os.path.dirname(os.path.dirname(here))
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--ckpt", default=os.path.join(root, "build/full-size/full.safetensors"))
    ap.add_argument("--config")
    ap.add_argument("--static", default=os.path.join(root, "tests/data/demo/static.png"))
    ap.add_argument("--gripper", default=os.path.join(root, "tests/data/demo/gripper.png"))
    ap.add_argument("--instruction", default="push the red block to the left")
    ap.add_argument("--token-ids", help="comma-separated ids (default: run the node tokenizer once)")
    ap.add_argument("--proprio", default=DEFAULT_PROPRIO)
    ap.add_argument("--noise-seed", type=int, default=0)
    ap.add_argument("--noise", help="comma-separated act_window x action_dim initial z (overrides --noise-seed)")
    ap.add_argument("--dtype", default="float32", choices=["float32", "float64", "bfloat16"])
    ap.add_argument("--threads", default="2,1", help="comma-separated torch.set_num_threads values")
    ap.add_argument("--steps", type=int, default=3, help="timed steps per thread count (mean reported)")
    ap.add_argument("--warmup", type=int, default=1)
    ap.add_argument("--kv-cache", action="store_true", help="also time the cached cross-attention K/V variant")
    ap.add_argument("--check", action="store_true", help="compare actions with ThinkProprioRef.run() once")
    ap.add_argument("--profile", action="store_true", help="torch.profiler top ops of one step")
    ap.add_argument("--profile-threads", type=int, default=1)
    ap.add_argument("--json", help="write all results here")
    a = ap.parse_args(argv)

    info = {"torch": torch.__version__, "parallel_info": torch.__config__.parallel_info(),
            "ld_library_path": os.environ.get("LD_LIBRARY_PATH", "")}
    cap = getattr(getattr(torch.backends, "cpu", None), "get_cpu_capability", None)
    info["cpu_capability"] = cap() if cap else [l.strip() for l in torch.__config__.show().splitlines()
                                                 if "CPU capability" in l or "BLAS_INFO" in l]
    with open("/proc/self/maps") as f:
        info["blas_libs"] = sorted({l.split()[-1] for l in f if "blas" in l or "lapack" in l})
    print(json.dumps(info, indent=1), flush=True)

    dtype = getattr(torch, a.dtype)
    t = time.perf_counter()
    sd, cfg = ref.load_checkpoint(a.ckpt, a.config)
    m = ref.ThinkProprioRef(sd, cfg, dtype=dtype)
    info["load_s"] = time.perf_counter() - t
    info["rss_after_load_MiB"] = vm_status()
    info["ru_maxrss_after_load_MiB"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    print("loaded in %.1f s; %s; ru_maxrss %.0f MiB" % (info["load_s"], info["rss_after_load_MiB"],
                                                       info["ru_maxrss_after_load_MiB"]), flush=True)

    if a.token_ids:
        ids = [int(s) for s in a.token_ids.split(",")]
    else:
        t = time.perf_counter()
        ids = ref.tokenize([ref.build_prompt(a.instruction)], repo_root=root)[0]
        info["tokenize_subprocess_ms"] = (time.perf_counter() - t) * 1e3
    info["token_ids"] = ids
    q = [float(s) for s in a.proprio.split(",")]
    noise = np.random.RandomState(a.noise_seed).standard_normal((cfg["act_window"], cfg["action_dim"])).astype(np.float32)
    if a.noise:
        noise = np.array([float(v) for v in a.noise.split(",")], dtype=np.float32).reshape(cfg["act_window"], cfg["action_dim"])
    s_u8, g_u8 = ref.load_image(a.static), ref.load_image(a.gripper)

    info["hwm_reset"] = reset_hwm()
    results = []
    variants = [False, True] if a.kv_cache else [False]
    first_actions = None
    with torch.inference_mode():
        for nt in [int(s) for s in a.threads.split(",")]:
            torch.set_num_threads(nt)
            for kv in variants:
                if kv:
                    ref.linear = _linear_kv_cached
                runs = []
                for k in range(a.warmup + a.steps):
                    ms, actions, kept, n_enc = timed_step(m, s_u8, g_u8, ids, q, noise, kv_cache=kv)
                    tag = "warmup" if k < a.warmup else "step"
                    print("threads=%d kv_cache=%s %s %d: %s" % (nt, kv, tag, k, "  ".join(
                        "%s %.1f" % (s, ms[s]) for s in STAGES)), flush=True)
                    if k >= a.warmup:
                        runs.append(ms)
                    if first_actions is None:
                        first_actions = actions
                        info["kept"] = None if kept is None else kept.tolist()
                        info["n_encoder_tokens"] = n_enc
                        info["actions"] = actions.float().tolist()
                    else:
                        d = float((actions.float() - first_actions.float()).abs().max())
                        if d != 0.0:
                            print("  note: actions differ from the first run by %.3g" % d, flush=True)
                ref.linear = _orig_linear
                mean = {s: float(np.mean([r[s] for r in runs])) for s in STAGES} if runs else None
                med = {s: float(np.median([r[s] for r in runs])) for s in STAGES} if runs else None
                mn = {s: float(np.min([r[s] for r in runs])) for s in STAGES} if runs else None
                results.append({"threads": nt, "kv_cache": kv, "runs": runs, "mean_ms": mean, "median_ms": med,
                                "min_ms": mn})
                if mean:
                    print("MEAN threads=%d kv_cache=%s (%d steps): %s" % (nt, kv, len(runs), "  ".join(
                        "%s %.1f" % (s, mean[s]) for s in STAGES)), flush=True)
        if a.check:
            r = m.run(s_u8, g_u8, ids, q, noise)
            info["check_max_abs_vs_run"] = float((r["actions"] - first_actions).abs().max())
            info["check_same_kept"] = (r["selector"]["kept"].tolist() == info["kept"]) if not m.flower_mode else None
            print("check vs ThinkProprioRef.run(): max|d actions| = %g, same kept: %s" % (
                info["check_max_abs_vs_run"], info["check_same_kept"]), flush=True)
        if a.profile:
            torch.set_num_threads(a.profile_threads)
            from torch.profiler import profile, ProfilerActivity
            with profile(activities=[ProfilerActivity.CPU]) as prof:
                timed_step(m, s_u8, g_u8, ids, q, noise)
            tbl = prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=15)
            info["profile"] = tbl
            print(tbl, flush=True)
    info["rss_steps_MiB"] = vm_status()  # VmHWM here = peak since the reset after loading
    info["ru_maxrss_MiB"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    info["results"] = results
    print("RSS: %s (VmHWM = peak during the steps if hwm_reset=%s); ru_maxrss now %.0f MiB (also reset by "
          "clear_refs; the load peak is ru_maxrss_after_load)" % (
        info["rss_steps_MiB"], info["hwm_reset"], info["ru_maxrss_MiB"]), flush=True)
    if a.json:
        with open(a.json, "w") as f:
            json.dump(info, f, indent=1)


if __name__ == "__main__":
    main()
