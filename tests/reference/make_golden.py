#!/usr/bin/env python3
"""Generate the golden cases of tests/data/golden/ from the independent reference (thinkproprio_ref.py).

  /usr/bin/python3 tests/reference/make_golden.py --cli build/bin/thinkproprio

Checkpoints: (a) the trained tiny checkpoint, committed pruned in tests/data/trained-tiny, (b) `<cli> synth --config tiny --seed 7`,
(c) `<cli> synth --config tiny --seed 11 --flower` (seed 8 was dropped: its random channel-attention weights amplify float32 rounding ~40x, so even torch float32 misses the float64 actions by 2.5e-4).  (b)/(c) are skipped with a warning when the CLI has no `synth`
command (use --only-trained to skip them on purpose).  See tests/reference/README.md.
"""
import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile

import numpy as np
import torch

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.dirname(os.path.dirname(HERE))
sys.path.insert(0, HERE)
import thinkproprio_ref as R  # noqa: E402
import scenes  # noqa: E402

TRAINED_REL = "repo:tests/data/trained-tiny/thinkproprio-tiny-toy.ckpt"  # every path is relative to the repository
TRAINED = os.path.join(REPO, *TRAINED_REL[len("repo:"):].split("/"))

LONG_INSTR = ("pick up the blue block from the left side of the table, carry it carefully over the red block and the "
              "pink block without touching either of them, then place it gently on top of the tall wooden shelf near "
              "the drawer, open the drawer halfway, and finally push the sliding door all the way to the right")

# name, checkpoint, image size, scene seed, instruction, proprio seed, noise seed
CASES = [
    ("trained-tiny-224-0", "trained", 224, 101, "push the red block to the left", 11, 1001),
    ("trained-tiny-224-1", "trained", 224, 102, "move to the pink block", 12, 1002),
    ("trained-tiny-224-2", "trained", 224, 103, "push the blue block to the right", 13, 1003),
    ("synth-tiny-224-0", "synth", 224, 201, "open the drawer", 21, 2001),
    ("synth-tiny-224-1", "synth", 224, 202, "", 22, 2002),
    ("synth-tiny-112-0", "synth", 112, 203, "put both the alphabet soup and the tomato sauce in the basket", 23, 2003),
    ("synth-tiny-112-1", "synth", 112, 204, LONG_INSTR, 24, 2004),
    ("synth-flower-224-0", "flower", 224, 301, "turn on the led light", 31, 3001),
    ("synth-flower-112-0", "flower", 112, 302, "pick up the black bowl next to the plate and place it on the plate", 32, 3002),
]


def f32(a):
    return np.asarray(a.detach().cpu().numpy() if torch.is_tensor(a) else a, dtype=np.float32)


def f64(a):
    return np.asarray(a.detach().cpu().numpy() if torch.is_tensor(a) else a, dtype=np.float64)


def make_proprio(cfg, seed):
    """d_q float32-representable values: mostly in range, two beyond +3 / -3 std (clipped), negatives included;
    every value at least 1% of a bin away from a bin edge (robust to float32 binning)."""
    rs = np.random.RandomState(seed)
    mean = np.asarray(cfg["proprio_mean"], dtype=np.float64)
    std = np.asarray(cfg["proprio_std"], dtype=np.float64)
    d = cfg["d_q"]
    n = rs.uniform(-2.5, 2.5, size=d)
    n[rs.randint(d)] = rs.uniform(3.5, 6.0)      # clips at q_max
    n[(rs.randint(d - 1) + 1) % d] = rs.uniform(-6.0, -3.5)  # clips at q_min
    for _ in range(1000):
        q = (mean + std * n).astype(np.float32).astype(np.float64)
        u = R.proprio_bins(q, cfg)[2]
        frac = u - np.floor(u)
        bad = (u > 0) & (u < cfg["n_bins"] - 1) & ((frac < 0.01) | (frac > 0.99))
        if not bad.any():
            break
        n[bad] += 0.013
    return q


def run_synth(cli, args, out):
    cmd = [cli, "synth"] + args + ["--out", out]
    subprocess.run(cmd, check=True)
    return cmd


def cli_has_synth(cli):
    if not os.path.exists(cli):
        return False
    r = subprocess.run([cli, "synth", "--help"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    return r.returncode == 0


def compare(a, b):
    a, b = f64(a), f64(b)
    return float(np.max(np.abs(a - b))) if a.size else 0.0


def recommend(observed, scale):
    """Tolerance recommendation from the observed float32-vs-float64 error of this same reference."""
    return float(max(10.0 * observed, 1e-6 * max(scale, 1.0)))


def save(d, name, arr):
    np.save(os.path.join(d, name), np.ascontiguousarray(arr))  # always C order (fortran_order False)


def gen_case(outdir, name, model, model32, ck_info, size, scene_seed, instruction, pseed, nseed, tok_ids,
             with_pixel=True):
    from PIL import Image
    cfg = model.cfg
    d = os.path.join(outdir, name)
    if os.path.exists(d):
        shutil.rmtree(d)
    os.makedirs(d)
    st, gr, scene = scenes.render_views(scene_seed, size)
    Image.fromarray(st).save(os.path.join(d, "static.png"), optimize=True)
    Image.fromarray(gr).save(os.path.join(d, "gripper.png"), optimize=True)
    # the PNGs must be lossless
    assert np.array_equal(np.asarray(Image.open(os.path.join(d, "static.png")).convert("RGB")), st)
    save(d, "static_u8.npy", st)
    save(d, "gripper_u8.npy", gr)
    noise = np.random.RandomState(nseed).standard_normal((cfg["act_window"], cfg["action_dim"])).astype(np.float32)
    save(d, "noise.npy", noise)
    q = make_proprio(cfg, pseed)  # FLOWER mode: recorded and passed, but unused by the model
    r = model.run(st, gr, tok_ids, q, noise)
    if with_pixel:  # 600 kB at 224 px; --pixel-first-only keeps it in one case per (checkpoint, size)
        save(d, "pixel_static.npy", f32(r["pixel_static"]))
    save(d, "davit_static.npy", f32(r["davit_static"]))
    save(d, "visual_tokens.npy", f32(r["visual_tokens"]))
    meta = {
        "case": name,
        "checkpoint": ck_info["which"],
        "checkpoint_path": ck_info["rel"],
        "sha256": ck_info["sha256"],
        "config_sha256": ck_info.get("config_sha256"),
        "image_size": size,
        "scene_seed": scene_seed, "scene": scenes.describe(scene),
        "instruction": instruction,
        "prompt": R.build_prompt(instruction),
        "token_ids": [int(x) for x in r["token_ids"]],
        "flower_mode": model.flower_mode,
        "noise_seed": nseed,
        "noise": "numpy.random.RandomState(noise_seed).standard_normal((%d,%d)).astype(float32)" % (
            cfg["act_window"], cfg["action_dim"]),
        "n_visual_tokens": int(r["visual_tokens"].shape[0]),
        "n_encoder_tokens": int(r["encoder_input"].shape[0]),
        "has_pixel_static": bool(with_pixel),
        "num_sampling_steps": len(r["velocities"]),
        "stored_tables_vs_formula": {"n_tables": len(model.stored_tables),
                                     "max_abs": max(model.stored_tables.values(), default=None)},
    }
    if ck_info.get("synth_cmd"):
        meta["synth_args"] = ck_info["synth_cmd"]
    meta["proprio"] = [float(x) for x in q]
    meta["proprio_used"] = not model.flower_mode
    if model.flower_mode:
        meta["proprio_ids"] = None
    else:
        sel = r["selector"]
        meta["proprio_ids"] = [int(x) for x in r["proprio_ids"]]
        meta["proprio_bin_position"] = [float(x) for x in r["proprio_bin_pos"]]
        meta["kept"] = {"lang": np.nonzero(sel["lang"]["mask"])[0].tolist(),
                        "prop": np.nonzero(sel["prop"]["mask"])[0].tolist(),
                        "union": sel["kept"].tolist()}
        meta["counts"] = sel["counts"]
        meta["selector_min_margin"] = {
            b: {"row": int(np.argmin(sel[b]["margin"])), "margin": float(np.min(sel[b]["margin"]))}
            for b in ("lang", "prop")}
        save(d, "selector_lang_argmax.npy", sel["lang"]["argmax"].astype(np.int64))
        save(d, "selector_prop_argmax.npy", sel["prop"]["argmax"].astype(np.int64))
        save(d, "context_token.npy", f32(r["context_token"]))
    save(d, "encoder_input.npy", f32(r["encoder_input"]))
    save(d, "encoder_output.npy", f32(r["encoder_output"]))
    save(d, "context.npy", f32(r["context"]))
    for k, v in enumerate(r["velocities"]):
        save(d, "velocity_step%d.npy" % k, f64(v))
    save(d, "time_cond.npy", f64(r["time_cond"]))
    save(d, "actions_preclamp.npy", f64(r["actions_preclamp"]))
    save(d, "actions.npy", f64(r["actions"]))

    # float32 run of the same reference (same kept set forced) -> observed float32 error, tolerance advice
    r32 = model32.run(st, gr, tok_ids, q, noise,
                      force_kept=None if model.flower_mode else r["selector"]["kept"])
    tol = {}
    items = [("pixel_static", "pixel_static"), ("davit_static", "davit_static"), ("visual_tokens", "visual_tokens"),
             ("encoder_input", "encoder_input"), ("encoder_output", "encoder_output"), ("context", "context"),
             ("actions_preclamp", "actions_preclamp"), ("actions", "actions")]
    if not model.flower_mode:
        items.append(("context_token", "context_token"))
    for key, rk in items:
        obs = compare(r[rk], r32[rk])
        scale = float(np.max(np.abs(f64(r[rk]))))
        tol[key] = {"max_abs": recommend(obs, scale), "observed_f32_max_abs": obs, "max_abs_value": scale}
    for k in range(len(r["velocities"])):
        obs = compare(r["velocities"][k], r32["velocities"][k])
        scale = float(np.max(np.abs(f64(r["velocities"][k]))))
        tol["velocity_step%d" % k] = {"max_abs": recommend(obs, scale), "observed_f32_max_abs": obs,
                                      "max_abs_value": scale}
    if not model.flower_mode:
        tol["selector_f32_same_kept"] = bool(np.array_equal(r32["selector"]["kept"], r["selector"]["kept"]))
        tol["selector_f32_same_argmax"] = bool(
            np.array_equal(r32["selector"]["lang"]["argmax"], r["selector"]["lang"]["argmax"]) and
            np.array_equal(r32["selector"]["prop"]["argmax"], r["selector"]["prop"]["argmax"]))
    tol["note"] = ("max_abs = max(10 x the float32-vs-float64 difference of this reference, 1e-6 x scale); "
                   "ids, kept sets and argmax arrays must match exactly")
    meta["tolerances"] = tol
    with open(os.path.join(d, "meta.json"), "w") as f:
        json.dump(meta, f, indent=1)
        f.write("\n")
    return meta


def gen_resize(outdir):
    d = os.path.join(outdir, "resize")
    if os.path.exists(d):
        shutil.rmtree(d)
    os.makedirs(d)
    import torchvision
    rs = np.random.RandomState(4242)

    def smooth(h, w, seed):
        r = np.random.RandomState(seed)
        yy, xx = np.mgrid[0:h, 0:w] / max(h, w)
        ch = []
        for c in range(3):
            a, b, p = r.uniform(2, 9), r.uniform(2, 9), r.uniform(0, 6)
            ch.append(127.5 + 120 * np.sin(a * xx + p) * np.cos(b * yy - p))
        img = np.stack(ch, -1)
        # add a few hard edges (block-like) for ringing behaviour
        y0, x0 = h // 3, w // 4
        img[y0:y0 + h // 4, x0:x0 + w // 3] = (200, 40, 40)
        return np.clip(np.round(img), 0, 255).astype(np.uint8)

    # name, input (h, w), Resize size argument, content, whether to store the float32 path too
    specs = [
        ("200x200-to-224-random", (200, 200), 224, "random", True),   # CALVIN static camera size
        ("84x84-to-224-smooth", (84, 84), 224, "smooth", False),      # CALVIN gripper camera size
        ("256x256-to-224-random", (256, 256), 224, "random", False),
        ("300x300-to-112-smooth", (300, 300), 112, "smooth", True),
        ("128x128-to-112-random", (128, 128), 112, "random", True),   # LIBERO camera size
        ("60x80-to-112-smooth", (60, 80), 112, "smooth", True),       # non-square: shorter edge -> 112
    ]
    index = []
    for i, (name, (h, w), size, kind, keep_f32) in enumerate(specs):
        img = rs.randint(0, 256, size=(h, w, 3)).astype(np.uint8) if kind == "random" else smooth(h, w, 77 + i)
        chw = torch.from_numpy(img).permute(2, 0, 1).contiguous()
        o8 = R.tv_resize(chw, size)
        of = R.tv_resize(chw.to(torch.float32), size)
        o8 = o8.permute(1, 2, 0).numpy()
        of = of.permute(1, 2, 0).numpy().astype(np.float32)
        np.save(os.path.join(d, name + ".input.npy"), img)
        np.save(os.path.join(d, name + ".u8.npy"), np.ascontiguousarray(o8))
        if keep_f32:
            np.save(os.path.join(d, name + ".f32.npy"), np.ascontiguousarray(of))
        index.append({"name": name, "input_hw": [h, w], "size_arg": size, "output_hw": list(o8.shape[:2]),
                      "content": kind, "has_f32": keep_f32,
                      "max_abs_u8_vs_round_f32": int(np.max(np.abs(o8.astype(np.int32) -
                                                                 np.clip(np.round(of), 0, 255).astype(np.int32))))})
    meta = {
        "transform": "torchvision.transforms.Resize(size_arg, antialias=True) (bilinear; an int size resizes the "
                     "SHORTER edge to size_arg, the longer to int(size_arg * long / short))",
        "torchvision": torchvision.__version__, "torch": torch.__version__,
        "files": {"<name>.input.npy": "uint8 HxWx3 input",
                  "<name>.u8.npy": "uint8 HxWx3: Resize applied to the uint8 [3,H,W] tensor (torchvision interpolates "
                                   "in float32 and rounds back to uint8)",
                  "<name>.f32.npy": "float32 HxWx3: Resize applied to the float32 [3,H,W] tensor of the same 0..255 "
                                    "values (no rounding, no clamping); only where has_f32 (size)"},
        "cases": index,
    }
    with open(os.path.join(d, "meta.json"), "w") as f:
        json.dump(meta, f, indent=1)
        f.write("\n")
    return index


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cli", default=os.path.join(REPO, "build", "bin", "thinkproprio"))
    ap.add_argument("--out", default=os.path.join(REPO, "tests", "data", "golden"))
    ap.add_argument("--trained", default=TRAINED)
    ap.add_argument("--only-trained", action="store_true")
    ap.add_argument("--cases", help="comma-separated case names (default all)")
    ap.add_argument("--no-resize", action="store_true")
    ap.add_argument("--pixel-first-only", action="store_true",
                    help="write pixel_static.npy only in the first case of each checkpoint x size (saves ~2.7 MB)")
    a = ap.parse_args()
    torch.set_num_threads(2)
    os.makedirs(a.out, exist_ok=True)

    cases = CASES
    if a.cases:
        want = set(a.cases.split(","))
        cases = [c for c in CASES if c[0] in want]
    prompts = [R.build_prompt(c[4]) for c in cases]
    ids = R.tokenize(prompts, REPO, 77)
    for p, i in zip(prompts, ids):
        assert i[0] == 0 and i[-1] == 2 and len(i) <= 77, (p, i)

    tmp = tempfile.mkdtemp(prefix="tp-golden-")
    models = {}
    need = {c[1] for c in cases}
    if "trained" in need:
        sd, cfg = R.load_checkpoint(a.trained)
        models["trained"] = (R.ThinkProprioRef(sd, cfg), R.ThinkProprioRef(sd, cfg, torch.float32),
                             {"which": "a:trained-tiny", "rel": TRAINED_REL, "sha256": R.sha256_file(a.trained),
                              "config_sha256": R.sha256_file(a.trained + ".config.json")})
    synth_ok = (not a.only_trained) and cli_has_synth(a.cli)
    if not synth_ok and need - {"trained"}:
        print("WARNING: %s has no working 'synth' command: skipping synth cases" % a.cli, file=sys.stderr)
    for which, args, fname in (("synth", ["--config", "tiny", "--seed", "7"], "synth-tiny.safetensors"),
                               ("flower", ["--config", "tiny", "--seed", "11", "--flower"], "synth-flower.safetensors")):
        if which not in need or not synth_ok:
            continue
        path = os.path.join(tmp, fname)
        run_synth(a.cli, args, path)
        sd, cfg = R.load_checkpoint(path)  # picks up <out>.config.json
        label = ("b:synth-tiny" if which == "synth" else "c:synth-flower")
        models[which] = (R.ThinkProprioRef(sd, cfg), R.ThinkProprioRef(sd, cfg, torch.float32),
                         {"which": label, "rel": "synth:" + " ".join(args), "sha256": R.sha256_file(path),
                          "config_sha256": R.sha256_file(path + ".config.json"),
                          "synth_cmd": ["synth"] + args + ["--out", "<path>"]})
    summary = []
    pixel_done = set()
    for (name, which, size, sseed, instr, pseed, nseed), tid in zip(cases, ids):
        if which not in models:
            continue
        m64, m32, info = models[which]
        with_pixel = (not a.pixel_first_only) or (which, size) not in pixel_done
        pixel_done.add((which, size))
        meta = gen_case(a.out, name, m64, m32, info, size, sseed, instr, pseed, nseed, tid, with_pixel)
        summary.append((name, meta.get("counts"), meta["n_encoder_tokens"], len(meta["token_ids"])))
        print("%-22s N=%3d L_text=%2d counts=%s" % (name, meta["n_encoder_tokens"], len(meta["token_ids"]),
                                                    meta.get("counts")), flush=True)
    if not a.no_resize:
        for c in gen_resize(a.out):
            print("resize %-24s -> %s  (u8 vs round(f32) max %d)" % (c["name"], c["output_hw"],
                                                                   c["max_abs_u8_vs_round_f32"]))
    shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
