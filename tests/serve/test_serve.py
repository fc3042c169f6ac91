"""`thinkproprio serve`, the protocol (docs/serve.md), through tests/serve/openpi_client.py: metadata, healthz, actions
equal to `thinkproprio run --json` bitwise, every bad request gets its text error and the server keeps serving (the
same connection and a new one), --keys and nested / channels-first inputs, bearer-token auth, the idle timeout, the
SIGTERM drain. Loopback only; run by ctest (serve_protocol)."""
import http.client
import json
import os
import signal
import unittest

import msgpack
import numpy as np
import websockets

from serve_util import main, CLI, IMAGE_SIZE, TMP, Client, Packer, Server, ServerError, observation, run, sh, tiny_model


def write_ppm(path, rgb):
    with open(path, "wb") as f:
        f.write(b"P6\n%d %d\n255\n" % (rgb.shape[1], rgb.shape[0]) + rgb.tobytes())


def cli_run(obs, extra):
    """thinkproprio run --json on the same pixels, instruction and state."""
    a, b = os.path.join(TMP, "a.ppm"), os.path.join(TMP, "b.ppm")
    write_ppm(a, obs["observation/image"])
    write_ppm(b, obs["observation/wrist_image"])
    state = ",".join(repr(float(v)) for v in obs["observation/state"])
    return json.loads(sh([CLI, "run", tiny_model(), "--static", a, "--gripper", b, "--instruction", obs["prompt"],
                          "--proprio=" + state, "--image-size", str(IMAGE_SIZE), "--json"] + extra))


def healthz(port, path="/healthz"):
    c = http.client.HTTPConnection("127.0.0.1", port, timeout=10)  # (not urllib: it would honour http_proxy)
    c.request("GET", path)
    r = c.getresponse()
    return r.status, r.read()


def bad_requests():
    """(name, message bytes, a phrase the error must contain): every kind of bad request in docs/serve.md."""
    good = observation(0, seed=1)
    pack = Packer().pack

    def with_(key, value):
        o = dict(good)
        o[key] = value
        return pack(o)

    def without(key):
        o = dict(good)
        del o[key]
        return pack(o)

    nan_state = good["observation/state"].copy()
    nan_state[4] = np.nan
    nan_noise = np.zeros((10, 7), np.float32)
    nan_noise[2, 3] = np.inf
    o = dict(good)
    del o["observation/image"]
    truncated = pack(good)[:-5]
    bad_bytes = pack(dict(o, **{"observation/image": {b"__ndarray__": True, b"data": b"\0" * 10,
                                                                b"dtype": "|u1", b"shape": [112, 112, 3]}}))
    return [
        ("missing image", without("observation/image"), "missing key 'observation/image'"),
        ("missing wrist image", without("observation/wrist_image"), "missing key 'observation/wrist_image'"),
        ("missing state", without("observation/state"), "missing key 'observation/state'"),
        ("missing prompt", without("prompt"), "missing key 'prompt'"),
        ("float image", with_("observation/image", good["observation/image"].astype(np.float32)), "expected |u1"),
        ("int state", with_("observation/state", np.zeros(15, np.int32)), "dtype <i4, expected <f4 or <f8"),
        ("4 channels", with_("observation/image", np.zeros((112, 112, 4), np.uint8)), "expected (H, W, 3)"),
        ("non-square", with_("observation/wrist_image", np.zeros((112, 96, 3), np.uint8)), "not square"),
        ("short state", with_("observation/state", np.zeros(14, np.float32)), "expected (15,)"),
        ("NaN state", with_("observation/state", nan_state), "observation/state: value 4 is NaN"),
        ("noise shape", with_("noise", np.zeros((7, 10), np.float32)), "noise: shape (7, 10), expected (10, 7)"),
        ("noise f64", with_("noise", np.zeros((10, 7), np.float64)), "noise: dtype <f8, expected <f4"),
        ("Inf noise", with_("noise", nan_noise), "noise: value 17 is infinite"),
        ("big-endian", with_("observation/state", np.zeros(15, ">f4")), "big-endian"),
        ("byte count", bad_bytes, "needs 37632 bytes of data, got 10"),
        ("negative seed", with_("seed", -1), "seed: expected a non-negative integer"),
        ("prompt not text", with_("prompt", 7), "prompt: expected a string"),
        ("malformed msgpack", b"\xc1\x00\x01", "malformed msgpack"),
        ("truncated msgpack", truncated, "malformed msgpack"),
        ("trailing bytes", pack(good) + b"\x00", "bytes after the request map"),
        ("not a map", msgpack.packb([1, 2, 3]), "must be a msgpack map"),
        ("huge array header", b"\xdd\xff\xff\xff\xff", "malformed msgpack"),
        ("text message", "hello", "requests are binary msgpack messages"),
    ]


class Protocol(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.server = Server("--threads", 2, "--max-message-bytes", 200000)

    @classmethod
    def tearDownClass(cls):
        code = cls.server.stop()
        assert code == 0, "serve exited with %d after SIGTERM" % code

    def test_metadata_and_healthz(self):
        async def go():
            async with Client(self.server.uri) as c:
                return c.metadata
        m = run(go())
        self.assertEqual((m["action_window"], m["action_dim"], m["proprio_dim"]), (10, 7, 15))
        self.assertEqual((m["image_size"], m["vocab_size"], m["architecture"]), (IMAGE_SIZE, 51290, "thinkproprio"))
        self.assertEqual(m["keys"]["image"], "observation/image")
        self.assertRegex(m["runtime_version"], r"^\d+\.\d+\.\d+$")
        self.assertEqual(healthz(self.server.port), (200, b"OK\n"))
        self.assertEqual(healthz(self.server.port, "/")[0], 404)

    def test_actions_equal_cli_bitwise(self):
        noise = np.random.default_rng(5).standard_normal((10, 7)).astype(np.float32)
        np.save(os.path.join(TMP, "noise.npy"), noise)
        for k, (obs, extra) in enumerate([(observation(0, noise=noise), ["--noise", os.path.join(TMP, "noise.npy")]),
                                          (observation(1, seed=77), ["--seed", "77"])]):
            async def go():
                async with Client(self.server.uri) as c:
                    return await c.infer(obs)
            r = run(go())
            want = cli_run(obs, extra)
            self.assertEqual(r["actions"].dtype, np.float32)
            self.assertEqual(r["actions"].tobytes(), np.array(want["actions"], np.float32).tobytes(), "case %d" % k)
            self.assertEqual(r["kept"]["union"].tolist(), want["kept"]["union"])
            self.assertEqual(r["kept"]["instruction"].tolist(), want["kept"]["lang"])
            self.assertEqual(r["kept"]["proprio"].tolist(), want["kept"]["prop"])
            self.assertGreater(r["server_timing"]["infer_ms"], 0)
            self.assertIn("vision_ms", r["server_timing"])

    def test_bad_requests_get_errors_and_the_server_keeps_serving(self):
        good = observation(0, seed=1)

        async def go():
            async with Client(self.server.uri) as c:
                want = (await c.infer(good))["actions"]
                for name, message, phrase in bad_requests():
                    with self.assertRaises(ServerError, msg=name) as e:
                        await c.infer(message)
                    self.assertIn(phrase, str(e.exception), name)
                    self.assertTrue(str(e.exception).startswith("error: "), name)
                    self.assertEqual((await c.infer(good))["actions"].tobytes(), want.tobytes(), name)
            async with Client(self.server.uri) as c:  # a new connection
                self.assertEqual((await c.infer(good))["actions"].tobytes(), want.tobytes())
        run(go())

    def test_message_over_the_limit_gets_an_error_then_close_1009(self):
        good = observation(0, seed=1)

        async def go():
            async with Client(self.server.uri) as c:
                await c.send(Packer().pack(observation(0, seed=1, size=240)))  # 2 x 172800 image bytes > 200000
                with self.assertRaises(ServerError) as e:
                    await c.receive()
                self.assertIn("larger than --max-message-bytes (200000 bytes", str(e.exception))
                with self.assertRaises(websockets.ConnectionClosed) as closed:
                    await c.receive()
                self.assertEqual(closed.exception.code, 1009)
            async with Client(self.server.uri) as c:
                return await c.infer(good)
        self.assertEqual(run(go())["actions"].shape, (10, 7))

    def test_channels_first_nested_keys_and_numpy_scalars(self):
        obs = observation(1, seed=9)
        nested = {"observation": {"image": np.ascontiguousarray(obs["observation/image"].transpose(2, 0, 1)),
                                  "wrist_image": obs["observation/wrist_image"], "state": obs["observation/state"]},
                  "prompt": np.str_(obs["prompt"]), "seed": np.int64(9)}

        async def go():
            async with Client(self.server.uri) as c:
                return (await c.infer(obs))["actions"], (await c.infer(nested))["actions"]
        a, b = run(go())
        self.assertEqual(a.tobytes(), b.tobytes())


class Options(unittest.TestCase):
    def test_keys_remapping(self):
        obs = observation(0, seed=4)
        renamed = {"cam_high": obs["observation/image"], "cam_wrist": obs["observation/wrist_image"],
                   "qpos": obs["observation/state"], "task": obs["prompt"], "rng": 4}
        with Server("--threads", 1, "--keys", "image=cam_high,wrist_image=cam_wrist,state=qpos,prompt=task,seed=rng",
                    "--quiet") as s, Server("--threads", 1, "--quiet") as d:
            async def go():
                async with Client(s.uri) as c, Client(d.uri) as c0:
                    self.assertEqual(c.metadata["keys"]["state"], "qpos")
                    with self.assertRaises(ServerError) as e:
                        await c.infer(obs)
                    self.assertIn("missing key 'cam_high'", str(e.exception))
                    return (await c.infer(renamed))["actions"], (await c0.infer(obs))["actions"]
            a, b = run(go())
            self.assertEqual(a.tobytes(), b.tobytes())

    def test_bearer_token(self):
        token_file = os.path.join(TMP, "token")
        with open(token_file, "w") as f:
            f.write("s3cret-Token\n")
        os.chmod(token_file, 0o600)
        obs = observation(0, seed=2)
        with Server("--threads", 1, "--token-file", token_file) as s:
            async def go():
                for headers in [{}, {"bearer": "wrong"}, {"bearer": "s3cret-Toke"}, {"api_key": "nope"}]:
                    with self.assertRaises(websockets.InvalidStatusCode, msg=str(headers)) as e:
                        async with Client(s.uri, **headers):
                            pass
                    self.assertEqual(e.exception.status_code, 401)
                async with Client(s.uri, bearer="s3cret-Token") as c:
                    a = (await c.infer(obs))["actions"]
                async with Client(s.uri, api_key="s3cret-Token") as c:  # openpi's client header
                    self.assertEqual((await c.infer(obs))["actions"].tobytes(), a.tobytes())
            run(go())
            self.assertEqual(healthz(s.port), (200, b"OK\n"))  # probes carry no token
            self.assertEqual(s.stop(signal.SIGINT), 0)

    def test_idle_timeout(self):
        with Server("--threads", 1, "--idle-timeout", 0.5, "--quiet") as s:
            async def go():
                import time
                async with Client(s.uri) as c:
                    t0 = time.monotonic()
                    with self.assertRaises(websockets.ConnectionClosed) as e:
                        await c.ws.recv()  # nothing comes; the server closes after 0.5 s of idleness
                    self.assertEqual((e.exception.code, e.exception.reason), (1000, "idle timeout"))
                    self.assertGreaterEqual(time.monotonic() - t0, 0.45)
                async with Client(s.uri) as c:  # and keeps serving
                    self.assertEqual((await c.infer(observation(0, seed=1)))["actions"].shape, (10, 7))
            run(go())

    def test_sigterm_drains_running_requests_and_exits_0(self):
        # rk4:10000 makes a request take seconds (40000 velocity evaluations), so the first one is surely running
        # 1 s after it was sent, and the three behind it are surely waiting
        s = Server("--threads", 1, "--contexts", 1, "--max-queue", 8, "--sampler", "rk4:10000")
        obs = [observation(k, seed=k) for k in range(4)]

        async def go():
            import asyncio
            async with Client(s.uri) as c:
                for o in obs:
                    await c.send(o)
                await asyncio.sleep(1.0)
                s.proc.send_signal(signal.SIGTERM)
                replies = []
                try:
                    for _ in obs:
                        try:
                            replies.append((await c.receive())["actions"].shape)
                        except ServerError as e:
                            replies.append(str(e))
                    await c.ws.recv()
                except websockets.ConnectionClosed as e:
                    return replies, e.code
        replies, code = run(go())
        self.assertEqual(s.proc.wait(120), 0)  # by itself, after the drain
        s.stop()
        self.assertEqual(replies[0], (10, 7))  # the running request finished and was answered
        self.assertEqual(code, 1001)
        for r in replies[1:]:
            self.assertTrue(r.startswith("shutting down"), r)


if __name__ == "__main__":
    main()
