#!/usr/bin/env python3
"""Writes tests/data/npy/numpy_*.npy: numpy.save's own bytes for the arrays tests/npy_test.cpp writes with our .npy
writer, so the test can require byte-identical output without numpy at test time.

    /usr/bin/python3 tests/reference/make_npy_fixtures.py      (numpy 1.24, Debian 12)
"""
import os

import numpy as np

OUT = os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))), "tests", "data", "npy")

ARRAYS = {
    "f": np.array([1.5, -2.0, 3.25, 0.0, -0.0, 1e-38], dtype=np.float32).reshape(2, 3),
    "d": np.array([0.1, -1e300], dtype=np.float64),
    "i": np.array([-3, 2 ** 60, 7], dtype=np.int64).reshape(3, 1),
    "u": np.array([9, 200], dtype=np.uint8),
    "s": np.array(1.5, dtype=np.float32),
    "e": np.zeros((0, 5), dtype=np.float32),
}

if __name__ == "__main__":
    os.makedirs(OUT, exist_ok=True)
    for name, a in ARRAYS.items():
        np.save(os.path.join(OUT, "numpy_%s.npy" % name), a)
    print("wrote %d files to %s (numpy %s)" % (len(ARRAYS), OUT, np.__version__))
