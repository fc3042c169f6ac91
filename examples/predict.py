#!/usr/bin/env python3
"""The Python twin of examples/predict.c, through the thinkproprio module (ctypes over libthinkproprio.so).

    python3 predict.py MODEL.gguf STATIC.ppm GRIPPER.ppm INSTRUCTION [PROPRIO [SEED]]

Prints what predict.c prints: the action chunk, every value exact (%.9g reads back as the same float), then the kept
visual tokens. Exit status 0 on success, 1 on a failure (with the library's message), 2 on bad usage."""
import sys

import thinkproprio


def main(argv):
    if not 5 <= len(argv) <= 7:
        print("usage: predict.py MODEL.gguf STATIC.ppm GRIPPER.ppm INSTRUCTION [PROPRIO [SEED]]", file=sys.stderr)
        return 2
    try:
        model = thinkproprio.Model(argv[1])
        ctx = model.context(threads=2)
        proprio = [float(v) for v in argv[5].split(",")] if len(argv) > 5 and argv[5] else []
        seed = int(argv[6]) if len(argv) > 6 else 0
        r = ctx.predict(thinkproprio.read_image(argv[2]), thinkproprio.read_image(argv[3]), argv[4], proprio, seed=seed)
    except (thinkproprio.Error, OSError, ValueError) as e:
        print("[thinkproprio error] %s" % e, file=sys.stderr)
        return 1
    T, A = r.actions.shape
    print("actions (%d x %d):" % (T, A))
    for row in r.actions:
        print(" ".join("%.9g" % v for v in row))
    kept = r.kept["union"]
    print("kept %d visual tokens:%s" % (len(kept), "".join(" %d" % i for i in kept)))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
