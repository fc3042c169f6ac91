#!/usr/bin/env python3
"""Export the PyTorch reference's stages (thinkproprio_ref.py, float32) to ONNX for the ONNX Runtime peer of
`make bench-compare` (scripts/bench_compare.py, scripts/ort-bench/ort_bench.mjs).

Four graphs, each holding only its own weights (as initializers, shared by every use):
  vision.onnx   pixel [3, H, W] -> visual tokens [1 + h*w, D] of one view (DaViT, position embeddings, projection, LN)
  encoder.onnx  sequence [N, D] -> features [N, D] (the BART encoder, positions 0..N-1)
  context.onnx  features [N, D] -> context [N, dit_dim] (cond_norm, cond_linear)
  velocity.onnx z [act_window, action_dim], cond [dit_dim], context -> v (one velocity evaluation of the flow
                transformer; cond is the step's time conditioning, inputs/cond_step{0..}.f32)
The runner does the Euler steps z <- z - v / steps and the final clamp itself. (One graph per velocity evaluation,
not the whole 4-step loop: torch 1.13's exporter spends time quadratic in the node count, which made the unrolled
loop take more than half an hour on 2 cores.)
The selector is not exported (it ends in an argmax that decides the sequence length); the ONNX peer runs the
encoder on the sequence the PyTorch float32 selector built for the same inputs, which this script also writes:
  inputs/pixel_static.f32, pixel_gripper.f32, encoder_input.f32, noise.f32 (raw little-endian float32)
  inputs/ref_visual_tokens.f32 (both views' tokens, static first), ref_encoder_output.f32: PyTorch float32's
    outputs of the vision and encoder stages for the same inputs (the runner checks its own against them, so a stale
    or wrong graph cannot time the wrong computation unnoticed)
  manifest.json: shapes, the kept tokens, PyTorch float32's actions for the same inputs (the runner's check)
--stages none rewrites only the inputs, the reference outputs and the manifest.

Run with Debian's python (torch 1.13); the ONNX package is not needed (torch writes the protobuf itself).
  /usr/bin/python3 tests/reference/export_onnx.py --ckpt build/full-size/full.safetensors --out build/bench-compare/onnx \
      --token-ids=0,...,2 --proprio=... --noise=...
"""
import argparse
import json
import os
import sys
import time

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import thinkproprio_ref as ref  # noqa: E402

STAGE_PREFIXES = {
    "vision": ("vlm.vision_tower.", "vlm.image_pos_embed.", "vlm.visual_temporal_embed.", "vlm.image_projection",
               "vlm.image_proj_norm."),
    "encoder": ("vlm.language_model.model.encoder.",),
}


class Stage(torch.nn.Module):
    """Wraps one stage function of the reference; the stage's tensors are registered as buffers (the very tensor
    objects the reference reads), so the tracer turns each into one initializer however often it is used.

    With pre_transpose, every 2-D weight is also registered transposed, and the reference's `linear` is replaced
    (while tracing) by x @ W^T read from that buffer: a bias-free linear is exported as MatMul(x, Transpose(W)), and
    constant folding would otherwise store one transposed copy of W per use (the action head uses each 4 times)."""

    def __init__(self, model, keys, fn, pre_transpose=False):
        super().__init__()
        self.fn = fn
        self.transposed = {}
        for i, k in enumerate(sorted(keys)):
            w = model.p[k]
            self.register_buffer("w%04d" % i, w)
            if pre_transpose and w.dim() == 2:
                wt = w.t().contiguous()
                self.register_buffer("t%04d" % i, wt)
                self.transposed[id(w)] = wt

    def forward(self, *xs):
        if not self.transposed:
            return self.fn(*xs)
        original = ref.linear

        def linear_pre_transposed(x, w, b=None):
            wt = self.transposed.get(id(w))
            if wt is None:
                return original(x, w, b)
            y = torch.matmul(x, wt)
            return y if b is None else y + b

        ref.linear = linear_pre_transposed
        try:
            return self.fn(*xs)
        finally:
            ref.linear = original


def stage_keys(model, stage):
    keys = [k for k, v in model.p.items() if v.is_floating_point()]
    if stage in STAGE_PREFIXES:
        return [k for k in keys if k.startswith(STAGE_PREFIXES[stage])]
    used = STAGE_PREFIXES["vision"] + STAGE_PREFIXES["encoder"]
    return [k for k in keys if not k.startswith(used) and not k.startswith(("selector.", "vlm.language_model.model.shared"))]


def export(module, args, path, input_names, output_names):
    t = time.perf_counter()
    torch.onnx.export(module, args, path, input_names=input_names, output_names=output_names, opset_version=17,
                      do_constant_folding=True)
    print("exported %s in %.1f s (%.0f MB)" % (path, time.perf_counter() - t, os.path.getsize(path) / 1e6), flush=True)


def main(argv=None):
    here = os.path.dirname(os.path.abspath(__file__))
    root = os.path.dirname(os.path.dirname(here))
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--ckpt", required=True)
    ap.add_argument("--config")
    ap.add_argument("--out", required=True, help="output folder")
    ap.add_argument("--static", default=os.path.join(root, "tests/data/demo/static.png"))
    ap.add_argument("--gripper", default=os.path.join(root, "tests/data/demo/gripper.png"))
    ap.add_argument("--token-ids", required=True, help="comma-separated prompt ids incl. <s> </s>")
    ap.add_argument("--proprio", required=True, help="comma-separated d_q floats")
    ap.add_argument("--noise", required=True, help="comma-separated act_window x action_dim initial z")
    ap.add_argument("--stages", default="vision,encoder,action",
                    help="graphs to (re)write: a comma-separated subset of vision,encoder,action, or none")
    a = ap.parse_args(argv)
    stages = set(a.stages.split(",")) - {"none"}
    if stages - {"vision", "encoder", "action"}:
        ap.error("--stages: unknown stage(s) %s" % ",".join(sorted(stages - {"vision", "encoder", "action"})))

    os.makedirs(os.path.join(a.out, "inputs"), exist_ok=True)
    sd, cfg = ref.load_checkpoint(a.ckpt, a.config)
    m = ref.ThinkProprioRef(sd, cfg, dtype=torch.float32)
    ids = [int(s) for s in a.token_ids.split(",")]
    q = [float(s) for s in a.proprio.split(",")]
    noise = np.array([float(v) for v in a.noise.split(",")], dtype=np.float32).reshape(cfg["act_window"], cfg["action_dim"])

    with torch.inference_mode():
        px_s = ref.preprocess_u8(ref.load_image(a.static), torch.float32)
        px_g = ref.preprocess_u8(ref.load_image(a.gripper), torch.float32)
        r = m.run(ref.load_image(a.static), ref.load_image(a.gripper), ids, q, noise)
    seq = r["encoder_input"].float().contiguous()
    with torch.no_grad():
        if "vision" in stages:
            vision = Stage(m, stage_keys(m, "vision"), lambda px: m.encode_image(px)["tokens"])
            export(vision, (px_s,), os.path.join(a.out, "vision.onnx"), ["pixel"], ["tokens"])
            del vision
        if "encoder" in stages:
            encoder = Stage(m, stage_keys(m, "encoder"), m.bart_encoder)
            export(encoder, (seq,), os.path.join(a.out, "encoder.onnx"), ["sequence"], ["features"])
            del encoder

        if "action" in stages:
            ctx_stage = Stage(m, ["cond_norm.weight", "cond_linear.weight"], m.context)
            feats = r["encoder_output"].float().contiguous()
            export(ctx_stage, (feats,), os.path.join(a.out, "context.onnx"), ["features"], ["context"])
            del ctx_stage
            original_time_cond = m.time_cond

            def velocity(z, cond, ctx):
                m.time_cond = lambda t: cond  # the step's conditioning is an input (computed below per step)
                try:
                    return m.velocity(z, 1.0, ctx)[0]
                finally:
                    m.time_cond = original_time_cond

            vel = Stage(m, [k for k in stage_keys(m, "action") if not k.startswith("cond_")], velocity,
                        pre_transpose=True)
            ctx = m.context(feats)
            export(vel, (torch.from_numpy(noise), m.time_cond(1.0).float(), ctx),
                   os.path.join(a.out, "velocity.onnx"), ["z", "cond", "context"], ["velocity"])
            del vel

    files = {}
    steps = cfg["num_sampling_steps"]
    tensors = [("pixel_static", px_s), ("pixel_gripper", px_g), ("encoder_input", seq), ("noise", torch.from_numpy(noise)),
               ("ref_visual_tokens", r["visual_tokens"]), ("ref_encoder_output", r["encoder_output"])]
    with torch.inference_mode():
        tensors += [("cond_step%d" % k, m.time_cond((steps - k) / steps)) for k in range(steps)]
    for name, t in tensors:
        path = os.path.join(a.out, "inputs", name + ".f32")
        t.float().contiguous().numpy().astype("<f4").tofile(path)
        files[name] = {"file": os.path.relpath(path, a.out), "shape": list(t.shape)}
    manifest = {
        "checkpoint": os.path.abspath(a.ckpt), "torch": torch.__version__, "opset": 17,
        "graphs": {"vision": "vision.onnx", "encoder": "encoder.onnx", "context": "context.onnx",
                   "velocity": "velocity.onnx"},
        "euler_steps": steps,
        "inputs": files, "token_ids": ids, "proprio": q,
        "kept": [int(k) for k in r["selector"]["kept"]] if "selector" in r else None,
        "n_encoder_tokens": int(seq.shape[0]),
        "torch_f32_actions": r["actions"].float().tolist(),
    }
    with open(os.path.join(a.out, "manifest.json"), "w") as f:
        json.dump(manifest, f, indent=1)
    print("wrote %s" % os.path.join(a.out, "manifest.json"))


if __name__ == "__main__":
    main()
