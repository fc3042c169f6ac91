// GGUF v3 reader / writer (formats/gguf.cpp) and `thinkproprio inspect` (tools/inspect.cpp).
// The test replaces global operator new / delete (malloc / free) to measure the largest single allocation.
#pragma GCC diagnostic ignored "-Wmismatched-new-delete"
#include <gtest/gtest.h>

#include <atomic>
#include <cstdio>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <limits>
#include <new>
#include <random>
#include <set>
#include <sstream>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "base/error.h"
#include "formats/crc32c.h"
#include "formats/gguf.h"
#include "tests/test_expect.h"
#include "tests/test_util.h"

using namespace tp;

// ---- allocation tracking: the largest single heap request while g_track is on ----
namespace {
std::atomic<bool> g_track{false};
std::atomic<size_t> g_max_alloc{0};
}  // namespace

void* operator new(size_t n) {
    if (g_track.load(std::memory_order_relaxed)) {
        size_t cur = g_max_alloc.load(std::memory_order_relaxed);
        while (n > cur && !g_max_alloc.compare_exchange_weak(cur, n)) {
        }
    }
    void* p = std::malloc(n ? n : 1);
    if (!p) throw std::bad_alloc();
    return p;
}
void operator delete(void* p) noexcept { std::free(p); }
void operator delete(void* p, size_t) noexcept { std::free(p); }

namespace {

struct AllocTracker {
    AllocTracker() {
        g_max_alloc = 0;
        g_track = true;
    }
    ~AllocTracker() { g_track = false; }
    size_t max() const { return g_max_alloc.load(); }
};

// Little-endian byte builder for hand-made files.
struct Bytes {
    std::string b;
    template <typename T>
    Bytes& put(T v) {
        b.append(reinterpret_cast<const char*>(&v), sizeof(T));
        return *this;
    }
    Bytes& u8(uint8_t v) { return put(v); }
    Bytes& u32(uint32_t v) { return put(v); }
    Bytes& u64(uint64_t v) { return put(v); }
    Bytes& i32(int32_t v) { return put(v); }
    Bytes& str(const std::string& s) {
        u64(s.size());
        b += s;
        return *this;
    }
    Bytes& raw(const std::string& s) {
        b += s;
        return *this;
    }
    Bytes& pad_to(size_t a) {
        while (b.size() % a) b += '\0';
        return *this;
    }
    Bytes& zeros(size_t n) {
        b.append(n, '\0');
        return *this;
    }
    // key with a u32 value
    Bytes& kv_u32(const std::string& k, uint32_t v) { return str(k).u32(4).u32(v); }
    // tensor info
    Bytes& tinfo(const std::string& name, const std::vector<uint64_t>& dims, uint32_t type, uint64_t off) {
        str(name).u32(static_cast<uint32_t>(dims.size()));
        for (uint64_t d : dims) u64(d);
        return u32(type).u64(off);
    }
};

Bytes header(uint64_t n_tensors, uint64_t n_kv, uint32_t version = 3) {
    Bytes h;
    h.raw("GGUF").u32(version).u64(n_tensors).u64(n_kv);
    return h;
}

std::string write_bytes(const std::string& dir, const std::string& name, const std::string& bytes) {
    std::string p = dir + "/" + name;
    tp_test::write_file(p, bytes);
    return p;
}

// For the loops over thousands of variants: a fresh file name each time (rewriting one file in place with O_TRUNC
// makes ext4 flush it, which is a thousand times slower); the caller removes it.
std::string write_scratch(const std::string& dir, const std::string& bytes) {
    static int counter = 0;
    return write_bytes(dir, "scratch" + std::to_string(counter++) + ".gguf", bytes);
}

bool contains(const std::string& s, const std::string& part) { return s.find(part) != std::string::npos; }

// Opens path expecting a tp::Error whose message names the file and contains every part.
void expect_error(const std::string& path, const std::vector<std::string>& parts) {
    try {
        GGUFReader r(path);
        ADD_FAILURE() << path << ": opened without error, expected: " << parts[0];
    } catch (const Error& e) {
        const std::string m = e.what();
        EXPECT_TRUE(contains(m, path)) << m;
        for (const std::string& p : parts) EXPECT_TRUE(contains(m, p)) << "missing '" << p << "' in: " << m;
    }
}

std::vector<uint8_t> bytes_of(const void* p, size_t n) {
    const uint8_t* b = static_cast<const uint8_t*>(p);
    return std::vector<uint8_t>(b, b + n);
}

// A writer holding one of every value type, extremes included.
void add_all_values(GGUFWriter& w) {
    w.set("u8.max", GGUFValue::u8(255));
    w.set("u8.zero", GGUFValue::u8(0));
    w.set("i8.min", GGUFValue::i8(-128));
    w.set("i8.max", GGUFValue::i8(127));
    w.set("u16.max", GGUFValue::u16(65535));
    w.set("i16.min", GGUFValue::i16(-32768));
    w.set("u32.max", GGUFValue::u32(4294967295u));
    w.set("i32.min", GGUFValue::i32(std::numeric_limits<int32_t>::min()));
    w.set("u64.max", GGUFValue::u64(std::numeric_limits<uint64_t>::max()));
    w.set("i64.min", GGUFValue::i64(std::numeric_limits<int64_t>::min()));
    w.set("i64.max", GGUFValue::i64(std::numeric_limits<int64_t>::max()));
    w.set("f32.nan", GGUFValue::f32(std::numeric_limits<float>::quiet_NaN()));
    w.set("f32.negzero", GGUFValue::f32(-0.0f));
    w.set("f32.inf", GGUFValue::f32(std::numeric_limits<float>::infinity()));
    w.set("f32.denorm", GGUFValue::f32(std::numeric_limits<float>::denorm_min()));
    w.set("f32.max", GGUFValue::f32(std::numeric_limits<float>::max()));
    w.set("f32.tenth", GGUFValue::f32(0.1f));
    w.set("f64.nan", GGUFValue::f64(std::numeric_limits<double>::quiet_NaN()));
    w.set("f64.neginf", GGUFValue::f64(-std::numeric_limits<double>::infinity()));
    w.set("f64.denorm", GGUFValue::f64(std::numeric_limits<double>::denorm_min()));
    w.set("f64.pi", GGUFValue::f64(3.141592653589793));
    w.set("bool.true", GGUFValue::boolean(true));
    w.set("bool.false", GGUFValue::boolean(false));
    w.set("str.empty", GGUFValue::str(""));
    w.set("str.utf8", GGUFValue::str("Grüße, 世界 🤖"));
    w.set("str.nul", GGUFValue::str(std::string("a\0b", 3)));
    w.set("arr.u8", GGUFValue::arr(GGUFType::UINT8, {GGUFValue::u8(0), GGUFValue::u8(255)}));
    w.set("arr.i8", GGUFValue::arr(GGUFType::INT8, {GGUFValue::i8(-128), GGUFValue::i8(127)}));
    w.set("arr.u16", GGUFValue::arr(GGUFType::UINT16, {GGUFValue::u16(0), GGUFValue::u16(65535)}));
    w.set("arr.i16", GGUFValue::arr(GGUFType::INT16, {GGUFValue::i16(-32768), GGUFValue::i16(32767)}));
    w.set("arr.u32", GGUFValue::arr(GGUFType::UINT32, {GGUFValue::u32(0), GGUFValue::u32(4294967295u)}));
    w.set("arr.i32", GGUFValue::arr_i32({std::numeric_limits<int32_t>::min(), 0, std::numeric_limits<int32_t>::max()}));
    w.set("arr.u64", GGUFValue::arr(GGUFType::UINT64, {GGUFValue::u64(0), GGUFValue::u64(UINT64_MAX)}));
    w.set("arr.i64", GGUFValue::arr(GGUFType::INT64, {GGUFValue::i64(INT64_MIN), GGUFValue::i64(INT64_MAX)}));
    w.set("arr.f32", GGUFValue::arr_f32({1.5f, -0.0f, std::numeric_limits<float>::quiet_NaN(), 0.1f}));
    w.set("arr.f64", GGUFValue::arr(GGUFType::FLOAT64, {GGUFValue::f64(1e308), GGUFValue::f64(-5e-324)}));
    w.set("arr.bool", GGUFValue::arr(GGUFType::BOOL, {GGUFValue::boolean(true), GGUFValue::boolean(false)}));
    w.set("arr.str", GGUFValue::arr_str({"", "a b", "Ω≈ç√", "🤖", std::string(300, 'x')}));
    w.set("arr.empty_i32", GGUFValue::arr(GGUFType::INT32, {}));
    w.set("arr.empty_str", GGUFValue::arr(GGUFType::STRING, {}));
}

std::vector<float> ramp(size_t n, float scale) {
    std::vector<float> v(n);
    for (size_t k = 0; k < n; k++) v[k] = std::sin(static_cast<float>(k) * 0.37f) * scale;
    return v;
}

struct TensorCase {
    std::string name;
    GGMLType type;
    std::vector<int64_t> dims;
    std::vector<uint8_t> data;
};

// One tensor of every type we know, with real (quantized) contents.
std::vector<TensorCase> all_tensor_cases() {
    std::vector<TensorCase> cases = {
        {"t.f32", GGMLType::F32, {3, 5}, {}},      {"t.f16", GGMLType::F16, {7, 2}, {}},
        {"t.bf16", GGMLType::BF16, {5}, {}},       {"t.q8_0", GGMLType::Q8_0, {64, 3}, {}},
        {"t.q4_0", GGMLType::Q4_0, {32, 2, 2}, {}}, {"t.q4_k", GGMLType::Q4_K, {256}, {}},
        {"t.q6_k", GGMLType::Q6_K, {256, 1, 1, 2}, {}},
    };
    for (TensorCase& c : cases) {
        int64_t n = 1;
        for (int64_t d : c.dims) n *= d;
        c.data.resize(ggml_row_size(c.type, c.dims[0]) * static_cast<size_t>(n / c.dims[0]));
        if (ggml_type_info(static_cast<uint32_t>(c.type))->implemented) {
            std::vector<float> v = ramp(static_cast<size_t>(n), 3.0f);
            quantize_row_ref(c.type, v.data(), c.data.data(), n);
        } else {
            for (size_t k = 0; k < c.data.size(); k++) c.data[k] = static_cast<uint8_t>(k * 31 + 7);
        }
    }
    return cases;
}

uint64_t align_up(uint64_t x, uint64_t a) { return (x + a - 1) / a * a; }

}  // namespace

// ---------------------------------------------------------------------------------------------------------------

TEST(GGUF, EveryValueTypeRoundTrips) {
    const std::string dir = tp_test::temp_dir("gguf");
    GGUFWriter w;
    add_all_values(w);
    const std::string path = dir + "/values.gguf";
    w.write(path);
    GGUFReader r(path);
    EXPECT_EQ(r.version(), 3u);
    EXPECT_EQ(r.alignment(), 32u);
    EXPECT_EQ(r.tensors().size(), 0u);

    // order: general.alignment first, then insertion order
    ASSERT_EQ(r.metadata().size(), 41u);
    EXPECT_EQ(r.metadata()[0].first, "general.alignment");
    EXPECT_EQ(r.metadata()[1].first, "u8.max");
    EXPECT_EQ(r.metadata().back().first, "arr.empty_str");

    EXPECT_EQ(r.get("u8.max").type, GGUFType::UINT8);
    EXPECT_EQ(r.get_u64("u8.max"), 255u);
    EXPECT_EQ(r.get_u64("u8.zero"), 0u);
    EXPECT_EQ(r.get("i8.min").type, GGUFType::INT8);
    EXPECT_EQ(r.get_i64("i8.min"), -128);
    EXPECT_EQ(r.get_i64("i8.max"), 127);
    EXPECT_EQ(r.get_u64("u16.max"), 65535u);
    EXPECT_EQ(r.get_i64("i16.min"), -32768);
    EXPECT_EQ(r.get_u64("u32.max"), 4294967295u);
    EXPECT_EQ(r.get_i64("i32.min"), std::numeric_limits<int32_t>::min());
    EXPECT_EQ(r.get("u64.max").type, GGUFType::UINT64);
    EXPECT_EQ(r.get_u64("u64.max"), std::numeric_limits<uint64_t>::max());
    EXPECT_EQ(r.get("i64.min").type, GGUFType::INT64);
    EXPECT_EQ(r.get_i64("i64.min"), std::numeric_limits<int64_t>::min());
    EXPECT_EQ(r.get_i64("i64.max"), std::numeric_limits<int64_t>::max());
    EXPECT_EQ(r.get("f32.nan").type, GGUFType::FLOAT32);
    EXPECT_TRUE(std::isnan(r.get_f64("f32.nan")));
    EXPECT_EQ(r.get_f64("f32.negzero"), 0.0);
    EXPECT_TRUE(std::signbit(r.get_f64("f32.negzero")));
    EXPECT_EQ(r.get_f64("f32.inf"), std::numeric_limits<double>::infinity());
    EXPECT_EQ(static_cast<float>(r.get_f64("f32.denorm")), std::numeric_limits<float>::denorm_min());
    EXPECT_EQ(static_cast<float>(r.get_f64("f32.max")), std::numeric_limits<float>::max());
    EXPECT_EQ(r.get_f64("f32.tenth"), static_cast<double>(0.1f));
    EXPECT_EQ(r.get("f64.nan").type, GGUFType::FLOAT64);
    EXPECT_TRUE(std::isnan(r.get_f64("f64.nan")));
    EXPECT_EQ(r.get_f64("f64.neginf"), -std::numeric_limits<double>::infinity());
    EXPECT_EQ(r.get_f64("f64.denorm"), std::numeric_limits<double>::denorm_min());
    EXPECT_EQ(r.get_f64("f64.pi"), 3.141592653589793);
    EXPECT_EQ(r.get("bool.true").type, GGUFType::BOOL);
    EXPECT_TRUE(r.get_bool("bool.true"));
    EXPECT_FALSE(r.get_bool("bool.false"));
    EXPECT_EQ(r.get_string("str.empty"), "");
    EXPECT_EQ(r.get_string("str.utf8"), "Grüße, 世界 🤖");
    EXPECT_EQ(r.get_string("str.nul"), std::string("a\0b", 3));

    auto arr = [&](const char* key, GGUFType et, size_t n) -> const GGUFValue& {
        const GGUFValue& v = r.get(key);
        EXPECT_EQ(v.type, GGUFType::ARRAY) << key;
        EXPECT_EQ(v.array_type, et) << key;
        EXPECT_EQ(v.array.size(), n) << key;
        for (const GGUFValue& item : v.array) EXPECT_EQ(item.type, et) << key;
        return v;
    };
    EXPECT_EQ(arr("arr.u8", GGUFType::UINT8, 2).array[1].u, 255u);
    EXPECT_EQ(arr("arr.i8", GGUFType::INT8, 2).array[0].i, -128);
    EXPECT_EQ(arr("arr.u16", GGUFType::UINT16, 2).array[1].u, 65535u);
    EXPECT_EQ(arr("arr.i16", GGUFType::INT16, 2).array[0].i, -32768);
    EXPECT_EQ(arr("arr.u32", GGUFType::UINT32, 2).array[1].u, 4294967295u);
    arr("arr.i32", GGUFType::INT32, 3);
    EXPECT_EQ(r.get_i64_array("arr.i32"),
              (std::vector<int64_t>{std::numeric_limits<int32_t>::min(), 0, std::numeric_limits<int32_t>::max()}));
    EXPECT_EQ(arr("arr.u64", GGUFType::UINT64, 2).array[1].u, UINT64_MAX);
    EXPECT_EQ(r.get_i64_array("arr.i64"), (std::vector<int64_t>{INT64_MIN, INT64_MAX}));
    arr("arr.f32", GGUFType::FLOAT32, 4);
    std::vector<float> f = r.get_f32_array("arr.f32");
    EXPECT_EQ(f[0], 1.5f);
    EXPECT_TRUE(std::signbit(f[1]));
    EXPECT_TRUE(std::isnan(f[2]));
    EXPECT_EQ(f[3], 0.1f);
    EXPECT_EQ(arr("arr.f64", GGUFType::FLOAT64, 2).array[1].f, -5e-324);
    EXPECT_EQ(arr("arr.bool", GGUFType::BOOL, 2).array[0].u, 1u);
    arr("arr.str", GGUFType::STRING, 5);
    EXPECT_EQ(r.get_string_array("arr.str"),
              (std::vector<std::string>{"", "a b", "Ω≈ç√", "🤖", std::string(300, 'x')}));
    arr("arr.empty_i32", GGUFType::INT32, 0);
    EXPECT_TRUE(r.get_string_array("arr.empty_str").empty());
}

TEST(GGUF, SetReplacesInPlace) {
    const std::string dir = tp_test::temp_dir("gguf");
    GGUFWriter w;
    w.set("a", GGUFValue::u32(1));
    w.set("b", GGUFValue::str("x"));
    w.set("a", GGUFValue::str("replaced"));
    w.write(dir + "/f.gguf");
    GGUFReader r(dir + "/f.gguf");
    ASSERT_EQ(r.metadata().size(), 3u);
    EXPECT_EQ(r.metadata()[1].first, "a");
    EXPECT_EQ(r.get_string("a"), "replaced");
    EXPECT_EQ(r.metadata()[2].first, "b");
}

TEST(GGUF, EveryTensorTypeRoundTrips) {
    const std::string dir = tp_test::temp_dir("gguf");
    const std::vector<TensorCase> cases = all_tensor_cases();
    GGUFWriter w;
    w.set("general.architecture", GGUFValue::str("thinkproprio"));
    for (const TensorCase& c : cases) w.add_tensor_copy(c.name, c.type, c.dims, c.data.data());
    EXPECT_EQ(w.n_tensors(), cases.size());
    const std::string path = dir + "/tensors.gguf";
    w.write(path);

    GGUFReader r(path);
    ASSERT_EQ(r.tensors().size(), cases.size());
    EXPECT_EQ(r.data_offset() % 32, 0u);
    uint64_t expect_off = 0;
    for (size_t k = 0; k < cases.size(); k++) {
        const TensorCase& c = cases[k];
        const GGUFTensorInfo& t = r.tensors()[k];
        EXPECT_EQ(t.name, c.name);
        EXPECT_EQ(t.type, c.type) << c.name;
        EXPECT_EQ(t.dims, c.dims) << c.name;
        EXPECT_EQ(t.torch_shape(), std::vector<int64_t>(c.dims.rbegin(), c.dims.rend())) << c.name;
        EXPECT_EQ(t.nbytes, c.data.size()) << c.name;
        // ggml's own reader requires exactly this packing: in order, each tensor padded to the alignment
        EXPECT_EQ(t.offset, expect_off) << c.name;
        expect_off += align_up(t.nbytes, 32);
        EXPECT_EQ(bytes_of(t.data, t.nbytes), c.data) << c.name;
        EXPECT_EQ(reinterpret_cast<uintptr_t>(t.data) % 32, 0u) << c.name;
        EXPECT_EQ(&r.tensor(c.name), &t);
    }
    // the data blob ends padded, as ggml writes it
    EXPECT_EQ(r.file_size(), r.data_offset() + expect_off);
    EXPECT_EQ(r.tensor("t.q4_0").n_elements(), 128);
    EXPECT_EQ(r.tensor("t.q6_k").n_elements(), 512);
    EXPECT_EQ(r.find_tensor("nope"), nullptr);

    // dequantized values read back equal those of the original bytes
    const GGUFTensorInfo& q = r.tensor("t.q8_0");
    std::vector<float> a(192), b(192);
    dequantize_row_ref(GGMLType::Q8_0, q.data, a.data(), 192);
    dequantize_row_ref(GGMLType::Q8_0, cases[3].data.data(), b.data(), 192);
    EXPECT_EQ(a, b);
}

TEST(GGUF, ExactByteLayout) {
    const std::string dir = tp_test::temp_dir("gguf");
    GGUFWriter w;
    w.set("a", GGUFValue::u8(7));
    w.set("s", GGUFValue::arr_str({"hi"}));
    const float data[2] = {1.0f, 2.0f};
    w.add_tensor_copy("t", GGMLType::F32, {2}, data);
    w.write(dir + "/f.gguf");

    Bytes e = header(1, 3);
    e.str("general.alignment").u32(4).u32(32);
    e.str("a").u32(0).u8(7);
    e.str("s").u32(9).u32(8).u64(1).str("hi");
    e.tinfo("t", {2}, 0, 0);
    e.pad_to(32);
    e.put(1.0f).put(2.0f);
    e.pad_to(32);
    EXPECT_EQ(tp_test::read_file(dir + "/f.gguf"), e.b);
}

// Regression: add_tensor_copy kept only the pointer, so a loop over temporaries wrote freed memory (ASan).
TEST(GGUF, AddTensorCopyCopiesTheBytesAtOnce) {
    const std::string dir = tp_test::temp_dir("gguf");
    GGUFWriter w;
    std::vector<float> v = {1.0f, 2.0f, 3.0f};
    w.add_tensor_copy("kept", GGMLType::F32, {3}, v.data());
    std::fill(v.begin(), v.end(), -7.0f);  // changed after the call: the file still has the old values
    for (int k = 0; k < 3; ++k) {
        std::vector<float> tmp(4, static_cast<float>(k));  // freed at the end of each iteration
        w.add_tensor_copy("tmp" + std::to_string(k), GGMLType::F32, {4}, tmp.data());
    }
    w.write(dir + "/f.gguf");
    GGUFReader r(dir + "/f.gguf");
    const float* kept = reinterpret_cast<const float*>(r.tensor("kept").data);
    EXPECT_EQ(std::vector<float>(kept, kept + 3), (std::vector<float>{1.0f, 2.0f, 3.0f}));
    for (int k = 0; k < 3; ++k) {
        const float* t = reinterpret_cast<const float*>(r.tensor("tmp" + std::to_string(k)).data);
        EXPECT_EQ(std::vector<float>(t, t + 4), std::vector<float>(4, static_cast<float>(k)));
    }
}

TEST(GGUF, CustomAlignment) {
    const std::string dir = tp_test::temp_dir("gguf");
    GGUFWriter w;
    w.set_alignment(64);
    std::vector<float> v(5, 1.0f);
    w.add_tensor_copy("a", GGMLType::F32, {5}, v.data());
    w.add_tensor_copy("b", GGMLType::F32, {3}, v.data());
    w.write(dir + "/f.gguf");
    GGUFReader r(dir + "/f.gguf");
    EXPECT_EQ(r.alignment(), 64u);
    EXPECT_EQ(r.get_u64("general.alignment"), 64u);
    EXPECT_EQ(r.data_offset() % 64, 0u);
    EXPECT_EQ(r.tensor("b").offset, 64u);
    EXPECT_EQ(r.file_size(), r.data_offset() + 128);

    EXPECT_THROW(w.set_alignment(24), Error);
    EXPECT_THROW(w.set_alignment(4), Error);
    EXPECT_THROW(w.set_alignment(0), Error);
    EXPECT_THROW(w.set("general.alignment", GGUFValue::i32(32)), Error);
}

TEST(GGUF, ReadsNestedArraysGapsAndOtherOrder) {
    const std::string dir = tp_test::temp_dir("gguf");
    Bytes f = header(2, 3);
    f.kv_u32("general.alignment", 16);
    // [[1, 2], [3]] as array<array<int32>>
    f.str("nested").u32(9).u32(9).u64(2);
    f.u32(5).u64(2).i32(1).i32(2);
    f.u32(5).u64(1).i32(3);
    // [["x"], []] as array<array<string>>
    f.str("nested.str").u32(9).u32(9).u64(2);
    f.u32(8).u64(1).str("x");
    f.u32(8).u64(0);
    f.tinfo("late", {4}, 0, 32);  // a gap before it, and stored after "early"
    f.tinfo("early", {2}, 0, 0);
    f.pad_to(16);
    const size_t data = f.b.size();
    f.put(5.0f).put(6.0f).zeros(24).put(1.0f).put(2.0f).put(3.0f).put(4.0f);
    const std::string path = write_bytes(dir, "n.gguf", f.b);

    GGUFReader r(path);
    EXPECT_EQ(r.alignment(), 16u);
    EXPECT_EQ(r.data_offset(), data);
    const GGUFValue& n = r.get("nested");
    ASSERT_EQ(n.array_type, GGUFType::ARRAY);
    ASSERT_EQ(n.array.size(), 2u);
    EXPECT_EQ(n.array[0].array_type, GGUFType::INT32);
    ASSERT_EQ(n.array[0].array.size(), 2u);
    EXPECT_EQ(n.array[0].array[1].i, 2);
    EXPECT_EQ(n.array[1].array[0].i, 3);
    const GGUFValue& ns = r.get("nested.str");
    EXPECT_EQ(ns.array[0].array[0].s, "x");
    EXPECT_TRUE(ns.array[1].array.empty());
    const float* late = reinterpret_cast<const float*>(r.tensor("late").data);
    const float* early = reinterpret_cast<const float*>(r.tensor("early").data);
    EXPECT_EQ(late[3], 4.0f);
    EXPECT_EQ(early[1], 6.0f);
}

// Each corrupt header is rejected with a message naming the file and what is wrong, without a big allocation.
TEST(GGUF, RejectsCorruptHeaders) {
    const std::string dir = tp_test::temp_dir("gguf");
    struct Case {
        std::string name;
        std::string bytes;
        std::vector<std::string> parts;
    };
    const uint64_t huge = 1ull << 62;
    Bytes one_f32_tensor_ok = header(1, 0);
    std::vector<Case> cases;
    auto add = [&](const std::string& n, const Bytes& b, std::vector<std::string> parts) {
        cases.push_back({n, b.b, std::move(parts)});
    };
    add("empty", Bytes(), {"too short"});
    add("magic", Bytes().raw("GGML").u32(3).u64(0).u64(0), {"not a GGUF file", "GGML"});
    add("version2", header(0, 0, 2), {"version 2", "only version 3"});
    add("version1", header(0, 0, 1), {"version 1"});
    add("bigendian", header(0, 0, 0x03000000u), {"big-endian"});
    add("short_header", Bytes().raw("GGUF").u32(3).u32(0), {"truncated"});
    add("huge_tensors", header(huge, 0), {"4611686018427387904 tensors"});
    add("huge_kv", header(0, huge), {"4611686018427387904 metadata entries"});
    add("kv_count_vs_size", header(0, 100).str("k").u32(0).u8(1), {"100 metadata entries"});
    add("key_len", header(0, 1).u64(1ull << 60).raw("k").u32(0).u8(0), {"metadata entry #0", "string length"});
    add("value_type", header(0, 1).str("k").u32(13).u64(0), {"key 'k'", "unknown value type 13"});
    add("array_type", header(0, 1).str("k").u32(9).u32(99).u64(0), {"key 'k'", "unknown array element type 99"});
    add("array_count", header(0, 1).str("k").u32(9).u32(0).u64(1ull << 61).u64(0), {"key 'k'", "does not fit"});
    add("array_str_count", header(0, 1).str("k").u32(9).u32(8).u64(1ull << 40).u64(0), {"key 'k'", "does not fit"});
    add("string_value_len", header(0, 1).str("k").u32(8).u64(1000).raw("abc"), {"key 'k'", "string length 1000"});
    add("bool_value", header(0, 1).str("k").u32(7).u8(2).zeros(8), {"key 'k'", "bool value 2"});
    add("dup_key", header(0, 2).str("x").u32(0).u8(1).str("x").u32(0).u8(2).zeros(8), {"duplicate key 'x'"});
    add("align_pow2", header(0, 1).kv_u32("general.alignment", 24).zeros(8), {"general.alignment", "power of two"});
    add("align_zero", header(0, 1).kv_u32("general.alignment", 0).zeros(8), {"general.alignment", "power of two"});
    add("align_type", header(0, 1).str("general.alignment").u32(10).u64(32).zeros(8),
        {"general.alignment", "must be uint32", "uint64"});
    {
        Bytes deep = header(0, 1).str("deep").u32(9);
        for (int k = 0; k < 12; k++) deep.u32(9).u64(1);
        deep.u32(0).u64(0).zeros(64);
        add("deep_nesting", deep, {"key 'deep'", "nested deeper"});
    }
    add("n_dims5", header(1, 0).tinfo("w", {1, 1, 1, 1, 1}, 0, 0).zeros(64), {"tensor 'w'", "n_dims is 5"});
    add("n_dims0", header(1, 0).tinfo("w", {}, 0, 0).zeros(64), {"tensor 'w'", "n_dims is 0"});
    add("dim_zero", header(1, 0).tinfo("w", {4, 0}, 0, 0).zeros(64), {"tensor 'w'", "dimension 1 is 0"});
    add("dim_negative", header(1, 0).tinfo("w", {~0ull}, 0, 0).zeros(64), {"tensor 'w'", "must be positive"});
    add("dim_overflow", header(1, 0).tinfo("w", {1ull << 32, 1ull << 32}, 0, 0).zeros(64),
        {"tensor 'w'", "overflows"});
    add("too_many_bytes", header(1, 0).tinfo("w", {1ull << 30, 1ull << 30}, 0, 0).zeros(64),
        {"tensor 'w'", "do not fit"});
    add("tensor_type", header(1, 0).tinfo("w", {32}, 3, 0).zeros(64), {"tensor 'w'", "tensor type 3"});
    add("tensor_type_big", header(1, 0).tinfo("w", {32}, 0xFFFFFFFFu, 0).zeros(64), {"tensor 'w'", "4294967295"});
    add("block_multiple", header(1, 0).tinfo("w", {33}, 8, 0).zeros(64),
        {"tensor 'w'", "ne0 = 33", "q8_0 block size 32"});
    add("dup_tensor", header(2, 0).tinfo("w", {1}, 0, 0).tinfo("w", {1}, 0, 32).zeros(128),
        {"duplicate tensor name 'w'"});
    add("misaligned", header(1, 0).tinfo("w", {1}, 0, 8).zeros(64),
        {"tensor 'w'", "offset 8", "not a multiple of general.alignment 32"});
    {
        Bytes b = header(1, 0).tinfo("w", {4}, 0, 0);
        b.pad_to(32).zeros(15);  // 16 bytes needed
        add("beyond_end", b, {"tensor 'w'", "offset 0 + 16 bytes", "beyond end of file (size " +
                                                                     std::to_string(b.b.size()) + ")"});
    }
    add("offset_huge", header(1, 0).tinfo("w", {4}, 0, ~0ull << 5).pad_to(32).zeros(64),
        {"tensor 'w'", "beyond end of file"});
    add("tensor_name_len", header(1, 0).u64(1ull << 59).zeros(40), {"tensor info #0", "string length"});
    add("truncated_tensor_info", header(1, 0).str("w").u32(2).u64(4).u64(4).u32(0).zeros(3),
        {"tensor 'w'", "truncated"});
    (void)one_f32_tensor_ok;

    for (const Case& c : cases) {
        SCOPED_TRACE(c.name);
        const std::string path = write_bytes(dir, c.name + ".gguf", c.bytes);
        AllocTracker t;
        expect_error(path, c.parts);
        EXPECT_LT(t.max(), 64u * 1024) << "largest single allocation while rejecting " << c.name;
    }
}

// Cutting a valid file anywhere before the end of its last tensor's data gives tp::Error, never a crash; from there
// on (only padding missing) the file is still valid.
TEST(GGUF, TruncatedAtEveryOffset) {
    const std::string dir = tp_test::temp_dir("gguf");
    GGUFWriter w;
    add_all_values(w);
    const float v[5] = {1, 2, 3, 4, 5};
    std::vector<uint8_t> q(34);
    std::vector<float> ones(32, 0.5f);
    quantize_row_ref(GGMLType::Q8_0, ones.data(), q.data(), 32);
    w.add_tensor_copy("a", GGMLType::F32, {5}, v);
    w.add_tensor_copy("b", GGMLType::Q8_0, {32}, q.data());
    w.add_tensor_copy("c", GGMLType::F32, {3}, v);  // 12 bytes, then 20 bytes of padding
    const std::string full_path = dir + "/full.gguf";
    w.write(full_path);
    const std::string full = tp_test::read_file(full_path);
    size_t data_end;
    {
        GGUFReader r(full_path);
        data_end = r.data_offset() + r.tensor("c").offset + r.tensor("c").nbytes;
        ASSERT_LT(data_end, full.size());
    }
    int errors = 0, ok = 0;
    AllocTracker t;
    for (size_t len = 0; len < full.size(); len++) {
        const std::string path = write_scratch(dir, full.substr(0, len));
        struct Remove {
            std::string p;
            ~Remove() { std::remove(p.c_str()); }
        } remove_it{path};
        try {
            GGUFReader r(path);
            ok++;
            EXPECT_GE(len, data_end) << "opened a file cut at " << len;
        } catch (const Error& e) {
            errors++;
            EXPECT_LT(len, data_end) << "rejected a file cut at " << len << ": " << e.what();
            EXPECT_TRUE(contains(e.what(), path)) << e.what();
        }
    }
    EXPECT_EQ(errors, static_cast<int>(data_end));
    EXPECT_EQ(ok, static_cast<int>(full.size() - data_end));
    EXPECT_LT(t.max(), 1u << 20);
}

// Random byte corruption: tp::Error or a file whose every tensor lies inside it; never a crash or another exception.
TEST(GGUF, RandomCorruptionNeverCrashes) {
    const std::string dir = tp_test::temp_dir("gguf");
    GGUFWriter w;
    add_all_values(w);
    for (const TensorCase& c : all_tensor_cases()) w.add_tensor_copy(c.name, c.type, c.dims, c.data.data());
    const std::string full_path = dir + "/full.gguf";
    w.write(full_path);
    const std::string full = tp_test::read_file(full_path);
    size_t header_end;
    {
        GGUFReader r(full_path);
        header_end = r.data_offset();
    }
    int errors = 0, ok = 0;
    auto attempt = [&](const std::string& bytes) {
        const std::string path = write_scratch(dir, bytes);
        struct Remove {
            std::string p;
            ~Remove() { std::remove(p.c_str()); }
        } remove_it{path};
        try {
            GGUFReader r(path);
            ok++;
            for (const GGUFTensorInfo& t : r.tensors()) {
                ASSERT_LE(r.data_offset() + t.offset + t.nbytes, r.file_size()) << t.name;
                ASSERT_EQ(t.offset % r.alignment(), 0u) << t.name;
            }
        } catch (const Error&) {
            errors++;
        } catch (const std::exception& e) {
            ADD_FAILURE() << "non-tp::Error exception: " << e.what();
        }
    };
    AllocTracker t;
    // every header byte set to a few hostile values
    for (size_t pos = 0; pos < header_end; pos++) {
        for (uint8_t val : {uint8_t(0xFF), uint8_t(0x80), uint8_t(0x00), uint8_t(0x7F)}) {
            if (static_cast<uint8_t>(full[pos]) == val) continue;
            std::string b = full;
            b[pos] = static_cast<char>(val);
            attempt(b);
        }
    }
    // random multi-byte corruption anywhere, mostly in the header
    std::mt19937 rng(99);
    for (int it = 0; it < 1500; it++) {
        std::string b = full;
        const int n = 1 + static_cast<int>(rng() % 4);
        for (int k = 0; k < n; k++) {
            const size_t limit = (it % 4 == 0) ? b.size() : header_end;
            b[rng() % limit] = static_cast<char>(rng() & 0xFF);
        }
        if (it % 7 == 0) b.resize(rng() % b.size());
        attempt(b);
    }
    EXPECT_GT(errors, 1000);
    EXPECT_GT(ok, 10);  // corruption inside values / data is not detectable and must still open
    EXPECT_LT(t.max(), 1u << 20) << "largest single allocation";
}

TEST(GGUFWriter, ThrowingProducerLeavesNoFile) {
    const std::string dir = tp_test::temp_dir("gguf-throw");
    const std::string target = dir + "/model.gguf";
    auto make = [](bool fail_second, bool std_exception) {
        GGUFWriter w;
        w.set("k", GGUFValue::u32(1));
        w.add_tensor("first", GGMLType::F32, {4}, [](uint8_t* dst, size_t n) { std::memset(dst, 1, n); });
        w.add_tensor("second", GGMLType::F32, {4}, [=](uint8_t* dst, size_t n) {
            if (fail_second && std_exception) throw std::runtime_error("plain failure");
            if (fail_second) fail("boom");
            std::memset(dst, 2, n);
        });
        return w;
    };
    try {
        make(true, false).write(target);
        FAIL() << "no throw";
    } catch (const Error& e) {
        EXPECT_TRUE(contains(e.what(), "boom")) << e.what();
        EXPECT_TRUE(contains(e.what(), "second")) << e.what();
        EXPECT_TRUE(contains(e.what(), target)) << e.what();
    }
    EXPECT_TRUE(tp_test::list_dir(dir).empty()) << "left: " << tp_test::list_dir(dir)[0];
    EXPECT_THROW(make(true, true).write(target), std::runtime_error);
    EXPECT_TRUE(tp_test::list_dir(dir).empty());

    // An existing target survives a failed rewrite untouched.
    make(false, false).write(target);
    const std::string good = tp_test::read_file(target);
    GGUFWriter other;
    other.add_tensor("x", GGMLType::F32, {1}, [](uint8_t*, size_t) { fail("nope"); });
    EXPECT_THROW(other.write(target), Error);
    EXPECT_EQ(tp_test::read_file(target), good);
    EXPECT_EQ(tp_test::list_dir(dir), std::vector<std::string>{"model.gguf"});
    GGUFReader r(target);
    EXPECT_EQ(r.tensor("second").data[0], 2);
}

TEST(GGUFWriter, ProducersCalledInOrderIntoOneBuffer) {
    const std::string dir = tp_test::temp_dir("gguf");
    GGUFWriter w;
    std::vector<std::string> calls;
    std::vector<const uint8_t*> ptrs;
    auto producer = [&](const std::string& name, uint8_t fill) {
        return [&, name, fill](uint8_t* dst, size_t n) {
            calls.push_back(name + ":" + std::to_string(n));
            ptrs.push_back(dst);
            for (size_t k = 0; k < n; k++) EXPECT_EQ(dst[k], 0) << "buffer not cleared for " << name;
            std::memset(dst, fill, n);
        };
    };
    w.add_tensor("big", GGMLType::F32, {64, 4}, producer("big", 1));
    w.add_tensor("small", GGMLType::Q8_0, {32}, producer("small", 2));
    w.add_tensor("mid", GGMLType::F16, {10, 3}, producer("mid", 3));
    EXPECT_TRUE(calls.empty());  // nothing produced before write()
    std::vector<std::pair<size_t, size_t>> progress;
    w.write(dir + "/f.gguf", [&](size_t i, size_t n) { progress.emplace_back(i, n); });
    EXPECT_EQ(calls, (std::vector<std::string>{"big:1024", "small:34", "mid:60"}));
    EXPECT_EQ(ptrs[0], ptrs[1]);
    EXPECT_EQ(ptrs[1], ptrs[2]);
    EXPECT_EQ(progress, (std::vector<std::pair<size_t, size_t>>{{1, 3}, {2, 3}, {3, 3}}));
    GGUFReader r(dir + "/f.gguf");
    EXPECT_EQ(r.tensor("small").data[33], 2);
    EXPECT_EQ(r.tensor("mid").data[59], 3);
}

TEST(GGUFWriter, RejectsWhatGgmlCannotRead) {
    GGUFWriter w;
    const float d[256] = {};
    EXPECT_THROW(w.add_tensor_copy(std::string(64, 'n'), GGMLType::F32, {1}, d), Error);
    EXPECT_NO_THROW(w.add_tensor_copy(std::string(63, 'n'), GGMLType::F32, {1}, d));
    EXPECT_THROW(w.add_tensor_copy("", GGMLType::F32, {1}, d), Error);
    w.add_tensor_copy("w", GGMLType::F32, {1}, d);
    EXPECT_THROW(w.add_tensor_copy("w", GGMLType::F32, {1}, d), Error);
    EXPECT_THROW(w.add_tensor_copy("a", GGMLType::F32, {}, d), Error);
    EXPECT_THROW(w.add_tensor_copy("b", GGMLType::F32, {1, 1, 1, 1, 1}, d), Error);
    EXPECT_THROW(w.add_tensor_copy("c", GGMLType::F32, {4, 0}, d), Error);
    EXPECT_THROW(w.add_tensor_copy("d", GGMLType::F32, {-4}, d), Error);
    try {
        w.add_tensor_copy("e", GGMLType::Q8_0, {48}, d);
        FAIL() << "no throw";
    } catch (const Error& e) {
        EXPECT_TRUE(contains(e.what(), "'e'")) << e.what();
        EXPECT_TRUE(contains(e.what(), "q8_0")) << e.what();
    }
    EXPECT_THROW(w.add_tensor_copy("f", static_cast<GGMLType>(3), {32}, d), Error);
    EXPECT_THROW(w.add_tensor_copy("g", GGMLType::F32, {1}, nullptr), Error);
    EXPECT_THROW(w.add_tensor("h", GGMLType::F32, {1}, GGUFWriter::Producer()), Error);
    EXPECT_EQ(w.n_tensors(), 2u);

    try {
        w.set("nested", GGUFValue::arr(GGUFType::ARRAY, {GGUFValue::arr_i32({1})}));
        FAIL() << "no throw";
    } catch (const Error& e) {
        EXPECT_TRUE(contains(e.what(), "nested")) << e.what();
    }
    EXPECT_THROW(w.set("mixed", GGUFValue::arr(GGUFType::INT32, {GGUFValue::i32(1), GGUFValue::u8(2)})), Error);
    GGUFValue bad = GGUFValue::u8(1);
    bad.u = 300;
    EXPECT_THROW(w.set("bad", bad), Error);
    GGUFValue badi = GGUFValue::i16(1);
    badi.i = -40000;
    EXPECT_THROW(w.set("badi", badi), Error);
}

TEST(GGUF, GettersNameFileAndKey) {
    const std::string dir = tp_test::temp_dir("gguf");
    GGUFWriter w;
    w.set("neg", GGUFValue::i32(-1));
    w.set("big", GGUFValue::u64(UINT64_MAX));
    w.set("n", GGUFValue::u8(3));
    w.set("ints", GGUFValue::arr_i32({1, 2}));
    w.set("name", GGUFValue::str("x"));
    const std::string path = dir + "/g.gguf";
    w.write(path);
    GGUFReader r(path);
    auto expect_msg = [&](auto fn, const std::string& part) {
        try {
            fn();
            ADD_FAILURE() << "no throw, expected " << part;
        } catch (const Error& e) {
            EXPECT_TRUE(contains(e.what(), path)) << e.what();
            EXPECT_TRUE(contains(e.what(), part)) << e.what();
        }
    };
    expect_msg([&] { r.get("missing.key"); }, "missing key 'missing.key'");
    expect_msg([&] { r.get_u64("neg"); }, "'neg'");
    expect_msg([&] { r.get_i64("big"); }, "'big'");
    expect_msg([&] { r.get_string("n"); }, "'n'");
    expect_msg([&] { r.get_bool("n"); }, "expected bool");
    expect_msg([&] { r.get_string_array("ints"); }, "'ints'");
    expect_msg([&] { r.get_f32_array("name"); }, "'name'");
    expect_msg([&] { r.tensor("w.missing"); }, "tensor 'w.missing'");
    EXPECT_EQ(r.get_u64("n"), 3u);
    EXPECT_EQ(r.get_i64("n"), 3);
    EXPECT_EQ(r.get_f64("neg"), -1.0);
    EXPECT_EQ(r.get_f32_array("ints"), (std::vector<float>{1.0f, 2.0f}));
    EXPECT_EQ(r.find("missing.key"), nullptr);
    EXPECT_NE(r.find("n"), nullptr);
}

TEST(GGUF, MissingFileNamesIt) {
    const std::string path = tp_test::temp_dir("gguf") + "/does-not-exist.gguf";
    try {
        GGUFReader r(path);
        FAIL() << "no throw";
    } catch (const Error& e) {
        EXPECT_TRUE(contains(e.what(), path)) << e.what();
    }
}

// ---- thinkproprio inspect ----

namespace {

std::string make_inspect_file(const std::string& dir) {
    GGUFWriter w;
    w.set("general.architecture", GGUFValue::str("thinkproprio"));
    w.set("general.name", GGUFValue::str("tiny"));
    std::vector<std::string> toks;
    for (int k = 0; k < 1000; k++) toks.push_back("tok" + std::to_string(k));
    w.set("tokenizer.ggml.tokens", GGUFValue::arr_str(toks));
    w.set("short", GGUFValue::arr_i32({1, 2, 3}));
    w.set("u64", GGUFValue::u64(UINT64_MAX));
    w.set("nan", GGUFValue::f32(std::numeric_limits<float>::quiet_NaN()));
    w.set("tenth", GGUFValue::f32(0.1f));
    w.set("ctl", GGUFValue::str("line1\nline2\x01"));
    w.set("long", GGUFValue::str(std::string(500, 'z')));
    std::vector<uint8_t> q(ggml_row_size(GGMLType::Q8_0, 64) * 3, 0);
    w.add_tensor_copy("v.proj.weight", GGMLType::Q8_0, {64, 3}, q.data());
    std::vector<float> f(8, 1.0f);
    w.add_tensor_copy("v.proj.bias", GGMLType::F32, {8}, f.data());
    const std::string path = dir + "/inspect.gguf";
    w.write(path);
    return path;
}

size_t count_lines(const std::string& s) {
    size_t n = 0;
    for (char c : s) n += c == '\n';
    return n;
}

}  // namespace

TEST(Inspect, TextOutput) {
    const std::string path = make_inspect_file(tp_test::temp_dir("inspect"));
    tp_test::RunResult r = tp_test::run(tp_test::cli() + " inspect " + path);
    ASSERT_EQ(r.exit_code, 0) << r.err;
    EXPECT_TRUE(contains(r.out, "version:   3")) << r.out;
    EXPECT_TRUE(contains(r.out, "alignment: 32")) << r.out;
    EXPECT_TRUE(contains(r.out, "\"tiny\"")) << r.out;
    EXPECT_TRUE(contains(r.out, "array<string>")) << r.out;
    EXPECT_TRUE(contains(r.out, "\"tok7\", ... 992 more] (1000 items)")) << r.out;
    EXPECT_FALSE(contains(r.out, "tok8\"")) << "long array not abbreviated";
    EXPECT_TRUE(contains(r.out, "[1, 2, 3] (3 items)")) << r.out;
    EXPECT_TRUE(contains(r.out, "18446744073709551615")) << r.out;
    EXPECT_TRUE(contains(r.out, "0.1\n")) << r.out;
    EXPECT_TRUE(contains(r.out, "\"line1\\nline2\\x01\"")) << r.out;
    EXPECT_TRUE(contains(r.out, "... (500 bytes)")) << r.out;
    // tensor rows: name, type, PyTorch-order shape, bytes
    bool row = false;
    std::istringstream lines(r.out);
    for (std::string line; std::getline(lines, line);) {
        if (contains(line, "v.proj.weight")) {
            row = true;
            EXPECT_TRUE(contains(line, "q8_0")) << line;
            EXPECT_TRUE(contains(line, "[3, 64]")) << line;
            EXPECT_TRUE(contains(line, " 204 ")) << line;
        }
    }
    EXPECT_TRUE(row) << r.out;
    // 192 + 8 parameters, 204 + 32 bytes, 236 * 8 / 200 = 9.44 bits per weight
    EXPECT_TRUE(contains(r.out, "totals: 2 tensors, 200 parameters, 236 bytes, 9.440 bits per weight")) << r.out;
}

TEST(Inspect, JsonOutput) {
    const std::string path = make_inspect_file(tp_test::temp_dir("inspect"));
    tp_test::RunResult r = tp_test::run(tp_test::cli() + " inspect " + path + " --json");
    ASSERT_EQ(r.exit_code, 0) << r.err;
    nlohmann::ordered_json j = nlohmann::ordered_json::parse(r.out);  // throws unless exactly one JSON value
    ASSERT_TRUE(j.is_object());
    EXPECT_EQ(j["file"], path);
    EXPECT_EQ(j["version"], 3);
    EXPECT_EQ(j["alignment"], 32);
    const nlohmann::ordered_json& md = j["metadata"];
    EXPECT_EQ(md["general.name"], "tiny");
    EXPECT_EQ(md["general.alignment"], 32);
    EXPECT_EQ(md["u64"].get<uint64_t>(), UINT64_MAX);
    EXPECT_EQ(md["nan"], "nan");
    EXPECT_EQ(md["tenth"].get<double>(), 0.1);
    EXPECT_EQ(md["short"], nlohmann::ordered_json::array({1, 2, 3}));
    EXPECT_EQ(md["long"].get<std::string>().size(), 500u);
    const nlohmann::ordered_json& toks = md["tokenizer.ggml.tokens"];
    EXPECT_EQ(toks["type"], "array");
    EXPECT_EQ(toks["element_type"], "string");
    EXPECT_EQ(toks["count"], 1000);
    ASSERT_EQ(toks["head"].size(), 8u);
    EXPECT_EQ(toks["head"][7], "tok7");
    // metadata in file order
    EXPECT_EQ(md.begin().key(), "general.alignment");
    ASSERT_EQ(j["tensors"].size(), 2u);
    const nlohmann::ordered_json& t = j["tensors"][0];
    EXPECT_EQ(t["name"], "v.proj.weight");
    EXPECT_EQ(t["type"], "q8_0");
    EXPECT_EQ(t["shape"], nlohmann::ordered_json::array({3, 64}));
    EXPECT_EQ(t["bytes"], 204);
    EXPECT_EQ(t["offset"], 0);
    EXPECT_EQ(j["tensors"][1]["offset"], 224);
    EXPECT_EQ(j["totals"]["parameters"], 200);
    EXPECT_EQ(j["totals"]["bytes"], 236);
    EXPECT_DOUBLE_EQ(j["totals"]["bits_per_weight"].get<double>(), 9.44);
    GGUFReader reader(path);
    EXPECT_EQ(j["data_offset"], reader.data_offset());
}

TEST(Inspect, NoTensors) {
    const std::string path = make_inspect_file(tp_test::temp_dir("inspect"));
    tp_test::RunResult r = tp_test::run(tp_test::cli() + " inspect --no-tensors " + path);
    ASSERT_EQ(r.exit_code, 0) << r.err;
    EXPECT_FALSE(contains(r.out, "v.proj.weight")) << r.out;
    EXPECT_TRUE(contains(r.out, "200 parameters")) << r.out;
    r = tp_test::run(tp_test::cli() + " inspect --no-tensors --json " + path);
    ASSERT_EQ(r.exit_code, 0) << r.err;
    nlohmann::json j = nlohmann::json::parse(r.out);
    EXPECT_FALSE(j.contains("tensors"));
    EXPECT_EQ(j["totals"]["parameters"], 200);
}

TEST(Inspect, BadArgumentsExit2WithOneLine) {
    const std::string path = make_inspect_file(tp_test::temp_dir("inspect"));
    for (const std::string& args : {std::string(""), std::string(" --bogus ") + path, " " + path + " extra",
                                    std::string(" --json")}) {
        tp_test::RunResult r = tp_test::run(tp_test::cli() + " inspect" + args);
        EXPECT_EQ(r.exit_code, 2) << args << ": " << r.err;
        EXPECT_EQ(count_lines(r.err), 1u) << args << ": " << r.err;
        EXPECT_TRUE(contains(r.err, "thinkproprio inspect")) << r.err;
        EXPECT_TRUE(r.out.empty()) << r.out;
    }
    tp_test::RunResult h = tp_test::run(tp_test::cli() + " inspect --help");
    EXPECT_EQ(h.exit_code, 0);
    EXPECT_TRUE(contains(h.out, "--no-tensors")) << h.out;
}

TEST(Inspect, MissingOrCorruptFileExit1NamingIt) {
    const std::string dir = tp_test::temp_dir("inspect");
    const std::string missing = dir + "/nope.gguf";
    tp_test::RunResult r = tp_test::run(tp_test::cli() + " inspect " + missing);
    EXPECT_EQ(r.exit_code, 1) << r.err;
    EXPECT_TRUE(contains(r.err, missing)) << r.err;
    EXPECT_EQ(count_lines(r.err), 1u) << r.err;
    EXPECT_TRUE(r.out.empty());

    const std::string bad = write_bytes(dir, "v2.gguf", header(0, 0, 2).b);
    r = tp_test::run(tp_test::cli() + " inspect --json " + bad);
    EXPECT_EQ(r.exit_code, 1) << r.err;
    EXPECT_TRUE(contains(r.err, bad)) << r.err;
    EXPECT_TRUE(contains(r.err, "version 2")) << r.err;
    EXPECT_TRUE(r.out.empty());
}

// Per-tensor CRC-32C (issue 14): a flipped byte anywhere in any tensor's data, of every tensor type, is found and
// named; the alignment padding is not covered; a file without checksums, or with a malformed key, is an error.
TEST(GGUF, TensorChecksumsCatchAFlippedByteInEveryTensorType) {
    const std::string dir = tp_test::temp_dir("gguf-crc");
    const std::vector<TensorCase> cases = all_tensor_cases();
    GGUFWriter w;
    w.set("general.architecture", GGUFValue::str("thinkproprio"));
    for (const TensorCase& c : cases) w.add_tensor_copy(c.name, c.type, c.dims, c.data.data());
    w.set_tensor_checksums(true);
    const std::string path = dir + "/crc.gguf";
    w.write(path);
    const std::string good = tp_test::read_file(path);
    std::vector<size_t> at(cases.size());
    {
        GGUFReader r(path);
        ASSERT_TRUE(r.has_tensor_checksums());
        EXPECT_TRUE(r.verify_tensor_checksums().empty());
        EXPECT_NO_THROW(r.check_tensor_checksums());
        const GGUFValue& v = r.get(kTensorChecksumKey);
        ASSERT_EQ(v.array.size(), cases.size());
        for (size_t k = 0; k < cases.size(); ++k) {
            EXPECT_EQ(v.array[k].u, crc32c(cases[k].data.data(), cases[k].data.size())) << cases[k].name;
            at[k] = r.data_offset() + r.tensors()[k].offset;
        }
    }
    const std::set<GGMLType> types = [&] {
        std::set<GGMLType> t;
        for (const TensorCase& c : cases) t.insert(c.type);
        return t;
    }();
    EXPECT_EQ(types.size(), 7u) << "every tensor type: f32 f16 bf16 q8_0 q4_0 q4_k q6_k";
    const std::string bad = dir + "/flipped.gguf";
    for (size_t k = 0; k < cases.size(); ++k) {
        const size_t n = cases[k].data.size();
        for (size_t byte : {size_t(0), n / 2, n - 1}) {
            for (uint8_t bit : {uint8_t(0x01), uint8_t(0x80)}) {
                std::string f = good;
                f[at[k] + byte] = static_cast<char>(f[at[k] + byte] ^ bit);
                tp_test::write_file(bad, f);
                GGUFReader r(bad);
                const auto changed = r.verify_tensor_checksums();
                ASSERT_EQ(changed.size(), 1u) << cases[k].name << " byte " << byte;
                EXPECT_EQ(changed[0].tensor, cases[k].name);
                EXPECT_EQ(changed[0].type, cases[k].type);
                EXPECT_EQ(changed[0].nbytes, n);
                try {
                    r.check_tensor_checksums();
                    ADD_FAILURE() << "no error for " << cases[k].name;
                } catch (const tp::Error& e) {
                    EXPECT_EQ(e.kind, tp::ErrorKind::Corrupt);
                    const std::string m = e.what();
                    EXPECT_NE(m.find(bad + ": tensor '" + cases[k].name + "' (" + ggml_type_name(cases[k].type)), std::string::npos) << m;
                    EXPECT_NE(m.find("its bytes changed"), std::string::npos) << m;
                }
            }
        }
    }
    {  // two changed tensors: both listed, the error names the first and counts the rest
        std::string f = good;
        f[at[1]] ^= 1;
        f[at[4] + 3] ^= 1;
        tp_test::write_file(bad, f);
        GGUFReader r(bad);
        const auto changed = r.verify_tensor_checksums();
        ASSERT_EQ(changed.size(), 2u);
        EXPECT_EQ(changed[0].tensor, cases[1].name);
        EXPECT_EQ(changed[1].tensor, cases[4].name);
        tp_test::expect_error([&] { r.check_tensor_checksums(); }, {cases[1].name, "(and 1 more tensors)"});
    }
    {  // the padding after a tensor is not part of its checksum
        GGUFReader g(path);
        const GGUFTensorInfo& t = g.tensor("t.bf16");  // 10 bytes, padded to 32
        ASSERT_LT(t.nbytes % 32, 31u);
        std::string f = good;
        f[at[2] + t.nbytes] ^= 0x55;
        tp_test::write_file(bad, f);
        EXPECT_TRUE(GGUFReader(bad).verify_tensor_checksums().empty());
    }
    // a file without checksums: verifying it is an error that says so
    GGUFWriter plain;
    plain.add_tensor_copy("x", GGMLType::F32, {3, 5}, cases[0].data.data());
    plain.write(dir + "/plain.gguf");
    EXPECT_FALSE(GGUFReader(dir + "/plain.gguf").has_tensor_checksums());
    tp_test::expect_error([&] { GGUFReader(dir + "/plain.gguf").verify_tensor_checksums(); },
                          {dir + "/plain.gguf", "no per-tensor checksums", kTensorChecksumKey});
    // the key cannot be set by hand (a stale copy would be written), and a malformed one is corrupt
    tp_test::expect_error([&] { plain.set(kTensorChecksumKey, GGUFValue::u32(1)); }, {"computed by write()"});
    // a malformed key: written under a name of the same length, then renamed in the file's bytes
    std::string stand_in = kTensorChecksumKey;
    stand_in.back() = 'X';
    for (const GGUFValue& v : {GGUFValue::u32(1), GGUFValue::arr_i32({1}), GGUFValue::arr(GGUFType::UINT32, {})}) {
        GGUFWriter odd;
        odd.set(stand_in, v);
        odd.add_tensor_copy("x", GGMLType::F32, {3, 5}, cases[0].data.data());
        odd.write(dir + "/odd.gguf");
        std::string f = tp_test::read_file(dir + "/odd.gguf");
        const size_t k = f.find(stand_in);
        ASSERT_NE(k, std::string::npos);
        f.replace(k, stand_in.size(), kTensorChecksumKey);
        tp_test::write_file(dir + "/odd.gguf", f);
        try {
            GGUFReader(dir + "/odd.gguf").verify_tensor_checksums();
            ADD_FAILURE() << "malformed checksums accepted";
        } catch (const tp::Error& e) {
            EXPECT_EQ(e.kind, tp::ErrorKind::Corrupt);
            EXPECT_NE(std::string(e.what()).find("expected an array of 1 uint32 (one per tensor)"), std::string::npos)
                << e.what();
        }
    }
}
