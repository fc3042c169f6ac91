#!/usr/bin/env python3
"""Writes a pruned copy of a Lightning checkpoint: the same torch.save layout ({"state_dict", "hyper_parameters"},
same key order, same tensors bit for bit) without the tensors inference never reads (spec sections 2, 3.1, 9.9; the
same set `thinkproprio convert` drops): the encoder's `embed_tokens` alias of the shared word embedding, the
Florence decoder, `lm_head`, `final_logits_bias`, `action_space_embedder.*`, and the action encoders / decoders /
global AdaLN of the action spaces other than `eef_delta`. Used to commit tests/data/trained-tiny/. Also writes
OUT.original-keys.json: [key, shape, dropped] for every tensor of the input in file order (the full layout, for
tests that compare key sets).

    /usr/bin/python3 tests/reference/prune_checkpoint.py IN.ckpt OUT.ckpt
"""
import argparse
import json
import os
import re
import sys

import torch

UNUSED = [
    r"^vlm\.language_model\.model\.encoder\.embed_tokens\.weight$",  # tied alias of ...model.shared.weight
    r"^vlm\.language_model\.model\.decoder\.",
    r"^vlm\.language_model\.lm_head\.",
    r"^vlm\.language_model\.final_logits_bias$",
    r"^action_space_embedder\.",
    r"^(action_encoders|action_decoders|adaln)\.(?!eef_delta\.)",
]


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("src")
    ap.add_argument("dst")
    a = ap.parse_args()
    ck = torch.load(a.src, map_location="cpu")
    sd = ck["state_dict"]
    shared = sd["vlm.language_model.model.shared.weight"]
    alias = sd.get("vlm.language_model.model.encoder.embed_tokens.weight")
    if alias is not None and not torch.equal(alias, shared):
        sys.exit("embed_tokens differs from shared: not an alias, refusing to drop it")
    unused = [k for k in sd if any(re.search(p, k) for p in UNUSED)]
    keep = {k: v for k, v in sd.items() if k not in unused}  # insertion order kept
    out = {"state_dict": keep}
    for k, v in ck.items():
        if k != "state_dict":
            out[k] = v
    tmp = a.dst + ".tmp"
    torch.save(out, tmp)
    os.replace(tmp, a.dst)
    with open(a.dst + ".original-keys.json", "w") as f:
        f.write("[\n" + ",\n".join(json.dumps([k, list(v.shape), k in unused]) for k, v in sd.items()) + "\n]\n")
    n_in = sum(v.numel() for v in sd.values())
    n_out = sum(v.numel() for v in keep.values())
    print("%s: kept %d of %d tensors (%d of %d values), dropped: %s"
          % (a.dst, len(keep), len(sd), n_out, n_in, ", ".join(unused)))


if __name__ == "__main__":
    main()
