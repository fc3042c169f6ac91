"""Shared by the `thinkproprio serve` tests: the tiny model, observations, a server process on a free loopback port.
Environment (set by ctest, CMakeLists.txt): TP_CLI (the thinkproprio executable), TP_SOURCE_DIR, TP_TMP."""
import asyncio
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from openpi_client import Client, ServerError, Packer, unpackb  # noqa: E402,F401

CLI = os.environ["TP_CLI"]
SRC = os.environ["TP_SOURCE_DIR"]
if os.environ.get("TP_TMP"):
    os.makedirs(os.environ["TP_TMP"], exist_ok=True)
TMP = tempfile.mkdtemp(prefix="serve.", dir=os.environ.get("TP_TMP"))
IMAGE_SIZE = 112  # the tiny model at 112 px (its contexts resize; 4x less vision work than 224)


def sh(args):
    r = subprocess.run(args, capture_output=True, text=True)
    if r.returncode != 0:
        raise AssertionError("%s failed (%d): %s %s" % (args, r.returncode, r.stdout, r.stderr))
    return r.stdout


def tiny_model():
    """The synthetic tiny ThinkProprio model (synth seed 11, f32), as tests/tiny_fixture.h makes it."""
    path = os.path.join(TMP, "tiny.gguf")
    if not os.path.exists(path):
        ckpt = os.path.join(TMP, "tiny.safetensors")
        sh([CLI, "synth", "--config", "tiny", "--seed", "11", "--out", ckpt])
        sh([CLI, "convert", ckpt, "--out", path, "--type", "f32", "--embed-type", "f32", "--quiet",
            "--tokenizer", os.path.join(SRC, "tests", "data", "florence2", "tokenizer.json")])
    return path


def observation(k, seed=None, noise=None, size=IMAGE_SIZE):
    """Observation k: pseudo-random images and state from k, an instruction, optional seed / noise."""
    rng = np.random.default_rng(1000 + k)
    obs = {"observation/image": rng.integers(0, 256, (size, size, 3), dtype=np.uint8),
           "observation/wrist_image": rng.integers(0, 256, (size, size, 3), dtype=np.uint8),
           "observation/state": rng.uniform(-0.8, 0.8, 15).astype(np.float32),
           "prompt": ["push the red block to the left", "move to the pink block\n  and stop"][k % 2]}
    if seed is not None:
        obs["seed"] = seed
    if noise is not None:
        obs["noise"] = noise
    return obs


class Server:
    """`thinkproprio serve MODEL --port 0 ...` on loopback; stop() sends SIGTERM and returns the exit status."""

    def __init__(self, *args, model=None):
        self.log = open(os.path.join(TMP, "server.log"), "ab")
        self.proc = subprocess.Popen([CLI, "serve", model or tiny_model(), "--port", "0", "--image-size",
                                      str(IMAGE_SIZE)] + [str(a) for a in args],
                                     stdout=subprocess.PIPE, stderr=self.log, text=True)
        line = self.proc.stdout.readline()
        m = re.search(r"listening on ws://[0-9.]+:(\d+)", line)
        if not m:
            self.proc.kill()
            raise AssertionError("serve did not start: %r (log %s)" % (line, os.path.join(TMP, "server.log")))
        self.port = int(m.group(1))
        self.uri = "ws://127.0.0.1:%d" % self.port

    def stop(self, sig=signal.SIGTERM, timeout=60):
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        code = self.proc.wait(timeout)
        self.proc.stdout.close()
        self.log.close()
        return code

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        code = self.stop()
        if exc[0] is None and code != 0:
            raise AssertionError("serve exited with %d after SIGTERM" % code)


def run(coro):
    return asyncio.run(asyncio.wait_for(coro, 240))


def main():
    """unittest.main; on success the temporary folder goes, on failure the server log's tail is printed."""
    import unittest
    result = unittest.main(verbosity=2, exit=False).result
    if result.wasSuccessful():
        shutil.rmtree(TMP, True)
        sys.exit(0)
    log = os.path.join(TMP, "server.log")
    if os.path.exists(log):
        print("--- last lines of %s:\n%s" % (log, "".join(open(log, errors="replace").readlines()[-40:])))
    sys.exit(1)
