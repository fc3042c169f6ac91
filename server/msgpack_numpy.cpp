#include "server/msgpack_numpy.h"

#include <cmath>
#include <cstring>
#include <limits>

namespace tp_serve {
namespace {

struct DtypeInfo {
    Dtype dtype;
    const char* str;  // numpy's dtype.str
    char kind;        // u, i, f
    size_t size;
};
constexpr DtypeInfo kDtypes[] = {
    {Dtype::U8, "|u1", 'u', 1}, {Dtype::I32, "<i4", 'i', 4}, {Dtype::I64, "<i8", 'i', 8},
    {Dtype::F32, "<f4", 'f', 4}, {Dtype::F64, "<f8", 'f', 8},
};

const DtypeInfo& info(Dtype d) {
    for (const auto& i : kDtypes)
        if (i.dtype == d) return i;
    return kDtypes[0];
}

std::string describe(const msgpack::object& o) {
    switch (o.type) {
        case msgpack::type::NIL: return "nil";
        case msgpack::type::BOOLEAN: return "a boolean";
        case msgpack::type::POSITIVE_INTEGER:
        case msgpack::type::NEGATIVE_INTEGER: return "an integer";
        case msgpack::type::FLOAT32:
        case msgpack::type::FLOAT64: return "a float";
        case msgpack::type::STR: return "a string";
        case msgpack::type::BIN: return "bytes";
        case msgpack::type::ARRAY: return "an array";
        case msgpack::type::MAP: return "a map";
        default: return "an extension value";
    }
}

// A client's string quoted in an error: printable ASCII kept, other bytes as \xNN, at most 32 characters (the error
// travels back as a text message, which must be valid UTF-8).
std::string quoted(const std::string& s) {
    static const char* hex = "0123456789abcdef";
    std::string q;
    for (size_t i = 0; i < s.size() && i < 32; ++i) {
        const unsigned char c = static_cast<unsigned char>(s[i]);
        if (c >= 0x20 && c < 0x7f) q += static_cast<char>(c);
        else q += std::string("\\x") + hex[c >> 4] + hex[c & 15];
    }
    return "'" + q + (s.size() > 32 ? "...'" : "'");
}

// numpy dtype.str -> Dtype. '|' and '<' both accepted for one-byte types; '>' (big-endian) is refused by name.
Dtype parse_dtype(const std::string& s, const std::string& key) {
    if (s.size() >= 2 && s[0] == '>' && s != ">u1" && s != ">i1")
        throw RequestError(key + ": dtype " + quoted(s) + " is big-endian; send little-endian arrays (numpy's default)");
    for (const auto& i : kDtypes) {
        if (s == i.str) return i.dtype;
        if (i.size == 1 && s.size() == 3 && (s[0] == '<' || s[0] == '|' || s[0] == '=') && s.substr(1) == i.str + 1)
            return i.dtype;
    }
    throw RequestError(key + ": unsupported dtype " + quoted(s) + " (supported: |u1, <i4, <i8, <f4, <f8)");
}

template <typename T>
T load(const char* p) {
    T v;
    std::memcpy(&v, p, sizeof v);  // the bin data has no alignment guarantee
    return v;
}

}  // namespace

const char* dtype_string(Dtype d) { return info(d).str; }

std::string shape_text(const std::vector<int64_t>& shape) {
    std::string s = "(";
    for (size_t i = 0; i < shape.size(); ++i) s += (i ? ", " : "") + std::to_string(shape[i]);
    return s + (shape.size() == 1 ? ",)" : ")");
}
size_t dtype_size(Dtype d) { return info(d).size; }

int64_t NdArrayView::count() const {
    int64_t n = 1;
    for (int64_t d : shape) n *= d;
    return n;
}

bool object_text(const msgpack::object& o, std::string& out) {
    if (o.type == msgpack::type::STR) {
        out.assign(o.via.str.ptr, o.via.str.size);
        return true;
    }
    if (o.type == msgpack::type::BIN) {
        out.assign(o.via.bin.ptr, o.via.bin.size);
        return true;
    }
    return false;
}

const msgpack::object* map_find(const msgpack::object& map, const std::string& key) {
    if (map.type != msgpack::type::MAP) return nullptr;
    std::string k;
    for (uint32_t i = 0; i < map.via.map.size; ++i) {
        const msgpack::object_kv& kv = map.via.map.ptr[i];
        if (object_text(kv.key, k) && k == key) return &kv.val;
    }
    return nullptr;
}

static bool has_true_marker(const msgpack::object& o, const char* marker) {
    const msgpack::object* m = map_find(o, marker);
    return m && m->type == msgpack::type::BOOLEAN && m->via.boolean;
}

bool is_ndarray(const msgpack::object& o) { return has_true_marker(o, "__ndarray__"); }

const msgpack::object& unwrap_npgeneric(const msgpack::object& o) {
    if (has_true_marker(o, "__npgeneric__"))
        if (const msgpack::object* d = map_find(o, "data")) return *d;
    return o;
}

NdArrayView decode_ndarray(const msgpack::object& o, const std::string& key) {
    if (!is_ndarray(o))
        throw RequestError(key + ": expected a numpy array (a msgpack-numpy map with __ndarray__), got " + describe(o));
    const msgpack::object* data = map_find(o, "data");
    const msgpack::object* dtype = map_find(o, "dtype");
    const msgpack::object* shape = map_find(o, "shape");
    if (!data || !dtype || !shape)
        throw RequestError(key + ": numpy array map lacks '" + std::string(!data ? "data" : !dtype ? "dtype" : "shape") +
                           "'");
    if (data->type != msgpack::type::BIN && data->type != msgpack::type::STR)
        throw RequestError(key + ": numpy array 'data' must be bytes, got " + describe(*data));
    std::string dtype_text;
    if (!object_text(*dtype, dtype_text))
        throw RequestError(key + ": numpy array 'dtype' must be a string, got " + describe(*dtype));
    if (shape->type != msgpack::type::ARRAY)
        throw RequestError(key + ": numpy array 'shape' must be an array, got " + describe(*shape));
    if (shape->via.array.size > 8)
        throw RequestError(key + ": numpy array has " + std::to_string(shape->via.array.size) + " dimensions (at most 8)");

    NdArrayView a;
    a.dtype = parse_dtype(dtype_text, key);
    int64_t count = 1;
    constexpr int64_t kMaxCount = std::numeric_limits<int64_t>::max() / 16;
    for (uint32_t i = 0; i < shape->via.array.size; ++i) {
        const msgpack::object& d = shape->via.array.ptr[i];
        if (d.type != msgpack::type::POSITIVE_INTEGER || d.via.u64 > static_cast<uint64_t>(kMaxCount))
            throw RequestError(key + ": numpy array shape entry " + std::to_string(i) +
                               " is not a non-negative integer");
        a.shape.push_back(static_cast<int64_t>(d.via.u64));
        if (a.shape.back() != 0 && count > kMaxCount / a.shape.back())
            throw RequestError(key + ": numpy array shape " + shape_text(a.shape) + " is too large");
        count *= a.shape.back();
    }
    a.data = data->type == msgpack::type::BIN ? data->via.bin.ptr : data->via.str.ptr;
    a.bytes = data->type == msgpack::type::BIN ? data->via.bin.size : data->via.str.size;
    const uint64_t expected = static_cast<uint64_t>(count) * dtype_size(a.dtype);
    if (a.bytes != expected)
        throw RequestError(key + ": numpy array of shape " + shape_text(a.shape) + " and dtype " + dtype_string(a.dtype) +
                           " needs " + std::to_string(expected) + " bytes of data, got " + std::to_string(a.bytes));
    return a;
}

void expect_dtype(const NdArrayView& a, const std::string& key, std::initializer_list<Dtype> allowed) {
    std::string names;
    for (Dtype d : allowed) {
        if (d == a.dtype) return;
        names += std::string(names.empty() ? "" : " or ") + dtype_string(d);
    }
    throw RequestError(key + ": dtype " + dtype_string(a.dtype) + ", expected " + names);
}

std::vector<double> finite_doubles(const NdArrayView& a, const std::string& key) {
    expect_dtype(a, key, {Dtype::F32, Dtype::F64});
    std::vector<double> v(static_cast<size_t>(a.count()));
    for (size_t i = 0; i < v.size(); ++i) {
        v[i] = a.dtype == Dtype::F32 ? static_cast<double>(load<float>(a.data + 4 * i)) : load<double>(a.data + 8 * i);
        if (!std::isfinite(v[i]))
            throw RequestError(key + ": value " + std::to_string(i) + " is " + (std::isnan(v[i]) ? "NaN" : "infinite"));
    }
    return v;
}

std::vector<float> finite_floats(const NdArrayView& a, const std::string& key) {
    expect_dtype(a, key, {Dtype::F32});
    std::vector<float> v(static_cast<size_t>(a.count()));
    for (size_t i = 0; i < v.size(); ++i) {
        v[i] = load<float>(a.data + 4 * i);
        if (!std::isfinite(v[i]))
            throw RequestError(key + ": value " + std::to_string(i) + " is " + (std::isnan(v[i]) ? "NaN" : "infinite"));
    }
    return v;
}

void pack_str(msgpack::packer<msgpack::sbuffer>& pk, const std::string& s) {
    pk.pack_str(static_cast<uint32_t>(s.size()));
    pk.pack_str_body(s.data(), static_cast<uint32_t>(s.size()));
}

static void pack_bin_key(msgpack::packer<msgpack::sbuffer>& pk, const char* k) {
    const uint32_t n = static_cast<uint32_t>(std::strlen(k));
    pk.pack_bin(n);
    pk.pack_bin_body(k, n);
}

void pack_ndarray(msgpack::packer<msgpack::sbuffer>& pk, Dtype dtype, const std::vector<int64_t>& shape,
                  const void* data, size_t bytes) {
    // openpi's pack_array: {b"__ndarray__": True, b"data": bytes, b"dtype": str, b"shape": tuple}; its unpacker
    // looks the keys up as bytes, so they must be bin here.
    pk.pack_map(4);
    pack_bin_key(pk, "__ndarray__");
    pk.pack_true();
    pack_bin_key(pk, "data");
    pk.pack_bin(static_cast<uint32_t>(bytes));
    pk.pack_bin_body(static_cast<const char*>(data), static_cast<uint32_t>(bytes));
    pack_bin_key(pk, "dtype");
    pack_str(pk, dtype_string(dtype));
    pack_bin_key(pk, "shape");
    pk.pack_array(static_cast<uint32_t>(shape.size()));
    for (int64_t d : shape) pk.pack_int64(d);
}

msgpack::unpack_limit request_unpack_limit(size_t max_bytes) {
    return msgpack::unpack_limit(64, 256, max_bytes, max_bytes, 0, 8);
}

}  // namespace tp_serve
