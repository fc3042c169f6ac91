#!/usr/bin/python3
"""Writes the small checkpoint / .npy fixtures in tests/data/torch/ with the real torch.save and numpy.

Run with Debian's python3 (it has python3-torch 1.13 and numpy):  /usr/bin/python3 tests/reference/make_torch_fixtures.py
The files are committed; tests/{pytorch,safetensors,npy}_test.cpp check their values exactly, so keep the two in sync.
"""
import collections
import io
import json
import os
import pickle
import struct
import sys
import types
import zipfile

import numpy as np
import torch

OUT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "data", "torch")


def path(name):
    return os.path.join(OUT, name)


def plain_state_dict():
    base = torch.arange(12, dtype=torch.float32).reshape(3, 4)
    big = torch.arange(10, dtype=torch.float32) + 100
    grid = torch.arange(24, dtype=torch.float32).reshape(4, 6)
    tied = torch.tensor([0.25, -0.75])
    sd = collections.OrderedDict()
    sd["f32"] = torch.arange(6, dtype=torch.float32).reshape(2, 3) * 0.5 - 1
    sd["f16"] = torch.tensor([1.0, -2.5, 65504.0, 2.0 ** -24, 2.0 ** -14, float("inf")], dtype=torch.float16)
    sd["bf16"] = torch.tensor([1.0, -3.0, 0.15625, 2.0 ** 100, 3.140625], dtype=torch.bfloat16)
    sd["transposed"] = base.t()              # shape (4, 3), stride (1, 4)
    sd["view"] = big[3:7]                    # storage offset 3 into a 10-element storage
    sd["view2d"] = grid[1:3, 2:5]            # offset 8, shape (2, 3), stride (6, 1)
    sd["tied_a"] = tied
    sd["tied_b"] = tied                      # the same tensor object: pickled once, then BINGET
    sd["f64"] = torch.tensor([1.0 / 3.0, -2.0], dtype=torch.float64)
    sd["i64"] = torch.tensor([-1, 2 ** 40], dtype=torch.int64)
    sd["i32"] = torch.tensor([-7, 123456], dtype=torch.int32)
    sd["i16"] = torch.tensor([-300, 300], dtype=torch.int16)
    sd["i8"] = torch.tensor([-128, 127], dtype=torch.int8)
    sd["u8"] = torch.tensor([0, 255], dtype=torch.uint8)
    sd["bool"] = torch.tensor([True, False, True])
    sd["scalar"] = torch.tensor(7.25)
    sd["empty"] = torch.zeros(0, 3)
    sd["r5"] = torch.arange(32, dtype=torch.float32).reshape(2, 2, 2, 2, 2)  # > 3 dims: MARK ... TUPLE
    return sd


class Tiny(torch.nn.Module):
    def __init__(self):
        super().__init__()
        self.dit = torch.nn.ModuleList([torch.nn.Linear(3, 2)])
        self.register_buffer("pos", torch.arange(4, dtype=torch.float32))
        with torch.no_grad():
            self.dit[0].weight.copy_(torch.tensor([[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]]) / 8)
            self.dit[0].bias.copy_(torch.tensor([0.5, -0.5]))


def lightning_checkpoint():
    m = Tiny()
    sd = m.state_dict()  # OrderedDict with a _metadata attribute (pickled with BUILD)
    ema = [v.detach().clone() * 2 for v in sd.values()]
    ema[1] = torch.nn.Parameter(ema[1])  # exercises torch._utils._rebuild_parameter
    return {
        "epoch": 3,
        "global_step": 120,
        "pytorch-lightning_version": "2.0.8",
        "state_dict": sd,
        "loops": {"fit_loop": {"state_dict": {}, "epoch_progress": {"total": {"ready": 4, "completed": 3}}}},
        "callbacks": {
            "EMA": {"ema_weights": ema},
            "ModelCheckpoint{'monitor': None}": {"best_model_path": "", "current_score": torch.tensor(0.25)},
        },
        "optimizer_states": [{
            "state": {0: {"step": torch.tensor(3.0), "exp_avg": torch.zeros(2, 3)}},
            "param_groups": [{"lr": 1e-3, "betas": (0.9, 0.999), "eps": 1e-8, "weight_decay": 0.0,
                              "amsgrad": False, "foreach": None, "params": [0, 1, 2]}],
        }],
        "lr_schedulers": [],
        "hparams_name": "kwargs",
        "hyper_parameters": {
            "dit_dim": 64,
            "rope_theta": 32.0,
            "name": "tiny",
            "flower_mode": False,
            "patch_prenorm": [False, True],
            "nested": {"a": None, "b": [1, 2.5]},
            "pair": (3, 4),
            "big": 2 ** 40,
            "neg": -70000,
            "huge": 2 ** 70,            # not an int64: skipped
            "a_tensor": torch.ones(2),  # not plain data: skipped
            "raw": b"\x00\xff",         # bytes (protocol 2: _codecs.encode): skipped
            "tags": {"x"},              # builtins.set: becomes a list
            "unicode": "h\u00e9llo \u2713",
        },
    }


def fake_class(module, name, base=object):
    """A class that pickles as `module.name` (stand-ins for OmegaConf / Lightning classes, which are not installed)."""
    parts = module.split(".")
    for i in range(1, len(parts) + 1):
        sub = ".".join(parts[:i])
        if sub not in sys.modules:
            sys.modules[sub] = types.ModuleType(sub)
            if i > 1:
                setattr(sys.modules[".".join(parts[:i - 1])], parts[i - 1], sys.modules[sub])
    cls = type(name, (base,), {})
    cls.__module__ = module
    cls.__qualname__ = name
    setattr(sys.modules[module], name, cls)
    return cls


def lenient_checkpoint():
    DictConfig = fake_class("omegaconf.dictconfig", "DictConfig")
    AttributeDict = fake_class("lightning.fabric.utilities.data", "AttributeDict", dict)
    cfg = DictConfig()  # NEWOBJ + BUILD
    cfg._content = {"lr": 1e-4}
    misc = AttributeDict(a=1)  # NEWOBJ + SETITEMS on the object
    return {
        "state_dict": collections.OrderedDict(w=torch.tensor([1.0, 2.0])),
        "hyper_parameters": {"dit_dim": 64, "optimizer": cfg, "misc": misc},
        "lr_schedulers": [{"fn": torch.mean}],
        "callbacks": {"EMA": {"ema_weights": [torch.tensor([3.0, 6.0])]}},
    }


class Evil:
    def __reduce__(self):
        return (os.system, ("echo pwned",))


# Hand-made archives whose pickle lies about storages / shapes, to test the bounds checks.
class FakeStorage:
    def __init__(self, key, numel):
        self.key, self.numel = key, numel


class FakeTensor:
    def __init__(self, storage, offset, size, stride):
        self.storage, self.offset, self.size, self.stride = storage, offset, size, stride

    def __reduce__(self):
        return (torch._utils._rebuild_tensor_v2,
                (self.storage, self.offset, self.size, self.stride, False, collections.OrderedDict()))


class FakePickler(pickle.Pickler):
    def persistent_id(self, obj):
        if isinstance(obj, FakeStorage):
            return ("storage", torch.FloatStorage, obj.key, "cpu", obj.numel)
        return None


def writestr(z, name, data, compress=zipfile.ZIP_STORED):
    info = zipfile.ZipInfo(name, date_time=(1980, 1, 1, 0, 0, 0))  # fixed timestamp: reproducible fixtures
    info.compress_type = compress
    z.writestr(info, data)


def crafted(name, tensor, records):
    buf = io.BytesIO()
    FakePickler(buf, protocol=2).dump({"state_dict": collections.OrderedDict(w=tensor)})
    with zipfile.ZipFile(path(name), "w", zipfile.ZIP_STORED) as z:
        writestr(z, "archive/data.pkl", buf.getvalue())
        for k, v in records.items():
            writestr(z, "archive/data/" + k, v)
        writestr(z, "archive/version", "3\n")


def write_safetensors(name):
    a = np.array([[1, 2], [3, 4]], dtype="<f4")
    b = np.array([1.0, -2.0, 0.5], dtype="<f2")
    c = (np.array([1.5, -4.0], dtype="<f4").view("<u4") >> 16).astype("<u2")  # bf16 bit patterns
    d = np.array([7, -9], dtype="<i8")
    e = np.array([0, 1, 255], dtype="u1")
    blobs = [("a", "F32", [2, 2], a), ("d", "I64", [2], d), ("b", "F16", [3], b), ("c", "BF16", [2], c),
             ("e", "U8", [3], e)]
    header = {"__metadata__": {"format": "pt", "config": json.dumps({"dit_dim": 64, "name": "tiny"})}}
    data = b""
    entries = {}
    for n, dt, shape, arr in blobs:
        raw = arr.tobytes()
        entries[n] = {"dtype": dt, "shape": shape, "data_offsets": [len(data), len(data) + len(raw)]}
        data += raw
    # Header keys deliberately not in data order: the reader orders tensors by offset.
    for n in ["e", "c", "b", "a", "d"]:
        header[n] = entries[n]
    h = json.dumps(header, separators=(",", ":")).encode()
    h += b" " * ((8 - len(h) % 8) % 8)
    with open(path(name), "wb") as f:
        f.write(struct.pack("<Q", len(h)) + h + data)


def write_npys():
    np.save(path("f4.npy"), np.arange(6, dtype="<f4").reshape(2, 3) * 0.25 - 0.5)
    np.save(path("f8.npy"), np.array([1.0 / 3.0, -2.0, 1e300, 0.1], dtype="<f8"))
    np.save(path("i8.npy"), np.array([[-1, 2 ** 40], [3, -4]], dtype="<i8"))
    np.save(path("i4.npy"), np.array([-5, 0, 70000], dtype="<i4"))
    np.save(path("u1.npy"), np.array([0, 1, 2, 254, 255], dtype="u1"))
    np.save(path("scalar.npy"), np.array(2.5, dtype="<f4"))
    with open(path("v2.npy"), "wb") as f:
        np.lib.format.write_array(f, np.array([1.5, -1.5, 3.0], dtype="<f4"), version=(2, 0))
    np.save(path("fortran.npy"), np.asfortranarray(np.arange(6, dtype="<f4").reshape(2, 3)))
    np.save(path("bigendian.npy"), np.arange(3, dtype=">f4"))


def main():
    os.makedirs(OUT, exist_ok=True)
    torch.save(plain_state_dict(), path("plain.pt"))
    torch.save(lightning_checkpoint(), path("lightning.ckpt"))
    torch.save({"state_dict": {"w": torch.ones(1)}, "payload": Evil()}, path("forbidden.pt"))
    torch.save(lenient_checkpoint(), path("unknown_globals.ckpt"))
    torch.save({"w": torch.ones(2)}, path("legacy.pt"), _use_new_zipfile_serialization=False)
    # The same archive as plain.pt, re-zipped with deflate.
    with zipfile.ZipFile(path("plain.pt")) as src, zipfile.ZipFile(path("deflated.pt"), "w", zipfile.ZIP_DEFLATED) as dst:
        for info in src.infolist():
            writestr(dst, info.filename, src.read(info.filename), zipfile.ZIP_DEFLATED)
    floats4 = struct.pack("<4f", 1, 2, 3, 4)
    crafted("bad_bounds.pt", FakeTensor(FakeStorage("0", 4), 0, (3, 3), (3, 1)), {"0": floats4})
    crafted("bad_offset.pt", FakeTensor(FakeStorage("0", 4), 3, (2,), (1,)), {"0": floats4})
    crafted("bad_storage_size.pt", FakeTensor(FakeStorage("0", 100), 0, (4,), (1,)), {"0": floats4})
    crafted("bad_missing_storage.pt", FakeTensor(FakeStorage("7", 4), 0, (4,), (1,)), {"0": floats4})
    crafted("good_crafted.pt", FakeTensor(FakeStorage("0", 4), 1, (3,), (1,)), {"0": floats4})
    write_safetensors("tiny.safetensors")
    write_npys()
    for n in sorted(os.listdir(OUT)):
        print(f"{os.path.getsize(path(n)):8d}  {n}")


if __name__ == "__main__":
    sys.exit(main())
