# python3 fuzz/make_gguf_seeds.py fuzz/corpus/gguf: writes small GGUF seeds: every metadata value type, tensors of every type, the checksum
# array, a thinkproprio-looking header. (Run once; the outputs are committed.)
import struct, sys, zlib

def s(x): b = x.encode(); return struct.pack("<Q", len(b)) + b
def kv(key, t, payload): return s(key) + struct.pack("<I", t) + payload

def crc32c(data):
    crc = 0xFFFFFFFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = (crc >> 1) ^ (0x82F63B78 & -(crc & 1))
    return crc ^ 0xFFFFFFFF

def gguf(kvs, tensors, checksums):
    align = 32
    meta = [kv("general.alignment", 4, struct.pack("<I", align))] + kvs
    if checksums:
        meta.append(kv("thinkproprio.tensor_crc32c", 9, struct.pack("<IQ", 4, len(tensors)) +
                       b"".join(struct.pack("<I", crc32c(d)) for _, _, _, d in tensors)))
    head = b"GGUF" + struct.pack("<IQQ", 3, len(tensors), len(meta)) + b"".join(meta)
    off = 0
    for name, typ, dims, data in tensors:
        head += s(name) + struct.pack("<I", len(dims)) + b"".join(struct.pack("<Q", d) for d in dims)
        head += struct.pack("<IQ", typ, off)
        off += (len(data) + align - 1) // align * align
    head += b"\0" * (-len(head) % align)
    blob = b""
    for _, _, _, data in tensors:
        blob += data + b"\0" * (-len(data) % align)
    return head + blob

values = [
    kv("general.architecture", 8, s("thinkproprio")),
    kv("u8", 0, b"\x07"), kv("i8", 1, b"\xf9"), kv("u16", 2, struct.pack("<H", 700)), kv("i16", 3, struct.pack("<h", -7)),
    kv("u32", 4, struct.pack("<I", 70000)), kv("i32", 5, struct.pack("<i", -70000)), kv("f32", 6, struct.pack("<f", 1.5)),
    kv("bool", 7, b"\x01"), kv("u64", 10, struct.pack("<Q", 1 << 40)), kv("i64", 11, struct.pack("<q", -(1 << 40))),
    kv("f64", 12, struct.pack("<d", 2.25)),
    kv("arr.str", 9, struct.pack("<IQ", 8, 2) + s("a b") + s("c")),
    kv("arr.i32", 9, struct.pack("<IQ", 5, 3) + struct.pack("<iii", 1, 2, 3)),
]
f32 = struct.pack("<8f", *[i * 0.5 for i in range(8)])
f16 = struct.pack("<4e", 1.0, -2.0, 0.5, 3.0)
bf16 = struct.pack("<4H", 0x3f80, 0xc000, 0x3f00, 0x4040)
q8 = struct.pack("<e", 0.1) + bytes(range(32))
q4 = struct.pack("<e", 0.2) + bytes(range(16))
tensors = [("t.f32", 0, [4, 2], f32), ("t.f16", 1, [4], f16), ("t.bf16", 30, [4], bf16), ("t.q8_0", 8, [32], q8),
           ("t.q4_0", 2, [32], q4)]
out = sys.argv[1]
open(out + "/values_and_tensors.gguf", "wb").write(gguf(values, tensors, True))
open(out + "/no_checksums.gguf", "wb").write(gguf(values[:1], tensors[:2], False))
open(out + "/empty.gguf", "wb").write(gguf([], [], False))
tok = [kv("general.architecture", 8, s("thinkproprio")), kv("tokenizer.ggml.model", 8, s("gpt2")),
       kv("tokenizer.ggml.tokens", 9, struct.pack("<IQ", 8, 4) + s("<s>") + s("</s>") + s("a") + s("aa")),
       kv("tokenizer.ggml.merges", 9, struct.pack("<IQ", 8, 1) + s("a a")),
       kv("tokenizer.ggml.bos_token_id", 4, struct.pack("<I", 0)), kv("tokenizer.ggml.eos_token_id", 4, struct.pack("<I", 1))]
open(out + "/tokenizer_keys.gguf", "wb").write(gguf(tok, tensors[:1], True))
