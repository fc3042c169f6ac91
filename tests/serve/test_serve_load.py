"""`thinkproprio serve` under load, on loopback, bounded in count and time (ctest serve_load): 8 concurrent clients x
50 requests with answers bitwise equal to serial ones and in order per connection; a client that disconnects
mid-request, a slow reader, a stalled sender, and a flood beyond --max-queue leave the server serving the others;
a pipelining client gets its turn, not the whole queue."""
import asyncio
import socket
import time
import unittest

import numpy as np

from serve_util import main, Client, Packer, Server, ServerError, observation, run

N_OBS, N_SEEDS = 2, 5  # distinct answers: consecutive requests of a connection differ (seed = request % N_SEEDS)


async def references(uri):
    """Serial answers, one connection, one request at a time: the expected actions per (observation, seed)."""
    async with Client(uri) as c:
        return {(k, s): (await c.infer(observation(k, seed=s)))["actions"].tobytes()
                for k in range(N_OBS) for s in range(N_SEEDS)}


class Load(unittest.TestCase):
    def test_8_clients_x_50_requests_correct_and_in_order(self):
        with Server("--contexts", 2, "--threads", 2, "--max-queue", 64, "--quiet") as s:
            async def client(i, ref):
                async with Client(s.uri) as c:
                    for r in range(50):
                        got = (await c.infer(observation(i % N_OBS, seed=r % N_SEEDS)))["actions"].tobytes()
                        self.assertEqual(got, ref[(i % N_OBS, r % N_SEEDS)], "client %d request %d" % (i, r))
                    return 50

            async def go():
                ref = await references(s.uri)
                t0 = time.monotonic()
                done = await asyncio.gather(*[client(i, ref) for i in range(8)])
                return sum(done), time.monotonic() - t0
            n, seconds = run(go())
            self.assertEqual(n, 400)
            print("8 x 50 requests in %.1f s (%.1f requests/s, loaded shared machine)" % (seconds, n / seconds))

    def test_disconnect_slow_reader_and_stalled_sender_leave_others_served(self):
        with Server("--contexts", 2, "--threads", 2, "--quiet") as s:
            async def go():
                ref = await references(s.uri)
                # a client that sends three requests and goes away before any reply
                gone = Client(s.uri)
                await gone.__aenter__()
                for r in range(3):
                    await gone.send(observation(0, seed=r))
                gone.ws.transport.abort()
                # a stalled sender: the upgrade, then half a frame header, then nothing
                raw = socket.create_connection(("127.0.0.1", s.port))
                raw.sendall(b"GET / HTTP/1.1\r\nHost: x\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
                            b"Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n\r\n\x82")
                # a slow reader: its reply waits while another client is served
                async with Client(s.uri) as slow, Client(s.uri) as other:
                    await slow.send(observation(1, seed=2))
                    for r in range(10):
                        got = (await other.infer(observation(0, seed=r % N_SEEDS)))["actions"].tobytes()
                        self.assertEqual(got, ref[(0, r % N_SEEDS)])
                    await asyncio.sleep(0.5)
                    self.assertEqual((await slow.receive())["actions"].tobytes(), ref[(1, 2)])
                raw.close()
            run(go())

    def test_a_pipelining_client_does_not_delay_the_others_by_its_queue(self):
        # 60 pipelined requests of one client against 5 sequential ones of another, no bound reached: served in
        # turn, each of the 5 waits (server_timing queue_ms) for about the one request running when it came, where
        # a first-come queue would make the first of them wait for all 60
        with Server("--contexts", 1, "--threads", 2, "--max-queue", 64, "--quiet") as s:
            async def go():
                async with Client(s.uri) as flood, Client(s.uri) as steady:
                    packer, flood_infer = Packer(), []
                    for r in range(60):
                        await flood.send(packer.pack(observation(1, seed=r % N_SEEDS)))

                    async def read_flood():
                        for _ in range(60):
                            flood_infer.append((await flood.receive())["server_timing"]["infer_ms"])
                    reader = asyncio.create_task(read_flood())
                    waits = [(await steady.infer(observation(0, seed=r)))["server_timing"]["queue_ms"]
                             for r in range(5)]
                    await reader
                    return waits, flood_infer
            waits, flood_infer = run(go())
            bound = max(flood_infer) + 2 * float(np.median(flood_infer)) + 50
            print("steady waits %s ms; flood requests took %.1f ms (median), %.1f (max); bound %.1f" %
                  ([round(w, 1) for w in waits], np.median(flood_infer), max(flood_infer), bound))
            self.assertLess(max(waits), bound)

    def test_flood_beyond_the_queue_bound(self):
        with Server("--contexts", 1, "--threads", 2, "--max-queue", 4, "--quiet") as s:
            async def go():
                ref = await references(s.uri)
                async with Client(s.uri) as flood, Client(s.uri) as steady:
                    packer = Packer()
                    for r in range(60):  # pipelined, nothing read yet
                        await flood.send(packer.pack(observation(1, seed=r % N_SEEDS)))
                    for r in range(8):   # one at a time: never refused (the flooder's newest request is instead)
                        got = (await steady.infer(observation(0, seed=r % N_SEEDS)))["actions"].tobytes()
                        self.assertEqual(got, ref[(0, r % N_SEEDS)], "steady request %d" % r)
                    busy = 0
                    for r in range(60):  # every flood request answered, in order: busy or the right actions
                        try:
                            got = (await flood.receive())["actions"].tobytes()
                            self.assertEqual(got, ref[(1, r % N_SEEDS)], "flood request %d" % r)
                        except ServerError as e:
                            self.assertTrue(str(e).startswith("busy: "), str(e))
                            busy += 1
                    return busy
            busy = run(go())
            self.assertGreater(busy, 0)
            self.assertLess(busy, 60)


if __name__ == "__main__":
    main()
