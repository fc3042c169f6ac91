// GGUF v3 reader and writer. Layout (all little-endian), as ggml's gguf.cpp reads and writes it:
//   u32 magic "GGUF", u32 version = 3, u64 n_tensors, u64 n_kv,
//   n_kv x { string key, u32 value_type, value },        string = u64 length + bytes (no terminator)
//   n_tensors x { string name, u32 n_dims, u64 ne[n_dims] (ne0 first), u32 ggml_type, u64 offset },
//   zero padding to general.alignment, then the data blob; every tensor offset (relative to the blob) is a multiple
//   of the alignment. ggml's writer packs tensors in order, each padded to the alignment, and so does ours (ggml's
//   reader insists on that packing; ours accepts any aligned, in-bounds offsets).
#include "formats/gguf.h"

#include <cmath>
#include <cstdio>
#include <cstring>
#include <limits>

#include "base/error.h"
#include "formats/atomic_file.h"
#include "formats/crc32c.h"

static_assert(__BYTE_ORDER__ == __ORDER_LITTLE_ENDIAN__, "the GGUF reader / writer assume a little-endian host");

namespace tp {

namespace {

constexpr uint32_t kMagic = 0x46554747u;  // bytes 'G' 'G' 'U' 'F'
constexpr uint32_t kVersion = 3;
constexpr uint32_t kMaxDims = 4;          // GGML_MAX_DIMS
constexpr size_t kMaxTensorName = 63;     // GGML_MAX_NAME (64) less the terminating zero
constexpr int kMaxArrayDepth = 8;         // nested arrays (which ggml itself never writes) deeper than this are refused
constexpr const char* kAlignmentKey = "general.alignment";
constexpr uint64_t kMinKVBytes = 8 + 4 + 1;         // empty key, type, smallest value
constexpr uint64_t kMinTensorInfoBytes = 8 + 4 + 8 + 4 + 8;  // empty name, n_dims, one dim, type, offset

bool known_value_type(uint32_t t) { return t <= static_cast<uint32_t>(GGUFType::FLOAT64); }

size_t fixed_size(GGUFType t) {
    switch (t) {
        case GGUFType::UINT8: case GGUFType::INT8: case GGUFType::BOOL: return 1;
        case GGUFType::UINT16: case GGUFType::INT16: return 2;
        case GGUFType::UINT32: case GGUFType::INT32: case GGUFType::FLOAT32: return 4;
        case GGUFType::UINT64: case GGUFType::INT64: case GGUFType::FLOAT64: return 8;
        default: return 0;
    }
}

// Fewest bytes one value of this type occupies in a file (used to bound counts before reserving memory).
size_t min_encoded_size(GGUFType t) {
    if (t == GGUFType::STRING) return 8;
    if (t == GGUFType::ARRAY) return 4 + 8;
    return fixed_size(t);
}

bool is_unsigned_type(GGUFType t) {
    return t == GGUFType::UINT8 || t == GGUFType::UINT16 || t == GGUFType::UINT32 || t == GGUFType::UINT64;
}
bool is_signed_type(GGUFType t) {
    return t == GGUFType::INT8 || t == GGUFType::INT16 || t == GGUFType::INT32 || t == GGUFType::INT64;
}

uint64_t align_up(uint64_t x, uint64_t a) { return (x + a - 1) / a * a; }
bool is_pow2(uint64_t a) { return a != 0 && (a & (a - 1)) == 0; }

// Bounds-checked little-endian reads from the mapping. `what` names the key / tensor being read for the message.
class Cursor {
public:
    Cursor(const std::string& path, const uint8_t* data, size_t size) : path_(path), data_(data), size_(size) {}
    size_t pos() const { return pos_; }
    size_t remaining() const { return size_ - pos_; }

    void need(size_t n, const std::string& what) const {
        if (n > remaining())
            fail(path_, ": ", what, ": file truncated at offset ", pos_, " (need ", n, " more bytes, file size ",
                 size_, ")");
    }
    template <typename T>
    T get(const std::string& what) {
        need(sizeof(T), what);
        T v;
        std::memcpy(&v, data_ + pos_, sizeof(T));
        pos_ += sizeof(T);
        return v;
    }
    std::string str(const std::string& what) {
        const uint64_t len = get<uint64_t>(what);
        if (len > remaining())
            fail(path_, ": ", what, ": string length ", len, " at offset ", pos_ - 8,
                 " runs past the end of the file (size ", size_, ")");
        std::string s(reinterpret_cast<const char*>(data_ + pos_), static_cast<size_t>(len));
        pos_ += static_cast<size_t>(len);
        return s;
    }

private:
    const std::string& path_;
    const uint8_t* data_;
    size_t size_;
    size_t pos_ = 0;
};

GGUFValue read_value(Cursor& c, GGUFType type, int depth, const std::string& path, const std::string& what) {
    GGUFValue v;
    v.type = type;
    switch (type) {
        case GGUFType::UINT8: v.u = c.get<uint8_t>(what); break;
        case GGUFType::INT8: v.i = c.get<int8_t>(what); break;
        case GGUFType::UINT16: v.u = c.get<uint16_t>(what); break;
        case GGUFType::INT16: v.i = c.get<int16_t>(what); break;
        case GGUFType::UINT32: v.u = c.get<uint32_t>(what); break;
        case GGUFType::INT32: v.i = c.get<int32_t>(what); break;
        case GGUFType::UINT64: v.u = c.get<uint64_t>(what); break;
        case GGUFType::INT64: v.i = c.get<int64_t>(what); break;
        case GGUFType::FLOAT32: v.f = c.get<float>(what); break;
        case GGUFType::FLOAT64: v.f = c.get<double>(what); break;
        case GGUFType::BOOL: {
            const uint8_t b = c.get<uint8_t>(what);
            if (b > 1) fail(path, ": ", what, ": bool value ", static_cast<int>(b), " at offset ", c.pos() - 1,
                            " is neither 0 nor 1");
            v.u = b;
            break;
        }
        case GGUFType::STRING: v.s = c.str(what); break;
        case GGUFType::ARRAY: {
            if (depth >= kMaxArrayDepth) fail(path, ": ", what, ": arrays nested deeper than ", kMaxArrayDepth);
            const uint32_t et = c.get<uint32_t>(what);
            if (!known_value_type(et)) fail(path, ": ", what, ": unknown array element type ", et);
            v.array_type = static_cast<GGUFType>(et);
            const uint64_t n = c.get<uint64_t>(what);
            const size_t min = min_encoded_size(v.array_type);
            if (n > c.remaining() / min)
                fail(path, ": ", what, ": array of ", n, " ", gguf_type_name(v.array_type), " elements at offset ",
                     c.pos() - 12, " does not fit in the remaining ", c.remaining(), " bytes of the file");
            v.array.reserve(static_cast<size_t>(n));
            for (uint64_t k = 0; k < n; k++) v.array.push_back(read_value(c, v.array_type, depth + 1, path, what));
            break;
        }
    }
    return v;
}

// ---- writer helpers ----

void put_bytes(std::vector<uint8_t>& b, const void* p, size_t n) {
    const uint8_t* s = static_cast<const uint8_t*>(p);
    b.insert(b.end(), s, s + n);
}
template <typename T>
void put(std::vector<uint8_t>& b, T v) {
    put_bytes(b, &v, sizeof(T));
}
void put_string(std::vector<uint8_t>& b, const std::string& s) {
    put<uint64_t>(b, s.size());
    put_bytes(b, s.data(), s.size());
}

void put_value(std::vector<uint8_t>& b, const GGUFValue& v) {
    switch (v.type) {
        case GGUFType::UINT8: put<uint8_t>(b, static_cast<uint8_t>(v.u)); break;
        case GGUFType::INT8: put<int8_t>(b, static_cast<int8_t>(v.i)); break;
        case GGUFType::UINT16: put<uint16_t>(b, static_cast<uint16_t>(v.u)); break;
        case GGUFType::INT16: put<int16_t>(b, static_cast<int16_t>(v.i)); break;
        case GGUFType::UINT32: put<uint32_t>(b, static_cast<uint32_t>(v.u)); break;
        case GGUFType::INT32: put<int32_t>(b, static_cast<int32_t>(v.i)); break;
        case GGUFType::UINT64: put<uint64_t>(b, v.u); break;
        case GGUFType::INT64: put<int64_t>(b, v.i); break;
        case GGUFType::FLOAT32: put<float>(b, static_cast<float>(v.f)); break;
        case GGUFType::FLOAT64: put<double>(b, v.f); break;
        case GGUFType::BOOL: put<uint8_t>(b, v.u ? 1 : 0); break;
        case GGUFType::STRING: put_string(b, v.s); break;
        case GGUFType::ARRAY:
            put<uint32_t>(b, static_cast<uint32_t>(v.array_type));
            put<uint64_t>(b, v.array.size());
            for (const GGUFValue& item : v.array) put_value(b, item);
            break;
    }
}

// Values that would not read back as given, or that ggml cannot read, are refused when set.
void validate_value(const std::string& key, const GGUFValue& v) {
    auto range = [&](bool ok, const char* t) {
        if (!ok) fail("GGUF writer: key '", key, "': value out of range for ", t);
    };
    switch (v.type) {
        case GGUFType::UINT8: range(v.u <= 0xFFu, "uint8"); break;
        case GGUFType::UINT16: range(v.u <= 0xFFFFu, "uint16"); break;
        case GGUFType::UINT32: range(v.u <= 0xFFFFFFFFu, "uint32"); break;
        case GGUFType::BOOL: range(v.u <= 1, "bool"); break;
        case GGUFType::INT8: range(v.i >= INT8_MIN && v.i <= INT8_MAX, "int8"); break;
        case GGUFType::INT16: range(v.i >= INT16_MIN && v.i <= INT16_MAX, "int16"); break;
        case GGUFType::INT32: range(v.i >= INT32_MIN && v.i <= INT32_MAX, "int32"); break;
        case GGUFType::UINT64: case GGUFType::INT64: case GGUFType::FLOAT32: case GGUFType::FLOAT64:
        case GGUFType::STRING: break;
        case GGUFType::ARRAY: {
            if (v.array_type == GGUFType::ARRAY)
                fail("GGUF writer: key '", key, "': arrays of arrays are not written (ggml cannot read them)");
            if (!known_value_type(static_cast<uint32_t>(v.array_type)))
                fail("GGUF writer: key '", key, "': unknown array element type ", static_cast<uint32_t>(v.array_type));
            for (size_t k = 0; k < v.array.size(); k++) {
                if (v.array[k].type != v.array_type)
                    fail("GGUF writer: key '", key, "': array item ", k, " is ", gguf_type_name(v.array[k].type),
                         " but the array holds ", gguf_type_name(v.array_type));
                validate_value(key, v.array[k]);
            }
            break;
        }
        default: fail("GGUF writer: key '", key, "': unknown value type ", static_cast<uint32_t>(v.type));
    }
}

}  // namespace

const char* gguf_type_name(GGUFType t) {
    switch (t) {
        case GGUFType::UINT8: return "uint8";
        case GGUFType::INT8: return "int8";
        case GGUFType::UINT16: return "uint16";
        case GGUFType::INT16: return "int16";
        case GGUFType::UINT32: return "uint32";
        case GGUFType::INT32: return "int32";
        case GGUFType::FLOAT32: return "float32";
        case GGUFType::BOOL: return "bool";
        case GGUFType::STRING: return "string";
        case GGUFType::ARRAY: return "array";
        case GGUFType::UINT64: return "uint64";
        case GGUFType::INT64: return "int64";
        case GGUFType::FLOAT64: return "float64";
    }
    return "unknown";
}

// ---- GGUFValue ----

namespace {
GGUFValue make_u(GGUFType t, uint64_t u) {
    GGUFValue v;
    v.type = t;
    v.u = u;
    return v;
}
GGUFValue make_i(GGUFType t, int64_t i) {
    GGUFValue v;
    v.type = t;
    v.i = i;
    return v;
}
GGUFValue make_f(GGUFType t, double f) {
    GGUFValue v;
    v.type = t;
    v.f = f;
    return v;
}
}  // namespace

GGUFValue GGUFValue::u8(uint8_t v) { return make_u(GGUFType::UINT8, v); }
GGUFValue GGUFValue::i8(int8_t v) { return make_i(GGUFType::INT8, v); }
GGUFValue GGUFValue::u16(uint16_t v) { return make_u(GGUFType::UINT16, v); }
GGUFValue GGUFValue::i16(int16_t v) { return make_i(GGUFType::INT16, v); }
GGUFValue GGUFValue::u32(uint32_t v) { return make_u(GGUFType::UINT32, v); }
GGUFValue GGUFValue::i32(int32_t v) { return make_i(GGUFType::INT32, v); }
GGUFValue GGUFValue::u64(uint64_t v) { return make_u(GGUFType::UINT64, v); }
GGUFValue GGUFValue::i64(int64_t v) { return make_i(GGUFType::INT64, v); }
GGUFValue GGUFValue::f32(float v) { return make_f(GGUFType::FLOAT32, v); }
GGUFValue GGUFValue::f64(double v) { return make_f(GGUFType::FLOAT64, v); }
GGUFValue GGUFValue::boolean(bool v) { return make_u(GGUFType::BOOL, v ? 1 : 0); }
GGUFValue GGUFValue::str(std::string v) {
    GGUFValue r;
    r.type = GGUFType::STRING;
    r.s = std::move(v);
    return r;
}
GGUFValue GGUFValue::arr(GGUFType elem, std::vector<GGUFValue> items) {
    GGUFValue r;
    r.type = GGUFType::ARRAY;
    r.array_type = elem;
    r.array = std::move(items);
    return r;
}
GGUFValue GGUFValue::arr_f32(const std::vector<float>& v) {
    std::vector<GGUFValue> items;
    items.reserve(v.size());
    for (float x : v) items.push_back(f32(x));
    return arr(GGUFType::FLOAT32, std::move(items));
}
GGUFValue GGUFValue::arr_i32(const std::vector<int32_t>& v) {
    std::vector<GGUFValue> items;
    items.reserve(v.size());
    for (int32_t x : v) items.push_back(i32(x));
    return arr(GGUFType::INT32, std::move(items));
}
GGUFValue GGUFValue::arr_str(const std::vector<std::string>& v) {
    std::vector<GGUFValue> items;
    items.reserve(v.size());
    for (const std::string& x : v) items.push_back(str(x));
    return arr(GGUFType::STRING, std::move(items));
}

bool GGUFValue::is_integer() const { return is_unsigned_type(type) || is_signed_type(type); }
bool GGUFValue::is_float() const { return type == GGUFType::FLOAT32 || type == GGUFType::FLOAT64; }

int64_t GGUFTensorInfo::n_elements() const {
    int64_t n = 1;
    for (int64_t d : dims) n *= d;
    return n;
}

// ---- reader ----

// Whatever the parse finds wrong and does not mark otherwise is a broken structure (ErrorKind::Corrupt).
GGUFReader::GGUFReader(const std::string& path) try : file_(path) {
    const std::string& p = file_.path();
    const size_t size = file_.size();
    Cursor c(p, file_.data(), size);

    if (size < 4) fail_as(ErrorKind::WrongFormat, p, ": not a GGUF file (", size, " bytes, too short for the magic)");
    const uint32_t magic = c.get<uint32_t>("header");
    if (magic != kMagic) {
        const uint8_t* m = file_.data();
        char shown[5] = {};
        for (int k = 0; k < 4; k++) shown[k] = (m[k] >= 0x20 && m[k] < 0x7F) ? static_cast<char>(m[k]) : '?';
        fail_as(ErrorKind::WrongFormat, p, ": not a GGUF file (starts with \"", shown, "\", expected magic \"GGUF\")");
    }
    version_ = c.get<uint32_t>("header");
    if (version_ != kVersion) {
        if ((version_ & 0xFFFFu) == 0 && version_ != 0)
            fail_as(ErrorKind::Unsupported, p, ": GGUF version ", __builtin_bswap32(version_),
                 " in big-endian byte order is not supported (only little-endian GGUF version 3)");
        fail_as(ErrorKind::Unsupported, p, ": unsupported GGUF version ", version_, " (only version 3 is supported)");
    }
    const uint64_t n_tensors = c.get<uint64_t>("header");
    const uint64_t n_kv = c.get<uint64_t>("header");
    // Bound both counts by what the rest of the file could hold before reserving anything.
    if (n_kv > c.remaining() / kMinKVBytes)
        fail(p, ": header claims ", n_kv, " metadata entries, more than the remaining ", c.remaining(),
             " bytes can hold");
    if (n_tensors > (c.remaining() - n_kv * kMinKVBytes) / kMinTensorInfoBytes)
        fail(p, ": header claims ", n_tensors, " tensors, more than the remaining ", c.remaining(),
             " bytes can hold");

    kv_.reserve(static_cast<size_t>(n_kv));
    for (uint64_t k = 0; k < n_kv; k++) {
        std::string key = c.str("metadata entry #" + std::to_string(k));
        const std::string what = "key '" + key + "'";
        if (kv_index_.count(key)) fail(p, ": duplicate key '", key, "'");
        const uint32_t t = c.get<uint32_t>(what);
        if (!known_value_type(t)) fail(p, ": ", what, ": unknown value type ", t);
        GGUFValue v = read_value(c, static_cast<GGUFType>(t), 0, p, what);
        kv_index_.emplace(key, kv_.size());
        kv_.emplace_back(std::move(key), std::move(v));
    }

    if (const GGUFValue* a = find(kAlignmentKey)) {
        if (a->type != GGUFType::UINT32)
            fail(p, ": key '", kAlignmentKey, "': must be uint32, got ", gguf_type_name(a->type));
        if (!is_pow2(a->u)) fail(p, ": key '", kAlignmentKey, "': ", a->u, " is not a power of two");
        alignment_ = a->u;
    }

    if (n_tensors > c.remaining() / kMinTensorInfoBytes)
        fail(p, ": header claims ", n_tensors, " tensors, more than the remaining ", c.remaining(),
             " bytes can hold");
    tensors_.reserve(static_cast<size_t>(n_tensors));
    for (uint64_t k = 0; k < n_tensors; k++) {
        GGUFTensorInfo info;
        info.name = c.str("tensor info #" + std::to_string(k));
        const std::string what = "tensor '" + info.name + "'";
        if (tensor_index_.count(info.name)) fail(p, ": duplicate tensor name '", info.name, "'");
        const uint32_t n_dims = c.get<uint32_t>(what);
        if (n_dims == 0 || n_dims > kMaxDims) fail(p, ": ", what, ": n_dims is ", n_dims, " (must be 1 to ", kMaxDims, ")");
        int64_t n_el = 1;
        for (uint32_t d = 0; d < n_dims; d++) {
            const uint64_t ne = c.get<uint64_t>(what);
            if (ne == 0 || ne > static_cast<uint64_t>(std::numeric_limits<int64_t>::max()))
                fail(p, ": ", what, ": dimension ", d, " is ", static_cast<int64_t>(ne), " (must be positive)");
            if (static_cast<int64_t>(ne) > std::numeric_limits<int64_t>::max() / n_el)
                fail(p, ": ", what, ": element count overflows (dimension ", d, " is ", ne, ")");
            n_el *= static_cast<int64_t>(ne);
            info.dims.push_back(static_cast<int64_t>(ne));
        }
        const uint32_t type = c.get<uint32_t>(what);
        const GGMLTypeInfo* ti = ggml_type_info(type);
        if (!ti) fail_as(ErrorKind::Unsupported, p, ": ", what, ": unknown or unsupported ggml tensor type ", type);
        info.type = static_cast<GGMLType>(type);
        if (info.dims[0] % ti->block_size != 0)
            fail(p, ": ", what, ": ne0 = ", info.dims[0], " is not a multiple of the ", ti->name, " block size ",
                 ti->block_size);
        const uint64_t row_bytes = static_cast<uint64_t>(info.dims[0] / ti->block_size) * ti->type_size;
        const uint64_t rows = static_cast<uint64_t>(n_el / info.dims[0]);
        if (rows != 0 && row_bytes > std::numeric_limits<uint64_t>::max() / rows)
            fail(p, ": ", what, ": byte size overflows");
        const uint64_t nbytes = row_bytes * rows;
        if (nbytes > size) fail(p, ": ", what, ": ", nbytes, " bytes of data do not fit in the file (size ", size, ")");
        info.nbytes = static_cast<size_t>(nbytes);
        info.offset = c.get<uint64_t>(what);
        if (info.offset % alignment_ != 0)
            fail(p, ": ", what, ": offset ", info.offset, " is not a multiple of general.alignment ", alignment_);
        tensor_index_.emplace(info.name, tensors_.size());
        tensors_.push_back(std::move(info));
    }

    data_offset_ = align_up(c.pos(), alignment_);
    const uint64_t avail = size > data_offset_ ? size - data_offset_ : 0;
    for (GGUFTensorInfo& t : tensors_) {
        if (t.offset > avail || t.nbytes > avail - t.offset)
            fail(p, ": tensor '", t.name, "': offset ", t.offset, " + ", t.nbytes, " bytes (data section at ",
                 data_offset_, ") beyond end of file (size ", size, ")");
        t.data = file_.data() + data_offset_ + t.offset;
    }
} catch (const Error& e) {
    if (e.kind != ErrorKind::Generic) throw;
    throw Error(e.what(), ErrorKind::Corrupt);
}

const GGUFValue* GGUFReader::find(const std::string& key) const {
    auto it = kv_index_.find(key);
    return it == kv_index_.end() ? nullptr : &kv_[it->second].second;
}

const GGUFValue& GGUFReader::get(const std::string& key) const {
    const GGUFValue* v = find(key);
    if (!v) fail(path(), ": missing key '", key, "'");
    return *v;
}

uint64_t GGUFReader::get_u64(const std::string& key) const {
    const GGUFValue& v = get(key);
    if (is_unsigned_type(v.type)) return v.u;
    if (is_signed_type(v.type)) {
        if (v.i < 0) fail(path(), ": key '", key, "': expected a non-negative integer, got ", v.i);
        return static_cast<uint64_t>(v.i);
    }
    fail(path(), ": key '", key, "': expected an unsigned integer, got ", gguf_type_name(v.type));
}

int64_t GGUFReader::get_i64(const std::string& key) const {
    const GGUFValue& v = get(key);
    if (is_signed_type(v.type)) return v.i;
    if (is_unsigned_type(v.type)) {
        if (v.u > static_cast<uint64_t>(std::numeric_limits<int64_t>::max()))
            fail(path(), ": key '", key, "': ", v.u, " does not fit in int64");
        return static_cast<int64_t>(v.u);
    }
    fail(path(), ": key '", key, "': expected an integer, got ", gguf_type_name(v.type));
}

double GGUFReader::get_f64(const std::string& key) const {
    const GGUFValue& v = get(key);
    if (v.is_float()) return v.f;
    if (is_unsigned_type(v.type)) return static_cast<double>(v.u);
    if (is_signed_type(v.type)) return static_cast<double>(v.i);
    fail(path(), ": key '", key, "': expected a number, got ", gguf_type_name(v.type));
}

bool GGUFReader::get_bool(const std::string& key) const {
    const GGUFValue& v = get(key);
    if (v.type != GGUFType::BOOL) fail(path(), ": key '", key, "': expected bool, got ", gguf_type_name(v.type));
    return v.u != 0;
}

std::string GGUFReader::get_string(const std::string& key) const {
    const GGUFValue& v = get(key);
    if (v.type != GGUFType::STRING) fail(path(), ": key '", key, "': expected string, got ", gguf_type_name(v.type));
    return v.s;
}

std::vector<float> GGUFReader::get_f32_array(const std::string& key) const {
    const GGUFValue& v = get(key);
    if (v.type != GGUFType::ARRAY)
        fail(path(), ": key '", key, "': expected an array of numbers, got ", gguf_type_name(v.type));
    const bool f = v.array_type == GGUFType::FLOAT32 || v.array_type == GGUFType::FLOAT64;
    if (!f && !is_unsigned_type(v.array_type) && !is_signed_type(v.array_type))
        fail(path(), ": key '", key, "': expected an array of numbers, got an array of ", gguf_type_name(v.array_type));
    std::vector<float> out;
    out.reserve(v.array.size());
    for (const GGUFValue& x : v.array)
        out.push_back(f ? static_cast<float>(x.f)
                        : is_unsigned_type(x.type) ? static_cast<float>(x.u) : static_cast<float>(x.i));
    return out;
}

std::vector<int64_t> GGUFReader::get_i64_array(const std::string& key) const {
    const GGUFValue& v = get(key);
    if (v.type != GGUFType::ARRAY)
        fail(path(), ": key '", key, "': expected an array of integers, got ", gguf_type_name(v.type));
    if (!is_unsigned_type(v.array_type) && !is_signed_type(v.array_type))
        fail(path(), ": key '", key, "': expected an array of integers, got an array of ",
             gguf_type_name(v.array_type));
    std::vector<int64_t> out;
    out.reserve(v.array.size());
    for (size_t k = 0; k < v.array.size(); k++) {
        const GGUFValue& x = v.array[k];
        if (is_unsigned_type(x.type)) {
            if (x.u > static_cast<uint64_t>(std::numeric_limits<int64_t>::max()))
                fail(path(), ": key '", key, "': item ", k, " (", x.u, ") does not fit in int64");
            out.push_back(static_cast<int64_t>(x.u));
        } else {
            out.push_back(x.i);
        }
    }
    return out;
}

std::vector<std::string> GGUFReader::get_string_array(const std::string& key) const {
    const GGUFValue& v = get(key);
    if (v.type != GGUFType::ARRAY || v.array_type != GGUFType::STRING)
        fail(path(), ": key '", key, "': expected an array of strings, got ",
             v.type == GGUFType::ARRAY ? std::string("an array of ") + gguf_type_name(v.array_type)
                                       : std::string(gguf_type_name(v.type)));
    std::vector<std::string> out;
    out.reserve(v.array.size());
    for (const GGUFValue& x : v.array) out.push_back(x.s);
    return out;
}

const GGUFTensorInfo* GGUFReader::find_tensor(const std::string& name) const {
    auto it = tensor_index_.find(name);
    return it == tensor_index_.end() ? nullptr : &tensors_[it->second];
}

const GGUFTensorInfo& GGUFReader::tensor(const std::string& name) const {
    const GGUFTensorInfo* t = find_tensor(name);
    if (!t) fail(path(), ": tensor '", name, "' not found");
    return *t;
}

std::vector<TensorChecksumMismatch> GGUFReader::verify_tensor_checksums() const {
    const GGUFValue* v = find(kTensorChecksumKey);
    if (!v)
        fail(path(), ": no per-tensor checksums (key '", kTensorChecksumKey, "'): the file was not written by "
             "thinkproprio convert, or by a version before checksums; convert it again to verify it");
    if (v->type != GGUFType::ARRAY || v->array_type != GGUFType::UINT32 || v->array.size() != tensors_.size())
        fail_as(ErrorKind::Corrupt, path(), ": key '", kTensorChecksumKey, "': expected an array of ", tensors_.size(),
                " uint32 (one per tensor), got ",
                v->type == GGUFType::ARRAY ? std::to_string(v->array.size()) + " " + gguf_type_name(v->array_type)
                                           : std::string(gguf_type_name(v->type)));
    std::vector<TensorChecksumMismatch> bad;
    for (size_t k = 0; k < tensors_.size(); ++k) {
        const GGUFTensorInfo& t = tensors_[k];
        const uint32_t stored = static_cast<uint32_t>(v->array[k].u);
        const uint32_t actual = crc32c(t.data, t.nbytes);
        if (actual != stored) bad.push_back({t.name, t.type, t.nbytes, stored, actual});
    }
    return bad;
}

void GGUFReader::check_tensor_checksums() const {
    const std::vector<TensorChecksumMismatch> bad = verify_tensor_checksums();
    if (bad.empty()) return;
    char crcs[64];
    std::snprintf(crcs, sizeof crcs, "CRC-32C 0x%08x, the file stores 0x%08x", bad[0].actual, bad[0].stored);
    fail_as(ErrorKind::Corrupt, path(), ": tensor '", bad[0].tensor, "' (", ggml_type_name(bad[0].type), ", ",
            bad[0].nbytes, " bytes): ", crcs, ": its bytes changed after conversion",
            bad.size() > 1 ? " (and " + std::to_string(bad.size() - 1) + " more tensors)" : std::string());
}

// ---- writer ----

GGUFWriter::GGUFWriter() { kv_.emplace_back(kAlignmentKey, GGUFValue::u32(32)); }

void GGUFWriter::set(const std::string& key, GGUFValue v) {
    if (key == kTensorChecksumKey)
        fail("GGUF writer: key '", key, "' is computed by write() (set_tensor_checksums), not set");
    validate_value(key, v);
    if (key == kAlignmentKey) {
        if (v.type != GGUFType::UINT32)
            fail("GGUF writer: key '", key, "': must be uint32, got ", gguf_type_name(v.type));
        if (!is_pow2(v.u) || v.u < 8)
            fail("GGUF writer: key '", key, "': ", v.u, " is not a power of two of at least 8");
        alignment_ = static_cast<uint32_t>(v.u);
    }
    for (auto& kv : kv_) {
        if (kv.first == key) {
            kv.second = std::move(v);
            return;
        }
    }
    kv_.emplace_back(key, std::move(v));
}

void GGUFWriter::set_alignment(uint32_t a) { set(kAlignmentKey, GGUFValue::u32(a)); }

void GGUFWriter::add_tensor(const std::string& name, GGMLType type, std::vector<int64_t> dims, Producer produce) {
    if (name.empty()) fail("GGUF writer: empty tensor name");
    if (name.size() > kMaxTensorName)
        fail("GGUF writer: tensor '", name, "': name is ", name.size(), " bytes, ggml allows at most ", kMaxTensorName);
    if (tensor_index_.count(name)) fail("GGUF writer: tensor '", name, "' added twice");
    const GGMLTypeInfo* ti = ggml_type_info(static_cast<uint32_t>(type));
    if (!ti) fail("GGUF writer: tensor '", name, "': unknown ggml type ", static_cast<uint32_t>(type));
    if (dims.empty() || dims.size() > kMaxDims)
        fail("GGUF writer: tensor '", name, "': ", dims.size(), " dims (must be 1 to ", kMaxDims, ")");
    int64_t n_el = 1;
    for (size_t d = 0; d < dims.size(); d++) {
        if (dims[d] <= 0) fail("GGUF writer: tensor '", name, "': dimension ", d, " is ", dims[d], " (must be positive)");
        if (dims[d] > std::numeric_limits<int64_t>::max() / n_el)
            fail("GGUF writer: tensor '", name, "': element count overflows");
        n_el *= dims[d];
    }
    if (dims[0] % ti->block_size != 0)
        fail("GGUF writer: tensor '", name, "': ne0 = ", dims[0], " is not a multiple of the ", ti->name,
             " block size ", ti->block_size);
    if (!produce) fail("GGUF writer: tensor '", name, "': no data producer");
    const uint64_t row_bytes = ggml_row_size(type, dims[0]);
    const uint64_t rows = static_cast<uint64_t>(n_el / dims[0]);
    if (row_bytes > std::numeric_limits<size_t>::max() / rows) fail("GGUF writer: tensor '", name, "': size overflows");

    Pending pending;
    pending.info.name = name;
    pending.info.type = type;
    pending.info.dims = std::move(dims);
    pending.info.nbytes = static_cast<size_t>(row_bytes * rows);
    pending.produce = std::move(produce);
    tensor_index_.emplace(name, tensors_.size());
    tensors_.push_back(std::move(pending));
}

void GGUFWriter::add_tensor_copy(const std::string& name, GGMLType type, std::vector<int64_t> dims,
                                 const void* data) {
    if (!data) fail("GGUF writer: tensor '", name, "': null data");
    add_tensor(name, type, std::move(dims), [](uint8_t*, size_t) {});  // checks everything and sizes the tensor
    Pending& p = tensors_.back();
    const uint8_t* bytes = static_cast<const uint8_t*>(data);
    auto copy = std::make_shared<const std::vector<uint8_t>>(bytes, bytes + p.info.nbytes);
    p.produce = [copy](uint8_t* dst, size_t nbytes) { std::memcpy(dst, copy->data(), nbytes); };
}

void GGUFWriter::write(const std::string& path, const std::function<void(size_t, size_t)>& progress) const {
    const uint64_t align = alignment_;
    std::vector<uint8_t> head;
    put<uint32_t>(head, kMagic);
    put<uint32_t>(head, kVersion);
    put<uint64_t>(head, tensors_.size());
    put<uint64_t>(head, kv_.size() + (checksums_ ? 1 : 0));
    for (const auto& kv : kv_) {
        put_string(head, kv.first);
        put<uint32_t>(head, static_cast<uint32_t>(kv.second.type));
        put_value(head, kv.second);
    }
    // The checksums are known only once each tensor is produced: zeros now, patched in place after the data.
    size_t checksums_at = 0;
    std::vector<uint8_t> checksums;
    if (checksums_) {
        put_string(head, kTensorChecksumKey);
        put<uint32_t>(head, static_cast<uint32_t>(GGUFType::ARRAY));
        put<uint32_t>(head, static_cast<uint32_t>(GGUFType::UINT32));
        put<uint64_t>(head, tensors_.size());
        checksums_at = head.size();
        head.resize(head.size() + 4 * tensors_.size(), 0);
        checksums.reserve(4 * tensors_.size());
    }
    std::vector<uint64_t> offsets;
    offsets.reserve(tensors_.size());
    uint64_t off = 0;
    for (const Pending& t : tensors_) {
        put_string(head, t.info.name);
        put<uint32_t>(head, static_cast<uint32_t>(t.info.dims.size()));
        for (int64_t d : t.info.dims) put<uint64_t>(head, static_cast<uint64_t>(d));
        put<uint32_t>(head, static_cast<uint32_t>(t.info.type));
        put<uint64_t>(head, off);
        offsets.push_back(off);
        off += align_up(t.info.nbytes, align);
    }

    AtomicFile f(path);
    f.write(head.data(), head.size());
    f.write_zeros(static_cast<size_t>(align_up(f.offset(), align) - f.offset()));
    const uint64_t data_start = f.offset();

    std::unique_ptr<uint8_t[]> buf;  // reused across tensors; grows to the largest one
    size_t cap = 0;
    for (size_t k = 0; k < tensors_.size(); k++) {
        const Pending& t = tensors_[k];
        if (f.offset() != data_start + offsets[k])
            fail(path, ": internal error: tensor '", t.info.name, "' would land at the wrong offset");
        if (cap < t.info.nbytes) {
            buf.reset();
            buf.reset(new uint8_t[t.info.nbytes]);
            cap = t.info.nbytes;
        }
        std::memset(buf.get(), 0, t.info.nbytes);
        try {
            t.produce(buf.get(), t.info.nbytes);
        } catch (const Error& e) {
            fail(path, ": tensor '", t.info.name, "': ", e.what());
        }
        f.write(buf.get(), t.info.nbytes);
        f.write_zeros(static_cast<size_t>(align_up(t.info.nbytes, align) - t.info.nbytes));
        if (checksums_) put<uint32_t>(checksums, crc32c(buf.get(), t.info.nbytes));
        if (progress) progress(k + 1, tensors_.size());
    }
    if (checksums_ && !checksums.empty()) f.write_at(checksums_at, checksums.data(), checksums.size());
    f.commit();
}

}  // namespace tp
