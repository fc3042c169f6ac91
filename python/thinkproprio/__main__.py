"""python3 -m thinkproprio run MODEL.gguf --static S --gripper G --instruction TEXT [--proprio q1,...] [--seed N |
--noise Z.npy] [--threads N] [--image-size S] [--steps N] [--json]: one observation through the module, printing the
fields of the CLI's `thinkproprio run --json` (actions, actions_preclamp, kept, token_ids, proprio_ids,
n_encoder_tokens, timings_ms) for a quick check that Python and the CLI agree. Also `info`: version and system."""
import argparse
import json
import sys

import numpy as np

import thinkproprio


def run(args):
    model = thinkproprio.Model(args.model)
    ctx = model.context(threads=args.threads, image_size=args.image_size, steps=args.steps)
    proprio = [float(v) for v in args.proprio.split(",")] if args.proprio else []
    noise = None
    if args.noise:
        noise = np.load(args.noise, allow_pickle=False)
    r = ctx.predict(thinkproprio.read_image(args.static), thinkproprio.read_image(args.gripper), args.instruction,
                    proprio, noise=noise, seed=args.seed)
    out = {
        "actions": r.actions.tolist(),
        "actions_preclamp": r.actions_preclamp.tolist(),
        "kept": {"lang": r.kept["instruction"].tolist(), "prop": r.kept["proprio"].tolist(),
                 "union": r.kept["union"].tolist()},
        "token_ids": r.token_ids.tolist(),
        "proprio_ids": r.proprio_ids.tolist(),
        "n_encoder_tokens": r.n_encoder_tokens,
        "timings_ms": r.timings_ms,
    }
    if args.json:
        print(json.dumps(out))
    else:
        for row in r.actions:
            print(" ".join("%+8.4f" % v for v in row))
        print("kept visual tokens: %d of %d" % (len(r.kept["union"]), r.n_visual_tokens))
        print("total %.1f ms" % r.timings_ms["total"])


def main(argv=None):
    p = argparse.ArgumentParser(prog="python3 -m thinkproprio")
    sub = p.add_subparsers(dest="command", required=True)
    rp = sub.add_parser("run", help="run the policy on one observation (as `thinkproprio run`)")
    rp.add_argument("model")
    rp.add_argument("--static", required=True, help="static camera image (.ppm, .npy; PNG / JPEG with python3-pil)")
    rp.add_argument("--gripper", required=True, help="gripper camera image")
    rp.add_argument("--instruction", required=True)
    rp.add_argument("--proprio", default="", help="robot state, comma-separated")
    rp.add_argument("--seed", type=int, default=0)
    rp.add_argument("--noise", help="float32 .npy (act_window x action_dim): initial z at t = 1")
    rp.add_argument("--threads", type=int, default=1)
    rp.add_argument("--image-size", type=int, default=0)
    rp.add_argument("--steps", type=int, default=0)
    rp.add_argument("--json", action="store_true")
    sub.add_parser("info", help="library version, path and system info")
    argv = list(sys.argv[1:] if argv is None else argv)
    for i in range(len(argv) - 1):  # "--proprio -0.5,..." (a value starting with '-'), as the CLI takes it
        if argv[i] == "--proprio":
            argv[i:i + 2] = ["--proprio=" + argv[i + 1]]
            break
    args = p.parse_args(argv)
    try:
        if args.command == "info":
            print("thinkproprio %s (%s)\n%s" % (thinkproprio.version(), thinkproprio.library_path,
                                                thinkproprio.system_info()))
        else:
            run(args)
    except (thinkproprio.Error, OSError, ValueError, TypeError) as e:
        print("error: %s" % e, file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
