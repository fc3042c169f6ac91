// PyTorch zip checkpoints (torch.save >= 1.6, PyTorch Lightning .ckpt): a bounds-checked reader for the STORED zip
// archives torch writes (with zip64), the restricted unpickler of pickle.h for data.pkl, and a writer that produces
// the same bytes torch.save (1.13) produces for the same dict.
//
// Layout written by torch (PyTorchStreamWriter on miniz):
//   <archive>/data.pkl, <archive>/data/<key> for each storage (keys in sorted string order), <archive>/version ("3\n").
//   Local headers: version 0, flags 0x0808 (data descriptor + UTF-8), method 0, time/date 0, crc and sizes 0; then a
//   zip64 extra (0x0001: uncompressed size, compressed size written as 0, header offset; each only when that value is
//   >= 0xFFFFFFFF) when the size or the header offset is >= 0xFFFFFFFF, then an extra field "FB" + u16 length
//   + 'Z' * length that pads the entry's data to a multiple of 64 bytes. After the data a data descriptor
//   PK\7\8 + crc + sizes (u32, or u64 when the entry had the zip64 extra). The central directory repeats the real
//   values (with a zip64 extra where needed) and is always followed by a zip64 end record + locator + end record.
#include <algorithm>
#include <cstring>
#include <limits>
#include <map>
#include <set>
#include <unordered_map>

#include "base/error.h"
#include "formats/atomic_file.h"
#include "formats/checkpoint.h"
#include "formats/pickle.h"

namespace tp {

namespace {

// ------------------------------------------------------------------------------------------------ CRC-32

struct Crc32Tables {
    uint32_t t[8][256];
    Crc32Tables() {
        for (uint32_t i = 0; i < 256; ++i) {
            uint32_t c = i;
            for (int k = 0; k < 8; ++k) c = (c & 1) ? 0xEDB88320u ^ (c >> 1) : c >> 1;
            t[0][i] = c;
        }
        for (uint32_t i = 0; i < 256; ++i)
            for (int s = 1; s < 8; ++s) t[s][i] = (t[s - 1][i] >> 8) ^ t[0][t[s - 1][i] & 0xff];
    }
};

const Crc32Tables& crc_tables() {
    static const Crc32Tables tables;
    return tables;
}

uint32_t crc32_update(uint32_t crc, const uint8_t* p, size_t n) {
    const auto& T = crc_tables().t;
    uint32_t c = ~crc;
    while (n >= 8) {
        uint32_t a, b;
        std::memcpy(&a, p, 4);
        std::memcpy(&b, p + 4, 4);
        a ^= c;
        c = T[7][a & 0xff] ^ T[6][(a >> 8) & 0xff] ^ T[5][(a >> 16) & 0xff] ^ T[4][a >> 24] ^ T[3][b & 0xff] ^
            T[2][(b >> 8) & 0xff] ^ T[1][(b >> 16) & 0xff] ^ T[0][b >> 24];
        p += 8;
        n -= 8;
    }
    while (n--) c = T[0][(c ^ *p++) & 0xff] ^ (c >> 8);
    return ~c;
}

// ------------------------------------------------------------------------------------------------ zip reader

inline uint16_t rd16(const uint8_t* p) { return static_cast<uint16_t>(p[0] | (p[1] << 8)); }
inline uint32_t rd32(const uint8_t* p) {
    return uint32_t(p[0]) | (uint32_t(p[1]) << 8) | (uint32_t(p[2]) << 16) | (uint32_t(p[3]) << 24);
}
inline uint64_t rd64(const uint8_t* p) { return uint64_t(rd32(p)) | (uint64_t(rd32(p + 4)) << 32); }

struct ZipEntry {
    std::string name;
    uint64_t data_offset = 0;  // absolute offset of the entry's bytes in the file
    uint64_t size = 0;
    uint32_t crc = 0;
};

std::vector<ZipEntry> read_zip(const uint8_t* base, uint64_t size, const std::string& path) {
    constexpr uint64_t kEocd = 22;
    if (size < kEocd) fail(path, ": file of ", size, " bytes is too small for a zip archive");
    // End of central directory: the last PK\5\6 within 64 KiB + 22 of the end.
    uint64_t eocd = UINT64_MAX;
    const uint64_t lowest = size > kEocd + 0xffff ? size - kEocd - 0xffff : 0;
    for (uint64_t p = size - kEocd + 1; p-- > lowest;) {
        if (rd32(base + p) == 0x06054b50u && p + kEocd + rd16(base + p + 20) <= size) {
            eocd = p;
            break;
        }
    }
    if (eocd == UINT64_MAX) fail(path, ": zip end-of-central-directory record not found (truncated file?)");
    const uint8_t* e = base + eocd;
    if (rd16(e + 4) != 0 || rd16(e + 6) != 0) fail(path, ": multi-disk zip archives are not supported");
    uint64_t n_entries = rd16(e + 10);
    uint64_t cd_size = rd32(e + 12);
    uint64_t cd_offset = rd32(e + 16);
    uint64_t cd_limit = eocd;  // the central directory must end before this
    if (eocd >= 20 && rd32(base + eocd - 20) == 0x07064b50u) {
        const uint8_t* loc = base + eocd - 20;
        const uint64_t z64 = rd64(loc + 8);
        if (rd32(loc + 4) != 0 || rd32(loc + 16) > 1) fail(path, ": multi-disk zip64 archives are not supported");
        if (z64 > eocd - 20 || eocd - 20 - z64 < 56)
            fail(path, ": zip64 end-of-central-directory offset ", z64, " is out of range");
        const uint8_t* z = base + z64;
        if (rd32(z) != 0x06064b50u) fail(path, ": zip64 end-of-central-directory record has a bad signature");
        if (rd32(z + 16) != 0 || rd32(z + 20) != 0) fail(path, ": multi-disk zip64 archives are not supported");
        n_entries = rd64(z + 32);
        cd_size = rd64(z + 40);
        cd_offset = rd64(z + 48);
        cd_limit = z64;
    } else if (n_entries == 0xffff || cd_size == 0xffffffffu || cd_offset == 0xffffffffu) {
        fail(path, ": zip end record says zip64 but there is no zip64 locator");
    }
    if (cd_offset > cd_limit || cd_size > cd_limit - cd_offset)
        fail(path, ": zip central directory (offset ", cd_offset, ", ", cd_size, " bytes) lies outside the file");
    if (n_entries > cd_size / 46) fail(path, ": zip central directory is too small for ", n_entries, " entries");

    std::vector<ZipEntry> entries;
    entries.reserve(static_cast<size_t>(n_entries));
    uint64_t p = cd_offset;
    const uint64_t cd_end = cd_offset + cd_size;
    for (uint64_t i = 0; i < n_entries; ++i) {
        if (cd_end - p < 46) fail(path, ": zip central directory entry ", i, " is truncated");
        const uint8_t* c = base + p;
        if (rd32(c) != 0x02014b50u) fail(path, ": zip central directory entry ", i, " has a bad signature");
        const uint16_t flags = rd16(c + 8), method = rd16(c + 10);
        const uint32_t crc = rd32(c + 16);
        uint64_t comp = rd32(c + 20), uncomp = rd32(c + 24);
        const uint16_t name_len = rd16(c + 28), extra_len = rd16(c + 30), comment_len = rd16(c + 32);
        uint64_t local = rd32(c + 42);
        const uint64_t rec = 46ull + name_len + extra_len + comment_len;
        if (cd_end - p < rec) fail(path, ": zip central directory entry ", i, " is truncated");
        ZipEntry z;
        z.name.assign(reinterpret_cast<const char*>(c + 46), name_len);
        // zip64 extended information: the fields whose 32-bit value is saturated, in this order.
        const uint8_t* x = c + 46 + name_len;
        const uint8_t* x_end = x + extra_len;
        while (x_end - x >= 4) {
            const uint16_t id = rd16(x), len = rd16(x + 2);
            if (static_cast<size_t>(x_end - x - 4) < len) fail(path, ": zip entry '", z.name, "': extra field overruns its record");
            if (id == 0x0001) {
                const uint8_t* f = x + 4;
                const uint8_t* f_end = f + len;
                auto take64 = [&](uint64_t* v) {
                    if (f_end - f < 8) fail(path, ": zip entry '", z.name, "': zip64 extra field is too short");
                    *v = rd64(f);
                    f += 8;
                };
                if (uncomp == 0xffffffffu) take64(&uncomp);
                if (comp == 0xffffffffu) take64(&comp);
                if (local == 0xffffffffu) take64(&local);
            }
            x += 4 + len;
        }
        if (flags & 1) fail(path, ": zip entry '", z.name, "' is encrypted");
        if (method != 0)
            fail(path, ": zip entry '", z.name, "' is compressed (method ", method,
                 "); only STORED entries (as torch.save writes them) are supported");
        if (comp != uncomp) fail(path, ": zip entry '", z.name, "': stored entry with different compressed and uncompressed sizes");
        if (local > size || size - local < 30) fail(path, ": zip entry '", z.name, "': local header offset ", local, " is out of range");
        const uint8_t* l = base + local;
        if (rd32(l) != 0x04034b50u) fail(path, ": zip entry '", z.name, "': bad local header signature");
        const uint64_t lname = rd16(l + 26), lextra = rd16(l + 28);
        const uint64_t data = local + 30 + lname + lextra;
        if (data > cd_offset || cd_offset - data < uncomp)
            fail(path, ": zip entry '", z.name, "': data (offset ", data, ", ", uncomp, " bytes) runs past the entries region");
        if (lname != name_len || std::memcmp(l + 30, c + 46, name_len) != 0)
            fail(path, ": zip entry '", z.name, "': local header name differs from the central directory");
        z.data_offset = data;
        z.size = uncomp;
        z.crc = crc;
        entries.push_back(std::move(z));
        p += rec;
    }
    return entries;
}

// ------------------------------------------------------------------------------------------------ reader

using pickle::Value;

const char* storage_type_name(DType t) {
    switch (t) {
        case DType::F32: return "FloatStorage";
        case DType::F16: return "HalfStorage";
        case DType::BF16: return "BFloat16Storage";
        case DType::F64: return "DoubleStorage";
        case DType::I64: return "LongStorage";
        case DType::I32: return "IntStorage";
        case DType::I16: return "ShortStorage";
        case DType::I8: return "CharStorage";
        case DType::U8: return "ByteStorage";
        case DType::BOOL: return "BoolStorage";
    }
    return "?";
}

struct TorchArchive {
    std::string path;
    const uint8_t* base = nullptr;
    std::string prefix;  // "archive/"
    std::unordered_map<std::string, const ZipEntry*> by_name;

    SourceTensor resolve(const Value* v, const std::string& name) const {
        const pickle::TensorInfo& ti = *v->tensor;
        const std::string entry = prefix + "data/" + ti.key;
        auto it = by_name.find(entry);
        if (it == by_name.end()) fail(path, ": tensor ", name, ": storage '", entry, "' is missing from the archive");
        const ZipEntry& z = *it->second;
        const uint64_t es = dtype_size(ti.dtype);
        const unsigned __int128 need = static_cast<unsigned __int128>(ti.storage_numel) * es;
        if (need != z.size)
            fail(path, ": tensor ", name, ": storage '", entry, "' holds ", z.size, " bytes but its record says ",
                 ti.storage_numel, " elements of ", dtype_name(ti.dtype));
        if (ti.offset < 0) fail(path, ": tensor ", name, ": negative storage offset ", ti.offset);
        unsigned __int128 numel = 1, max_index = static_cast<unsigned __int128>(ti.offset);
        for (size_t k = 0; k < ti.shape.size(); ++k) {
            if (ti.shape[k] < 0 || ti.strides[k] < 0)
                fail(path, ": tensor ", name, ": negative size or stride in dim ", k);
            numel *= static_cast<uint64_t>(ti.shape[k]);
            if (numel > (static_cast<unsigned __int128>(1) << 62)) fail(path, ": tensor ", name, ": too many elements");
            if (ti.shape[k] > 0) max_index += static_cast<unsigned __int128>(ti.shape[k] - 1) * static_cast<uint64_t>(ti.strides[k]);
        }
        const unsigned __int128 sn = static_cast<uint64_t>(ti.storage_numel);
        if (numel > 0 ? max_index >= sn : static_cast<unsigned __int128>(ti.offset) > sn)
            fail(path, ": tensor ", name, ": size/stride/offset reach element ", static_cast<uint64_t>(max_index),
                 " of a storage of ", ti.storage_numel, " elements");
        SourceTensor t;
        t.name = name;
        t.dtype = ti.dtype;
        t.shape = ti.shape;
        t.strides = ti.strides;
        t.data = base + z.data_offset + static_cast<uint64_t>(ti.offset) * es;
        t.storage_bytes = static_cast<size_t>((ti.storage_numel - ti.offset) * static_cast<int64_t>(es));
        return t;
    }
};

void collect_state_dict(const TorchArchive& ar, const Value* dict, const std::string& where, Checkpoint* ck) {
    for (const auto& kv : dict->entries) {
        if (kv.first->kind != Value::Kind::Str) {
            ck->warnings.push_back(where + ": a key that is a " + kv.first->kind_name() + " skipped");
            continue;
        }
        if (kv.second->kind != Value::Kind::Tensor) {
            ck->warnings.push_back(where + "['" + kv.first->s + "'] is a " + kv.second->kind_name() + ", skipped");
            continue;
        }
        ck->tensors.push_back(ar.resolve(kv.second, kv.first->s));
    }
}

}  // namespace

std::unique_ptr<Checkpoint> open_pytorch(const std::string& path) { return open_pytorch(path, OpenOptions{}); }

std::unique_ptr<Checkpoint> open_pytorch(const std::string& path, const OpenOptions& options) {
    auto file = std::make_shared<MappedFile>(path);
    const std::vector<ZipEntry> entries = read_zip(file->data(), file->size(), path);

    TorchArchive ar;
    ar.path = path;
    ar.base = file->data();
    const ZipEntry* pkl = nullptr;
    for (const auto& z : entries) {
        ar.by_name.emplace(z.name, &z);
        if (pkl) continue;
        if (z.name == "data.pkl") {
            pkl = &z;
        } else if (z.name.size() > 9 && z.name.compare(z.name.size() - 9, 9, "/data.pkl") == 0 &&
                   z.name.find('/') == z.name.size() - 9) {
            pkl = &z;
            ar.prefix = z.name.substr(0, z.name.size() - 8);
        }
    }
    if (!pkl) fail(path, ": zip archive has no data.pkl (not a torch.save checkpoint)");
    auto bo = ar.by_name.find(ar.prefix + "byteorder");
    if (bo != ar.by_name.end()) {
        std::string order(reinterpret_cast<const char*>(ar.base + bo->second->data_offset),
                          static_cast<size_t>(std::min<uint64_t>(bo->second->size, 16)));
        if (order != "little") fail(path, ": checkpoint byteorder is '", order, "'; only little-endian is supported");
    }
    const uint8_t* pdata = ar.base + pkl->data_offset;
    if (crc32_update(0, pdata, static_cast<size_t>(pkl->size)) != pkl->crc)
        fail(path, ": zip entry '", pkl->name, "' fails its CRC-32 check (corrupt file)");

    pickle::UnpickleOptions popt;
    std::vector<std::string> unknown;
    popt.allow_unknown_globals = options.allow_unknown_pickle_globals;
    popt.unknown_globals = &unknown;
    auto doc = pickle::unpickle(pdata, static_cast<size_t>(pkl->size), path, popt);
    const Value* root = doc->root;
    if (root->kind != Value::Kind::Dict) fail(path, ": the checkpoint's top-level object is a ", root->kind_name(), ", not a dict");

    auto ck = std::make_unique<Checkpoint>();
    ck->path = path;
    ck->format = "pytorch";
    ck->files.push_back(file);
    for (const auto& g : unknown)
        ck->warnings.push_back("pickle global '" + g + "' is not on the allow-list: not called, its objects are ignored");

    if (const Value* sd = root->get("state_dict")) {
        if (sd->kind != Value::Kind::Dict) fail(path, ": checkpoint['state_dict'] is a ", sd->kind_name(), ", not a dict");
        collect_state_dict(ar, sd, "state_dict", ck.get());
    } else {
        bool any = false;
        for (const auto& kv : root->entries) any = any || kv.second->kind == Value::Kind::Tensor;
        if (!any) fail(path, ": checkpoint has no 'state_dict' and no tensors at its top level");
        collect_state_dict(ar, root, "checkpoint", ck.get());
    }

    if (const Value* cb = root->get("callbacks")) {
        if (const Value* ema = cb->get("EMA")) {
            if (const Value* w = ema->get("ema_weights")) {
                if (w->kind != Value::Kind::List && w->kind != Value::Kind::Tuple)
                    fail(path, ": callbacks.EMA.ema_weights is a ", w->kind_name(), ", not a list of tensors");
                for (size_t i = 0; i < w->items.size(); ++i) {
                    const std::string name = "ema_weights[" + std::to_string(i) + "]";
                    if (w->items[i]->kind != Value::Kind::Tensor)
                        fail(path, ": callbacks.EMA.", name, " is a ", w->items[i]->kind_name(), ", not a tensor");
                    ck->ema_weights.push_back(ar.resolve(w->items[i], name));
                }
            }
        }
    }

    if (const Value* hp = root->get("hyper_parameters")) {
        if (hp->kind == Value::Kind::Dict) {
            std::vector<std::string> skipped;
            ck->config = pickle::to_json(hp, "hyper_parameters", &skipped);
            for (const auto& s : skipped) ck->warnings.push_back(s + " skipped");
        } else {
            ck->warnings.push_back(std::string("hyper_parameters is a ") + hp->kind_name() + ", not a dict; ignored");
        }
    }
    return ck;
}

// ------------------------------------------------------------------------------------------------ writer

namespace {

struct PendingStorage {
    std::string key;
    const TensorToWrite* t;
    uint64_t bytes;
};

uint64_t tensor_bytes(const std::string& path, const TensorToWrite& t) {
    unsigned __int128 n = dtype_size(t.dtype);
    for (int64_t d : t.shape) {
        if (d < 0) fail(path, ": tensor ", t.name, ": negative dimension");
        n *= static_cast<uint64_t>(d);
        if (n > (static_cast<unsigned __int128>(1) << 62)) fail(path, ": tensor ", t.name, ": too large");
    }
    if (n > 0 && !t.data) fail(path, ": tensor ", t.name, ": no data");
    return static_cast<uint64_t>(n);
}

void pickle_tensor(pickle::Writer& w, const TensorToWrite& t, const std::string& key) {
    int64_t numel = 1;
    for (int64_t d : t.shape) numel *= d;
    w.global("torch._utils", "_rebuild_tensor_v2");
    w.mark();
    {
        w.mark();
        w.str("storage", true);
        w.global("torch", storage_type_name(t.dtype));
        w.str(key);
        w.str("cpu", true);
        w.integer(numel);
        w.tuple(5);
    }
    w.binpersid();
    w.integer(0);
    auto int_tuple = [&](const std::vector<int64_t>& xs) {
        if (xs.size() > 3) w.mark();
        for (int64_t x : xs) w.integer(x);
        w.tuple(xs.size());
    };
    int_tuple(t.shape);
    std::vector<int64_t> strides(t.shape.size());
    int64_t acc = 1;
    for (size_t k = t.shape.size(); k-- > 0;) {
        strides[k] = acc;
        acc *= t.shape[k];
    }
    int_tuple(strides);
    w.boolean(false);
    w.global("collections", "OrderedDict");
    w.empty_tuple();
    w.reduce();
    w.put();
    w.tuple(6);
    w.reduce();
    w.put();
}

// Dict/list items in CPython's batches of 1000 (one item: SETITEM / APPEND).
template <typename F>
void batched(pickle::Writer& w, size_t n, bool dict, F item) {
    for (size_t b = 0; b < n; b += 1000) {
        const size_t e = std::min(n, b + 1000);
        if (e - b > 1) {
            w.mark();
            for (size_t i = b; i < e; ++i) item(i);
            dict ? w.setitems() : w.appends();
        } else {
            item(b);
            dict ? w.setitem() : w.append();
        }
    }
}

class ZipWriter {
public:
    ZipWriter(AtomicFile& out, uint64_t thr) : out_(out), thr_(thr) {}

    void add(const std::string& name, const void* data, uint64_t size) {
        const uint64_t cursor = out_.offset();
        const bool z64 = size >= thr_ || cursor >= thr_;
        // torch's getPadding(): data starts at a multiple of 64 after the header, name, zip64 extra and "FB" field.
        uint64_t start = cursor + 30 + name.size() + 4;
        std::string z64x;
        if (z64) {
            std::string f;
            if (size >= thr_) {
                put64(f, size);
                put64(f, 0);  // miniz writes the local header before it knows the compressed size: torch files carry 0
            }
            if (cursor >= thr_) put64(f, cursor);
            put16(z64x, 0x0001);
            put16(z64x, static_cast<uint16_t>(f.size()));
            z64x += f;
            start += z64x.size();
        }
        const uint64_t pad = (64 - start % 64) % 64;
        std::string h;
        put32(h, 0x04034b50u);
        put16(h, 0);       // version needed
        put16(h, 0x0808);  // data descriptor + UTF-8 names
        put16(h, 0);       // stored
        put16(h, 0);       // time
        put16(h, 0);       // date
        put32(h, 0);       // crc (in the descriptor)
        put32(h, 0);
        put32(h, 0);
        put16(h, static_cast<uint16_t>(name.size()));
        put16(h, static_cast<uint16_t>(z64x.size() + 4 + pad));
        h += name;
        h += z64x;
        h += "FB";
        put16(h, static_cast<uint16_t>(pad));
        h.append(static_cast<size_t>(pad), 'Z');
        out_.write(h.data(), h.size());
        const uint8_t* p = static_cast<const uint8_t*>(data);
        uint32_t crc = 0;
        constexpr uint64_t kChunk = 64ull << 20;
        for (uint64_t done = 0; done < size;) {
            const size_t n = static_cast<size_t>(std::min(kChunk, size - done));
            crc = crc32_update(crc, p + done, n);
            out_.write(p + done, n);
            done += n;
        }
        std::string d;
        put32(d, 0x08074b50u);
        put32(d, crc);
        if (z64) {
            put64(d, size);
            put64(d, size);
        } else {
            put32(d, static_cast<uint32_t>(size));
            put32(d, static_cast<uint32_t>(size));
        }
        out_.write(d.data(), d.size());
        central_.push_back({name, crc, size, cursor});
    }

    void finish() {
        const uint64_t cd_offset = out_.offset();
        std::string cd;
        for (const auto& c : central_) {
            std::string x;
            if (c.size >= thr_ || c.offset >= thr_) {
                std::string f;
                if (c.size >= thr_) {
                    put64(f, c.size);
                    put64(f, c.size);
                }
                if (c.offset >= thr_) put64(f, c.offset);
                put16(x, 0x0001);
                put16(x, static_cast<uint16_t>(f.size()));
                x += f;
            }
            const uint32_t sz32 = c.size >= thr_ ? 0xffffffffu : static_cast<uint32_t>(c.size);
            put32(cd, 0x02014b50u);
            put16(cd, 0);  // made by
            put16(cd, 0);  // needed
            put16(cd, 0x0808);
            put16(cd, 0);
            put16(cd, 0);
            put16(cd, 0);
            put32(cd, c.crc);
            put32(cd, sz32);
            put32(cd, sz32);
            put16(cd, static_cast<uint16_t>(c.name.size()));
            put16(cd, static_cast<uint16_t>(x.size()));
            put16(cd, 0);  // comment
            put16(cd, 0);  // disk
            put16(cd, 0);  // internal attributes
            put32(cd, 0);  // external attributes
            put32(cd, c.offset >= thr_ ? 0xffffffffu : static_cast<uint32_t>(c.offset));
            cd += c.name;
            cd += x;
        }
        out_.write(cd.data(), cd.size());
        const uint64_t z64_offset = out_.offset();
        const uint64_t n = central_.size();
        std::string e;
        put32(e, 0x06064b50u);
        put64(e, 44);
        put16(e, 0x031e);
        put16(e, 0x002d);
        put32(e, 0);
        put32(e, 0);
        put64(e, n);
        put64(e, n);
        put64(e, cd.size());
        put64(e, cd_offset);
        put32(e, 0x07064b50u);
        put32(e, 0);
        put64(e, z64_offset);
        put32(e, 1);
        put32(e, 0x06054b50u);
        put16(e, 0);
        put16(e, 0);
        put16(e, static_cast<uint16_t>(std::min<uint64_t>(n, 0xffff)));
        put16(e, static_cast<uint16_t>(std::min<uint64_t>(n, 0xffff)));
        put32(e, static_cast<uint32_t>(std::min<uint64_t>(cd.size(), 0xffffffffu)));
        put32(e, cd_offset >= thr_ ? 0xffffffffu : static_cast<uint32_t>(cd_offset));
        put16(e, 0);
        out_.write(e.data(), e.size());
    }

private:
    static void put16(std::string& s, uint16_t v) {
        s.push_back(static_cast<char>(v & 0xff));
        s.push_back(static_cast<char>(v >> 8));
    }
    static void put32(std::string& s, uint32_t v) {
        for (int i = 0; i < 4; ++i) s.push_back(static_cast<char>(v >> (8 * i)));
    }
    static void put64(std::string& s, uint64_t v) {
        for (int i = 0; i < 8; ++i) s.push_back(static_cast<char>(v >> (8 * i)));
    }
    struct Central {
        std::string name;
        uint32_t crc;
        uint64_t size, offset;
    };
    AtomicFile& out_;
    uint64_t thr_;
    std::vector<Central> central_;
};

}  // namespace

void write_torch_checkpoint(const std::string& path, const std::vector<TensorToWrite>& state_dict,
                            const nlohmann::json& hyper_parameters, const std::vector<TensorToWrite>* ema_weights) {
    write_torch_checkpoint(path, state_dict, hyper_parameters, ema_weights, TorchWriteOptions{});
}

void write_torch_checkpoint(const std::string& path, const std::vector<TensorToWrite>& state_dict,
                            const nlohmann::json& hyper_parameters, const std::vector<TensorToWrite>* ema_weights,
                            const TorchWriteOptions& options) {
    if (!hyper_parameters.is_null() && !hyper_parameters.is_object())
        fail(path, ": hyper_parameters must be a JSON object");
    if (options.archive_name.empty() || options.archive_name.find('/') != std::string::npos)
        fail(path, ": invalid archive name '", options.archive_name, "'");
    std::set<std::string> names;
    for (const auto& t : state_dict)
        if (!names.insert(t.name).second) fail(path, ": duplicate tensor name ", t.name);

    std::vector<PendingStorage> storages;
    auto next_key = [&](const TensorToWrite& t) {
        std::string key = std::to_string(storages.size());
        storages.push_back({key, &t, tensor_bytes(path, t)});
        return key;
    };

    pickle::Writer w;
    w.proto();
    w.empty_dict();
    w.put();
    w.mark();
    w.str("state_dict");
    w.global("collections", "OrderedDict");
    w.empty_tuple();
    w.reduce();
    w.put();
    batched(w, state_dict.size(), true, [&](size_t i) {
        w.str(state_dict[i].name);
        pickle_tensor(w, state_dict[i], next_key(state_dict[i]));
    });
    w.str("hyper_parameters");
    w.json(hyper_parameters.is_null() ? nlohmann::json::object() : hyper_parameters);
    if (ema_weights) {
        w.str("callbacks");
        w.empty_dict();
        w.put();
        w.str("EMA");
        w.empty_dict();
        w.put();
        w.str("ema_weights");
        w.empty_list();
        w.put();
        batched(w, ema_weights->size(), false,
                [&](size_t i) { pickle_tensor(w, (*ema_weights)[i], next_key((*ema_weights)[i])); });
        w.setitem();
        w.setitem();
    }
    w.setitems();
    w.stop();

    // torch writes the storages in sorted string order of their keys ("0", "1", "10", "11", ..., "2", ...).
    std::vector<const PendingStorage*> order;
    for (const auto& s : storages) order.push_back(&s);
    std::sort(order.begin(), order.end(), [](const PendingStorage* a, const PendingStorage* b) { return a->key < b->key; });

    const std::string prefix = options.archive_name + "/";
    AtomicFile out(path);
    ZipWriter zip(out, options.zip64_threshold);
    zip.add(prefix + "data.pkl", w.out().data(), w.out().size());
    for (const PendingStorage* s : order) zip.add(prefix + "data/" + s->key, s->t->data, s->bytes);
    zip.add(prefix + "version", "3\n", 2);
    zip.finish();
    out.commit();
}

}  // namespace tp
