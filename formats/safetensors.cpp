// safetensors reader and writer. Layout: u64 little-endian header length N, N bytes of JSON (padded with spaces to a
// multiple of 8 by the reference writer), then the data region. Each tensor entry is
//   "name": {"dtype": "F32", "shape": [2, 3], "data_offsets": [begin, end]}   (offsets relative to the data region)
// and "__metadata__" is an optional string -> string map.
#include <algorithm>
#include <cstring>
#include <limits>
#include <set>

#include "base/error.h"
#include "formats/atomic_file.h"
#include "formats/checkpoint.h"

namespace tp {

namespace {

constexpr uint64_t kMaxHeader = 100000000;  // the reference implementation's cap (100 MB)

// numel * elem_size with overflow detection; false on overflow or a negative dim.
bool checked_bytes(const std::vector<int64_t>& shape, size_t elem, uint64_t* out) {
    unsigned __int128 n = elem;
    for (int64_t d : shape) {
        if (d < 0) return false;
        n *= static_cast<uint64_t>(d);
        if (n > std::numeric_limits<uint64_t>::max() / 2) return false;
    }
    *out = static_cast<uint64_t>(n);
    return true;
}

std::vector<int64_t> contiguous_strides(const std::vector<int64_t>& shape) {
    std::vector<int64_t> s(shape.size());
    int64_t acc = 1;
    for (size_t k = shape.size(); k-- > 0;) {
        s[k] = acc;
        acc *= shape[k];
    }
    return s;
}

}  // namespace

std::unique_ptr<Checkpoint> open_safetensors(const std::string& path) {
    auto file = std::make_shared<MappedFile>(path);
    const uint8_t* base = file->data();
    const uint64_t size = file->size();
    if (size < 8) fail(path, ": file of ", size, " bytes is too small for a safetensors header");
    uint64_t hlen = 0;
    for (int i = 7; i >= 0; --i) hlen = (hlen << 8) | base[i];
    if (hlen > kMaxHeader) fail(path, ": safetensors header length ", hlen, " exceeds the limit of ", kMaxHeader);
    if (hlen > size - 8)
        fail(path, ": safetensors header length ", hlen, " exceeds the file size of ", size, " bytes (truncated?)");
    if (hlen < 2) fail(path, ": safetensors header of ", hlen, " bytes is too short");

    nlohmann::json header;
    try {
        header = nlohmann::json::parse(reinterpret_cast<const char*>(base + 8),
                                       reinterpret_cast<const char*>(base + 8 + hlen));
    } catch (const std::exception& e) {
        fail(path, ": safetensors header is not valid JSON: ", e.what());
    }
    if (!header.is_object()) fail(path, ": safetensors header is not a JSON object");

    auto ck = std::make_unique<Checkpoint>();
    ck->path = path;
    ck->format = "safetensors";
    ck->files.push_back(file);

    const uint8_t* data_region = base + 8 + hlen;
    const uint64_t data_len = size - 8 - hlen;

    struct Pending {
        uint64_t begin;
        SourceTensor t;
    };
    std::vector<Pending> pending;
    for (auto it = header.begin(); it != header.end(); ++it) {
        const std::string& name = it.key();
        const nlohmann::json& v = it.value();
        if (name == "__metadata__") {
            if (v.is_null()) continue;
            if (!v.is_object()) fail(path, ": __metadata__ is not an object");
            for (auto m = v.begin(); m != v.end(); ++m) {
                if (!m.value().is_string())
                    fail(path, ": __metadata__ key '", m.key(), "' is not a string (safetensors metadata is string -> string)");
                ck->metadata[m.key()] = m.value();
            }
            continue;
        }
        if (!v.is_object()) fail(path, ": tensor ", name, ": header entry is not an object");
        auto dt = v.find("dtype");
        if (dt == v.end() || !dt->is_string()) fail(path, ": tensor ", name, ": missing or non-string dtype");
        SourceTensor t;
        t.name = name;
        if (!parse_dtype_name(dt->get<std::string>(), &t.dtype))
            fail(path, ": tensor ", name, ": unsupported dtype '", dt->get<std::string>(), "'");
        auto sh = v.find("shape");
        if (sh == v.end() || !sh->is_array()) fail(path, ": tensor ", name, ": missing or non-array shape");
        for (const auto& d : *sh) {
            if (!d.is_number_integer() || d.get<int64_t>() < 0)
                fail(path, ": tensor ", name, ": shape ", sh->dump(), " has a non-integer or negative dimension");
            t.shape.push_back(d.get<int64_t>());
        }
        auto off = v.find("data_offsets");
        if (off == v.end() || !off->is_array() || off->size() != 2 || !(*off)[0].is_number_unsigned() ||
            !(*off)[1].is_number_unsigned())
            fail(path, ": tensor ", name, ": data_offsets must be two non-negative integers");
        const uint64_t b = (*off)[0].get<uint64_t>(), e = (*off)[1].get<uint64_t>();
        if (b > e) fail(path, ": tensor ", name, ": data_offsets [", b, ", ", e, "] are reversed");
        if (e > data_len)
            fail(path, ": tensor ", name, ": data_offsets [", b, ", ", e, "] fall outside the data region of ", data_len,
                 " bytes");
        uint64_t need = 0;
        if (!checked_bytes(t.shape, dtype_size(t.dtype), &need))
            fail(path, ": tensor ", name, ": shape ", sh->dump(), " is too large");
        if (need != e - b)
            fail(path, ": tensor ", name, ": shape ", sh->dump(), " of ", dtype_name(t.dtype), " needs ", need,
                 " bytes but data_offsets span ", e - b);
        t.strides = contiguous_strides(t.shape);
        t.data = data_region + b;
        t.storage_bytes = e - b;
        pending.push_back({b, std::move(t)});
    }
    std::stable_sort(pending.begin(), pending.end(), [](const Pending& x, const Pending& y) {
        return x.begin != y.begin ? x.begin < y.begin : x.t.storage_bytes < y.t.storage_bytes;
    });
    // As the reference implementation requires: the regions tile the data region exactly, in offset order, with no
    // overlap (two tensors sharing bytes) and no gap (bytes that belong to no tensor), up to its last byte.
    uint64_t covered = 0;
    const std::string* prev = nullptr;
    for (const Pending& p : pending) {
        const uint64_t end = p.begin + p.t.storage_bytes;
        if (p.begin < covered)
            fail(path, ": tensor ", p.t.name, ": data_offsets [", p.begin, ", ", end, "] overlap tensor ", *prev,
                 " (which ends at ", covered, ")");
        if (p.begin > covered)
            fail(path, ": tensor ", p.t.name, ": data_offsets [", p.begin, ", ", end, "] leave bytes [", covered, ", ",
                 p.begin, ") of the data region unused", prev ? " after tensor " + *prev : std::string());
        covered = end;
        prev = &p.t.name;
    }
    if (covered != data_len)
        fail(path, ": the data region has ", data_len, " bytes but the tensors cover only ", covered,
             pending.empty() ? std::string() : " (the last is " + *prev + ")");
    for (auto& p : pending) ck->tensors.push_back(std::move(p.t));

    auto cfg = ck->metadata.find("config");
    if (cfg != ck->metadata.end()) {
        try {
            ck->config = nlohmann::json::parse(cfg->get<std::string>());
        } catch (const std::exception& e) {
            fail(path, ": __metadata__ key 'config' is not valid JSON: ", e.what());
        }
        if (!ck->config->is_object()) fail(path, ": __metadata__ key 'config' is not a JSON object");
    }
    return ck;
}

void write_safetensors(const std::string& path, const std::vector<TensorToWrite>& tensors,
                       const nlohmann::json& metadata) {
    if (!metadata.is_null() && !metadata.is_object()) fail(path, ": safetensors metadata must be an object of strings");
    // Larger elements first (stable), as the reference writer orders by dtype: every tensor then starts at a multiple
    // of its element size, since the data region starts 8-aligned and the regions are contiguous.
    std::vector<const TensorToWrite*> order;
    std::set<std::string> names;
    for (const auto& t : tensors) {
        if (t.name.empty() || t.name == "__metadata__") fail(path, ": invalid tensor name '", t.name, "'");
        if (!names.insert(t.name).second) fail(path, ": duplicate tensor name ", t.name);
        order.push_back(&t);
    }
    std::stable_sort(order.begin(), order.end(), [](const TensorToWrite* a, const TensorToWrite* b) {
        return dtype_size(a->dtype) > dtype_size(b->dtype);
    });

    nlohmann::ordered_json header = nlohmann::ordered_json::object();
    if (metadata.is_object() && !metadata.empty()) {
        nlohmann::ordered_json m = nlohmann::ordered_json::object();
        for (auto it = metadata.begin(); it != metadata.end(); ++it) {
            if (!it.value().is_string()) fail(path, ": metadata key '", it.key(), "' is not a string");
            m[it.key()] = it.value().get<std::string>();
        }
        header["__metadata__"] = m;
    }
    std::vector<uint64_t> sizes;
    uint64_t offset = 0;
    for (const TensorToWrite* t : order) {
        uint64_t n = 0;
        if (!checked_bytes(t->shape, dtype_size(t->dtype), &n)) fail(path, ": tensor ", t->name, ": invalid shape");
        if (n > 0 && !t->data) fail(path, ": tensor ", t->name, ": no data");
        nlohmann::ordered_json e;
        e["dtype"] = dtype_name(t->dtype);
        e["shape"] = t->shape;
        e["data_offsets"] = {offset, offset + n};
        header[t->name] = e;
        sizes.push_back(n);
        offset += n;
    }
    std::string h = header.dump();
    h.append((8 - h.size() % 8) % 8, ' ');
    uint8_t len[8];
    uint64_t hl = h.size();
    for (int i = 0; i < 8; ++i) len[i] = static_cast<uint8_t>(hl >> (8 * i));

    AtomicFile out(path);
    out.write(len, 8);
    out.write(h.data(), h.size());
    for (size_t i = 0; i < order.size(); ++i)
        if (sizes[i]) out.write(order[i]->data, sizes[i]);
    out.commit();
}

}  // namespace tp
