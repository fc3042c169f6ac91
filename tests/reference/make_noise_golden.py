#!/usr/bin/env python3
"""Writes tests/data/seed_noise_golden.json: known answers for the `--seed` noise generator, computed here from its
documented definition (README, runtime/samplers/sampler.h), not from the C++:
  SplitMix64 (Steele, Lea, Flood 2014): state += 0x9E3779B97F4A7C15; z = state;
      z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9; z = (z ^ (z >> 27)) * 0x94D049BB133111EB; word = z ^ (z >> 31)
  u = (word >> 11) * 2^-53; per pair (u1, u2): r = sqrt(-2 ln(1 - u1)), z0 = r cos(2 pi u2), z1 = r sin(2 pi u2),
  in double, each rounded to float32 (an odd count drops the last z1).
Values are stored as float32 bit patterns (hex) so the comparison is exact.

    python3 tests/reference/make_noise_golden.py [--out tests/data/seed_noise_golden.json]
"""
import argparse
import json
import math
import os
import struct

M64 = (1 << 64) - 1
ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def splitmix64(state):
    state = (state + 0x9E3779B97F4A7C15) & M64
    z = state
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & M64
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & M64
    return state, z ^ (z >> 31)


def f32_bits(x):
    return struct.unpack("<I", struct.pack("<f", x))[0]


def noise(seed, n):
    state, out = seed, []
    while len(out) < n:
        state, w1 = splitmix64(state)
        state, w2 = splitmix64(state)
        u1, u2 = (w1 >> 11) * 2.0 ** -53, (w2 >> 11) * 2.0 ** -53
        r = math.sqrt(-2.0 * math.log(1.0 - u1))
        out += [r * math.cos(2.0 * math.pi * u2), r * math.sin(2.0 * math.pi * u2)]
    return out[:n]


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default=os.path.join(ROOT, "tests", "data", "seed_noise_golden.json"))
    a = ap.parse_args()
    # SplitMix64's published first outputs for seed 0 (e.g. Vigna's splitmix64.c): a check of the word generator.
    s, w = splitmix64(0)
    assert w == 0xE220A8397B1DCDAF, hex(w)
    cases = []
    for seed, n in ((0, 70), (1, 70), (1234, 70), (M64, 70), (42, 7)):
        cases.append({"seed": str(seed), "n": n, "f32_bits": ["%08x" % f32_bits(v) for v in noise(seed, n)]})
    words = []
    st = 0
    for _ in range(4):
        st, w = splitmix64(st)
        words.append("%016x" % w)
    doc = {"generator": "tests/reference/make_noise_golden.py (from the documented definition, not the C++)",
           "splitmix64_seed0_words": words, "cases": cases}
    text = "{\n"
    for k in ("generator", "splitmix64_seed0_words"):
        text += "  %s: %s,\n" % (json.dumps(k), json.dumps(doc[k]))
    text += '  "cases": [\n' + ",\n".join("    " + json.dumps(c) for c in cases) + "\n  ]\n}\n"
    with open(a.out, "w") as f:
        f.write(text)
    print("wrote", os.path.relpath(a.out, ROOT))


if __name__ == "__main__":
    main()
