#!/usr/bin/env python3
"""Load benchmark of `thinkproprio serve` on loopback: for each --contexts value, start a server, run --clients
closed-loop clients (each sends its next request when the last reply came) of --requests requests each after
--warmup, and print the client-side round-trip latency (p50, p99), the throughput, the server's own timings and its CPU time
per request (user + system of all its threads: on a shared machine the one number that does not include waiting
for a core).

    scripts/serve_bench.py --cli build/bin/thinkproprio --model tiny.gguf --contexts 1,2,4 --threads 2 \\
        --clients 8 --requests 50 [--image-size 224] [--json]

Each context gets threads / contexts threads (at least 1: with more contexts than --threads, the cores are
oversubscribed, and the table says so). Needs Debian's python3-websockets, python3-msgpack and python3-numpy."""
import argparse
import asyncio
import json
import os
import re
import subprocess
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "tests", "serve"))
from openpi_client import Client  # noqa: E402


def observation(k, size):
    rng = np.random.default_rng(1000 + k)
    return {"observation/image": rng.integers(0, 256, (size, size, 3), dtype=np.uint8),
            "observation/wrist_image": rng.integers(0, 256, (size, size, 3), dtype=np.uint8),
            "observation/state": rng.uniform(-0.8, 0.8, 15).astype(np.float32),
            "prompt": "push the red block to the left", "seed": k}


async def client(uri, k, size, warmup, requests, out):
    async with Client(uri) as c:
        obs = observation(k, size)
        for _ in range(warmup):
            await c.infer(obs)
        out["ready"] += 1
        if out["ready"] == out["clients"]:
            out["t0"] = time.perf_counter()  # the timed part starts once every client is warm
            out["cpu0"] = cpu_seconds(out["pid"])
            out["start"].set()
        await out["start"].wait()
        for _ in range(requests):
            t0 = time.perf_counter()
            r = await c.infer(obs)
            out["latency"].append((time.perf_counter() - t0) * 1000)
            out["infer"].append(r["server_timing"]["infer_ms"])
            out["queue"].append(r["server_timing"]["queue_ms"])


def cpu_seconds(pid):
    """User + system CPU time of a process (Linux /proc), every thread included."""
    fields = open("/proc/%d/stat" % pid).read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


async def measure(uri, pid, clients, size, warmup, requests):
    out = {"start": asyncio.Event(), "ready": 0, "clients": clients, "latency": [], "infer": [], "queue": [],
           "pid": pid}
    await asyncio.gather(*[client(uri, k, size, warmup, requests, out) for k in range(clients)])
    wall = time.perf_counter() - out["t0"]
    cpu = cpu_seconds(pid) - out["cpu0"]
    lat = np.array(out["latency"])
    return {"requests": len(lat), "wall_s": wall, "throughput_rps": len(lat) / wall,
            "server_cpu_ms_per_request": cpu * 1000 / len(lat),
            "p50_ms": float(np.percentile(lat, 50)), "p99_ms": float(np.percentile(lat, 99)),
            "infer_ms_mean": float(np.mean(out["infer"])), "queue_ms_mean": float(np.mean(out["queue"]))}


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cli", required=True)
    ap.add_argument("--model", required=True)
    ap.add_argument("--contexts", default="1,2,4")
    ap.add_argument("--threads", type=int, default=os.cpu_count())
    ap.add_argument("--clients", type=int, default=8)
    ap.add_argument("--requests", type=int, default=50)
    ap.add_argument("--warmup", type=int, default=2)
    ap.add_argument("--image-size", type=int, default=224)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    rows = []
    for n in [int(x) for x in a.contexts.split(",")]:
        threads = max(a.threads, n)
        proc = subprocess.Popen([a.cli, "serve", a.model, "--port", "0", "--contexts", str(n), "--threads", str(threads),
                                 "--max-queue", str(max(16, a.clients)), "--quiet"], stdout=subprocess.PIPE, text=True)
        try:
            port = re.search(r"listening on ws://[0-9.]+:(\d+)", proc.stdout.readline()).group(1)
            load = os.getloadavg()[0]
            r = asyncio.run(measure("ws://127.0.0.1:%s" % port, proc.pid, a.clients, a.image_size, a.warmup, a.requests))
        finally:
            proc.terminate()
            proc.wait(120)
        r.update(contexts=n, threads=threads, clients=a.clients, load_before=load, load_after=os.getloadavg()[0],
                 oversubscribed=threads > (os.cpu_count() or 1))
        rows.append(r)
        if not a.json:
            print("contexts %d (threads %d%s), %d clients x %d requests: p50 %.1f ms, p99 %.1f ms, %.2f requests/s; "
                  "server infer %.1f ms, queue %.1f ms (mean), CPU %.1f ms per request; load average %.1f -> %.1f" %
                  (n, threads, ", oversubscribed" if r["oversubscribed"] else "", a.clients, a.requests, r["p50_ms"],
                   r["p99_ms"], r["throughput_rps"], r["infer_ms_mean"], r["queue_ms_mean"],
                   r["server_cpu_ms_per_request"], load,
                   r["load_after"]), flush=True)
    if a.json:
        print(json.dumps(rows))


if __name__ == "__main__":
    main()
