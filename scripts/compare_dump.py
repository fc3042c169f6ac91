#!/usr/bin/env python3
"""Compare a `thinkproprio run --dump DIR` folder with a golden case folder: max abs difference per intermediate.
Usage: compare_dump.py DUMP_DIR GOLDEN_DIR   (numpy only)"""
import json, sys, os
import numpy as np

dump, gold = sys.argv[1], sys.argv[2]
names = ["noise", "pixel_static", "davit_static", "visual_tokens", "selector_lang_argmax", "selector_prop_argmax",
         "context_token", "encoder_input", "encoder_output", "context", "velocity_step0", "velocity_step1",
         "velocity_step2", "velocity_step3", "actions_preclamp", "actions"]
for n in names:
    a_p, b_p = os.path.join(dump, n + ".npy"), os.path.join(gold, n + ".npy")
    if not (os.path.exists(a_p) and os.path.exists(b_p)):
        print(f"{n:22s} missing in {'dump' if not os.path.exists(a_p) else 'golden'}")
        continue
    a, b = np.load(a_p), np.load(b_p)
    if a.shape != b.shape:
        print(f"{n:22s} shape {a.shape} vs golden {b.shape}")
        continue
    if a.dtype.kind in "iu":
        bad = np.nonzero(a != b)[0]
        print(f"{n:22s} {len(bad)} mismatches" + (f" first at {bad[:5]}: {a[bad[:5]]} vs {b[bad[:5]]}" if len(bad) else ""))
    else:
        d = np.abs(a.astype(np.float64) - b.astype(np.float64))
        print(f"{n:22s} max abs diff {d.max():.3e}   (max |golden| {np.abs(b).max():.3e})")
