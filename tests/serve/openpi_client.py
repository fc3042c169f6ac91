"""A client of `thinkproprio serve` written against the protocol as openpi's WebsocketClientPolicy speaks it
(docs/serve.md): openpi's msgpack-numpy encoding (openpi_client/msgpack_numpy.py), one binary metadata message on
connect, then one request and one reply per infer(); a text reply is the server's error. Debian's python3-websockets
(10.4, asyncio API; openpi's sync client needs websockets >= 11) and python3-msgpack."""
import functools

import msgpack
import numpy as np
import websockets


def pack_array(obj):  # openpi's: bytes keys, C-order bytes, dtype.str, shape tuple
    if isinstance(obj, (np.ndarray, np.generic)) and obj.dtype.kind in ("V", "O", "c"):
        raise ValueError(f"Unsupported dtype: {obj.dtype}")
    if isinstance(obj, np.ndarray):
        return {b"__ndarray__": True, b"data": obj.tobytes(), b"dtype": obj.dtype.str, b"shape": obj.shape}
    if isinstance(obj, np.generic):
        return {b"__npgeneric__": True, b"data": obj.item(), b"dtype": obj.dtype.str}
    return obj


def unpack_array(obj):
    if b"__ndarray__" in obj:
        return np.ndarray(buffer=obj[b"data"], dtype=np.dtype(obj[b"dtype"]), shape=obj[b"shape"])
    if b"__npgeneric__" in obj:
        return np.dtype(obj[b"dtype"]).type(obj[b"data"])
    return obj


Packer = functools.partial(msgpack.Packer, default=pack_array)
unpackb = functools.partial(msgpack.unpackb, object_hook=unpack_array)


class ServerError(RuntimeError):
    """A text message from the server: a bad request, busy, or shutting down."""


class Client:
    """async with Client(uri) as c: c.metadata; actions = (await c.infer(obs))["actions"]"""

    def __init__(self, uri, api_key=None, bearer=None):
        self.uri, self.headers, self._packer = uri, {}, Packer()
        if bearer is not None:
            self.headers["Authorization"] = f"Bearer {bearer}"
        elif api_key is not None:
            self.headers["Authorization"] = f"Api-Key {api_key}"  # what openpi's client sends

    async def __aenter__(self):
        self.ws = await websockets.connect(self.uri, compression=None, max_size=None, extra_headers=self.headers)
        self.metadata = unpackb(await self.ws.recv())
        return self

    async def __aexit__(self, *exc):
        await self.ws.close()

    async def send(self, obs):
        await self.ws.send(obs if isinstance(obs, (bytes, str)) else self._packer.pack(obs))  # raw: for tests

    async def receive(self):
        response = await self.ws.recv()
        if isinstance(response, str):
            raise ServerError(response)
        return unpackb(response)

    async def infer(self, obs):
        await self.send(obs)
        return await self.receive()
