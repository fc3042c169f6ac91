#!/usr/bin/env python3
"""How often a model's kept visual-token set differs from a reference model's over recorded episodes.

    scripts/kept_set_flips.py --ref REF.gguf MODEL.gguf [MODEL.gguf ...] [--cli build/bin/thinkproprio]
        [--episodes tests/data/episodes] [--threads 1]

One `thinkproprio bench --episode DIR ... --json` process per model runs every step of every episode folder
(docs/episodes.md: the step's views, instruction, proprio and documented noise seed); per model it prints the steps
whose kept set (the union of both branches' votes) differs from the reference's, the mean number of differing
tokens on those steps, and the largest / mean absolute difference of the pre-clamp actions. Standard library only.
Results do not depend on --threads (bitwise determinism); the reference is usually the f32 conversion of the same
checkpoint.
"""
import argparse
import json
import os
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def observations(cli, model, episodes, threads):
    cmd = [cli, "bench", model, "--threads", str(threads), "--warmup", "0", "--json"]
    for d in episodes:
        cmd += ["--episode", d]
    p = subprocess.run(cmd, capture_output=True, text=True)
    if p.returncode != 0:
        sys.exit("kept_set_flips: %s failed (exit %d): %s" % (" ".join(cmd), p.returncode, p.stderr.strip()))
    return json.loads(p.stdout.strip().splitlines()[-1])["observations"]


def compare(ref, obs):
    flips = tokens = 0
    dmax = dsum = 0.0
    n = 0
    for a, b in zip(ref, obs):
        ka, kb = set(a["kept"]), set(b["kept"])
        if ka != kb:
            flips += 1
            tokens += len(ka ^ kb)
        for x, y in zip(a["actions_preclamp"], b["actions_preclamp"]):
            dmax = max(dmax, abs(x - y))
            dsum += abs(x - y)
            n += 1
    return {"steps": len(obs), "flipped": flips, "tokens_per_flip": tokens / flips if flips else 0.0,
            "max_abs_action_diff": dmax, "mean_abs_action_diff": dsum / n if n else 0.0}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cli", default=os.path.join(ROOT, "build", "bin", "thinkproprio"))
    ap.add_argument("--ref", required=True, help="reference model (e.g. the f32 conversion)")
    ap.add_argument("--episodes", default=os.path.join(ROOT, "tests", "data", "episodes"))
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--json", action="store_true", help="one JSON object per model instead of the table")
    ap.add_argument("models", nargs="+")
    a = ap.parse_args(argv)
    eps = sorted(os.path.join(a.episodes, d) for d in os.listdir(a.episodes)
                 if os.path.isdir(os.path.join(a.episodes, d)))
    if not eps:
        sys.exit("kept_set_flips: no episode folders under %s" % a.episodes)
    ref = observations(a.cli, a.ref, eps, a.threads)
    if not a.json:
        print("%d steps of %s; reference %s" % (len(ref), ", ".join(os.path.basename(e) for e in eps), a.ref))
        print("| model | kept set differs | tokens per flip | max abs action diff | mean abs action diff |")
        print("|---|---|---|---|---|")
    for m in a.models:
        r = compare(ref, observations(a.cli, m, eps, a.threads))
        if a.json:
            print(json.dumps(dict(r, model=m)))
        else:
            print("| %s | %d of %d | %.2f | %.3g | %.3g |" % (os.path.basename(m), r["flipped"], r["steps"],
                                                          r["tokens_per_flip"], r["max_abs_action_diff"],
                                                          r["mean_abs_action_diff"]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
