// safetensors: the fixture tests/data/torch/tiny.safetensors is written by hand (struct + json) by
// tests/reference/make_torch_fixtures.py; the error cases are built here byte by byte.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>

#include "base/error.h"
#include "formats/checkpoint.h"
#include "tests/test_expect.h"
#include "tests/test_util.h"

namespace {

std::string fixture(const std::string& name) { return tp_test::source_dir() + "/tests/data/torch/" + name; }

std::vector<float> f32(const tp::SourceTensor& t) {
    std::vector<float> v(static_cast<size_t>(t.numel()));
    t.to_f32(v.data());
    return v;
}

using tp_test::expect_error;

// A safetensors file from a header string and a data blob.
std::string make_file(const std::string& header, const std::string& data, int64_t len_override = -1) {
    std::string out(8, '\0');
    uint64_t n = len_override >= 0 ? static_cast<uint64_t>(len_override) : header.size();
    for (int i = 0; i < 8; ++i) out[i] = static_cast<char>(n >> (8 * i));
    return out + header + data;
}

TEST(Safetensors, ReadsHandWrittenFixture) {
    auto ck = tp::open_checkpoint(fixture("tiny.safetensors"));
    EXPECT_EQ(ck->format, "safetensors");
    std::vector<std::string> names;
    for (const auto& t : ck->tensors) names.push_back(t.name);
    EXPECT_EQ(names, (std::vector<std::string>{"a", "d", "b", "c", "e"}));  // data order, not header order
    const auto* a = ck->find("a");
    EXPECT_EQ(a->dtype, tp::DType::F32);
    EXPECT_EQ(a->shape, (std::vector<int64_t>{2, 2}));
    EXPECT_EQ(a->strides, (std::vector<int64_t>{2, 1}));
    EXPECT_EQ(f32(*a), (std::vector<float>{1, 2, 3, 4}));
    EXPECT_EQ(f32(*ck->find("b")), (std::vector<float>{1.0f, -2.0f, 0.5f}));
    EXPECT_EQ(ck->find("c")->dtype, tp::DType::BF16);
    EXPECT_EQ(f32(*ck->find("c")), (std::vector<float>{1.5f, -4.0f}));
    const auto* d = ck->find("d");
    EXPECT_EQ(d->dtype, tp::DType::I64);
    int64_t dv[2];
    std::memcpy(dv, d->data, 16);
    EXPECT_EQ(dv[0], 7);
    EXPECT_EQ(dv[1], -9);
    EXPECT_THROW(f32(*d), tp::Error);
    const auto* e = ck->find("e");
    EXPECT_EQ(e->dtype, tp::DType::U8);
    EXPECT_EQ(std::vector<uint8_t>(e->data, e->data + 3), (std::vector<uint8_t>{0, 1, 255}));
    EXPECT_EQ(ck->metadata["format"], "pt");
    ASSERT_TRUE(ck->config.has_value());
    EXPECT_EQ(*ck->config, nlohmann::json::parse(R"({"dit_dim": 64, "name": "tiny"})"));
}

TEST(Safetensors, WriteThenReadRoundTrip) {
    const std::string dir = tp_test::temp_dir("st-rt");
    const std::string p = dir + "/rt.safetensors";
    std::vector<uint16_t> h = {0x3c00, 0x0001, 0x7c00};  // 1, 2^-24, inf
    std::vector<float> w = {1.5f, -2.25f, 3.0f, 0.0f, 5.0f, -6.0f};
    std::vector<double> dd = {0.1, -0.2};
    std::vector<uint8_t> b = {1, 0, 1};
    nlohmann::json cfg = {{"dit_dim", 64}, {"name", "tiny"}};
    tp::write_safetensors(p,
                          {{"h", tp::DType::F16, {3}, h.data()},
                           {"w", tp::DType::F32, {2, 3}, w.data()},
                           {"flags", tp::DType::BOOL, {3}, b.data()},
                           {"dd", tp::DType::F64, {2}, dd.data()},
                           {"scalar", tp::DType::F32, {}, w.data()}},
                          {{"config", cfg.dump()}, {"note", "hello"}});
    auto ck = tp::open_checkpoint(p);
    // Larger elements first (as the reference orders by dtype), stable otherwise.
    std::vector<std::string> names;
    for (const auto& t : ck->tensors) names.push_back(t.name);
    EXPECT_EQ(names, (std::vector<std::string>{"dd", "w", "scalar", "h", "flags"}));
    EXPECT_EQ(f32(*ck->find("w")), w);
    EXPECT_EQ(f32(*ck->find("h")), (std::vector<float>{1.0f, std::ldexp(1.0f, -24), std::numeric_limits<float>::infinity()}));
    EXPECT_EQ(f32(*ck->find("dd")), (std::vector<float>{0.1f, -0.2f}));
    EXPECT_EQ(f32(*ck->find("scalar")), (std::vector<float>{1.5f}));
    EXPECT_EQ(std::vector<uint8_t>(ck->find("flags")->data, ck->find("flags")->data + 3), b);
    EXPECT_EQ(*ck->config, cfg);
    EXPECT_EQ(ck->metadata["note"], "hello");

    // Layout the reference reader insists on: header padded to 8 with spaces, offsets contiguous from 0 to the end,
    // every tensor aligned to its element size.
    const std::string bytes = tp_test::read_file(p);
    uint64_t n = 0;
    for (int i = 7; i >= 0; --i) n = (n << 8) | static_cast<uint8_t>(bytes[i]);
    EXPECT_EQ(n % 8, 0u);
    const std::string header = bytes.substr(8, n);
    EXPECT_EQ(header.find_first_not_of(' ', header.rfind('}') + 1), std::string::npos);
    auto j = nlohmann::json::parse(header);
    std::vector<std::pair<uint64_t, uint64_t>> spans;
    for (auto it = j.begin(); it != j.end(); ++it)
        if (it.key() != "__metadata__") spans.push_back({it.value()["data_offsets"][0], it.value()["data_offsets"][1]});
    std::sort(spans.begin(), spans.end());
    uint64_t pos = 0;
    for (auto& s : spans) {
        EXPECT_EQ(s.first, pos);
        pos = s.second;
    }
    EXPECT_EQ(pos, bytes.size() - 8 - n);
    for (const auto& t : ck->tensors)
        EXPECT_EQ((reinterpret_cast<uintptr_t>(t.data) - reinterpret_cast<uintptr_t>(ck->files[0]->data())) % tp::dtype_size(t.dtype), 0u);

    expect_error([&] { tp::write_safetensors(p, {{"x", tp::DType::F32, {1}, w.data()}, {"x", tp::DType::F32, {1}, w.data()}}, {}); },
                 {"duplicate tensor name x"});
    expect_error([&] { tp::write_safetensors(p, {}, {{"k", 3}}); }, {"'k'", "not a string"});
}

TEST(Safetensors, MalformedFilesAreErrorsNamingFileAndTensor) {
    const std::string dir = tp_test::temp_dir("st-bad");
    int counter = 0;
    auto check = [&](const std::string& contents, std::vector<std::string> needles) {
        const std::string p = dir + "/bad" + std::to_string(counter++) + ".safetensors";
        tp_test::write_file(p, contents);
        needles.insert(needles.begin(), p);
        expect_error([&] { tp::open_safetensors(p); }, needles);
    };
    const std::string four_floats(16, '\0');
    check("abc", {"too small"});
    check(make_file("{}", "", 1000), {"exceeds the file size"});
    check(make_file("{}", "", int64_t(1) << 40), {"exceeds the limit"});
    check(make_file("{\"a\": {\"dtype\": \"F32\", ", ""), {"not valid JSON"});
    check(make_file("[1, 2]", ""), {"not a JSON object"});
    check(make_file(R"({"t1": {"dtype": "F8_E4M3", "shape": [4], "data_offsets": [0, 4]}})", "abcd"),
          {"tensor t1", "unsupported dtype 'F8_E4M3'"});
    check(make_file(R"({"t2": {"dtype": "F32", "shape": [3], "data_offsets": [0, 16]}})", four_floats),
          {"tensor t2", "needs 12 bytes", "span 16"});
    check(make_file(R"({"t3": {"dtype": "F32", "shape": [4], "data_offsets": [8, 24]}})", four_floats),
          {"tensor t3", "outside the data region"});
    check(make_file(R"({"t4": {"dtype": "F32", "shape": [0], "data_offsets": [16, 8]}})", four_floats),
          {"tensor t4", "reversed"});
    check(make_file(R"({"t5": {"dtype": "F32", "shape": [-1, 4], "data_offsets": [0, 16]}})", four_floats),
          {"tensor t5", "negative"});
    check(make_file(R"({"t6": {"dtype": "F32", "data_offsets": [0, 16]}})", four_floats), {"tensor t6", "shape"});
    check(make_file(R"({"t7": {"dtype": "F32", "shape": [4], "data_offsets": [0]}})", four_floats),
          {"tensor t7", "data_offsets"});
    check(make_file(R"({"t8": {"dtype": "F32", "shape": [4611686018427387904, 4], "data_offsets": [0, 16]}})", four_floats),
          {"tensor t8", "too large"});
    check(make_file(R"({"__metadata__": {"n": 3}})", ""), {"__metadata__ key 'n'", "not a string"});
    check(make_file(R"({"__metadata__": {"config": "{not json"}})", ""), {"__metadata__ key 'config'", "not valid JSON"});
    check(make_file(R"({"__metadata__": {"config": "[1]"}})", ""), {"'config'", "not a JSON object"});

    // Regions must tile the data region: no overlap (two tensors sharing bytes), no unused bytes between or after.
    const std::string eight_floats(32, '\0');
    check(make_file(R"({"a": {"dtype": "F32", "shape": [4], "data_offsets": [0, 16]},
                        "b": {"dtype": "F32", "shape": [4], "data_offsets": [8, 24]},
                        "c": {"dtype": "F32", "shape": [2], "data_offsets": [24, 32]}})", eight_floats),
          {"tensor b", "[8, 24]", "overlap tensor a"});
    check(make_file(R"({"a": {"dtype": "F32", "shape": [4], "data_offsets": [0, 16]},
                        "same": {"dtype": "F32", "shape": [4], "data_offsets": [0, 16]}})", four_floats),
          {"overlap tensor"});
    check(make_file(R"({"a": {"dtype": "F32", "shape": [2], "data_offsets": [0, 8]},
                        "b": {"dtype": "F32", "shape": [4], "data_offsets": [16, 32]}})", eight_floats),
          {"tensor b", "leave bytes [8, 16)", "after tensor a"});
    check(make_file(R"({"b": {"dtype": "F32", "shape": [2], "data_offsets": [8, 16]}})", four_floats),
          {"tensor b", "leave bytes [0, 8)"});
    check(make_file(R"({"a": {"dtype": "F32", "shape": [2], "data_offsets": [0, 8]}})", four_floats),
          {"data region has 16 bytes", "cover only 8", "the last is a"});
    check(make_file("{}", four_floats), {"data region has 16 bytes", "cover only 0"});
    {  // exact tiling, in any header order, with an empty tensor between two others, is accepted
        const std::string p = dir + "/tiled.safetensors";
        tp_test::write_file(p, make_file(R"({"z": {"dtype": "F32", "shape": [2], "data_offsets": [8, 16]},
                                            "e": {"dtype": "F32", "shape": [0], "data_offsets": [8, 8]},
                                            "a": {"dtype": "F32", "shape": [2], "data_offsets": [0, 8]}})",
                                         four_floats));
        auto ck = tp::open_safetensors(p);
        ASSERT_EQ(ck->tensors.size(), 3u);
        EXPECT_EQ(ck->tensors[0].name, "a");
        EXPECT_EQ(ck->tensors[1].name, "e");
        EXPECT_EQ(ck->tensors[2].name, "z");
    }

    // Every truncation of a valid file is an error, never a crash or a silent partial read.
    const std::string good = tp_test::read_file(fixture("tiny.safetensors"));
    const std::string p = dir + "/cut.safetensors";
    for (size_t cut = 0; cut < good.size(); ++cut) {
        tp_test::write_file(p, good.substr(0, cut));
        EXPECT_THROW(tp::open_safetensors(p), tp::Error) << "cut at " << cut;
    }
    // open_checkpoint dispatches on the first bytes: a pre-1.6 torch.save file gets a clear message.
    expect_error([&] { tp::open_checkpoint(fixture("legacy.pt")); }, {"legacy.pt", "legacy"});
}

TEST(Dtypes, NamesSizesAndHalfConversions) {
    tp::DType t;
    for (auto d : {tp::DType::F32, tp::DType::F16, tp::DType::BF16, tp::DType::F64, tp::DType::I64, tp::DType::I32,
                   tp::DType::I16, tp::DType::I8, tp::DType::U8, tp::DType::BOOL}) {
        ASSERT_TRUE(tp::parse_dtype_name(tp::dtype_name(d), &t));
        EXPECT_EQ(t, d);
    }
    EXPECT_FALSE(tp::parse_dtype_name("f32", &t));
    EXPECT_EQ(tp::dtype_size(tp::DType::BF16), 2u);
    EXPECT_EQ(tp::dtype_size(tp::DType::I64), 8u);
    // Every f16 bit pattern against the definition.
    for (uint32_t h = 0; h < 65536; ++h) {
        const int sign = (h >> 15) ? -1 : 1;
        const int e = (h >> 10) & 31;
        const int m = h & 1023;
        const float got = tp::f16_to_f32(static_cast<uint16_t>(h));
        if (e == 31) {
            if (m == 0) EXPECT_EQ(got, sign * std::numeric_limits<float>::infinity());
            else EXPECT_TRUE(std::isnan(got)) << h;
        } else {
            const double want = sign * (e == 0 ? std::ldexp(double(m), -24) : std::ldexp(double(1024 + m), e - 25));
            ASSERT_EQ(got, static_cast<float>(want)) << "h=" << h;
            EXPECT_EQ(std::signbit(got), sign < 0);
        }
    }
    EXPECT_EQ(tp::bf16_to_f32(0x3f80), 1.0f);
    EXPECT_EQ(tp::bf16_to_f32(0xc040), -3.0f);
}

TEST(SourceTensor, StridedGatherInHalfPrecision) {
    // A (2, 3) f16 storage [0 1 2; 3 4 5] viewed transposed: shape (3, 2), strides (1, 3).
    std::vector<uint16_t> st = {0x0000, 0x3c00, 0x4000, 0x4200, 0x4400, 0x4500};
    tp::SourceTensor t;
    t.name = "tr";
    t.dtype = tp::DType::F16;
    t.shape = {3, 2};
    t.strides = {1, 3};
    t.data = reinterpret_cast<const uint8_t*>(st.data());
    t.storage_bytes = st.size() * 2;
    EXPECT_FALSE(t.is_contiguous());
    EXPECT_EQ(f32(t), (std::vector<float>{0, 3, 1, 4, 2, 5}));
    // Broadcast (stride 0) rows.
    t.shape = {2, 3};
    t.strides = {0, 1};
    EXPECT_EQ(f32(t), (std::vector<float>{0, 1, 2, 0, 1, 2}));
    // A view that would read past its storage is refused.
    t.strides = {3, 2};
    expect_error([&] { f32(t); }, {"tensor tr", "past its storage"});
    // Size-1 dims do not break contiguity.
    t.shape = {1, 6};
    t.strides = {99, 1};
    EXPECT_TRUE(t.is_contiguous());
}

}  // namespace
