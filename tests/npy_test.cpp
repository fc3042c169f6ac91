// .npy: fixtures in tests/data/torch/*.npy are written by numpy (tests/reference/make_torch_fixtures.py).
#include <gtest/gtest.h>

#include <cmath>
#include <cstring>
#include <limits>

#include "base/error.h"
#include "formats/npy.h"
#include "tests/test_expect.h"
#include "tests/test_util.h"

namespace {

std::string fixture(const std::string& name) { return tp_test::source_dir() + "/tests/data/torch/" + name; }

template <typename T>
std::vector<T> values(const tp::NpyArray& a) {
    EXPECT_EQ(a.bytes.size(), static_cast<size_t>(a.numel()) * sizeof(T));
    std::vector<T> v(a.bytes.size() / sizeof(T));
    if (!v.empty()) std::memcpy(v.data(), a.bytes.data(), a.bytes.size());
    return v;
}

using tp_test::expect_error;

TEST(Npy, ReadsNumpyWrittenFiles) {
    auto a = tp::read_npy(fixture("f4.npy"));
    EXPECT_EQ(a.descr, "<f4");
    EXPECT_EQ(a.shape, (std::vector<int64_t>{2, 3}));
    EXPECT_EQ(values<float>(a), (std::vector<float>{-0.5f, -0.25f, 0.0f, 0.25f, 0.5f, 0.75f}));

    a = tp::read_npy(fixture("f8.npy"));
    EXPECT_EQ(a.descr, "<f8");
    EXPECT_EQ(values<double>(a), (std::vector<double>{1.0 / 3.0, -2.0, 1e300, 0.1}));
    std::vector<int64_t> shape;
    auto f = tp::read_npy_f32(fixture("f8.npy"), &shape);
    EXPECT_EQ(shape, (std::vector<int64_t>{4}));
    EXPECT_EQ(f[0], static_cast<float>(1.0 / 3.0));
    EXPECT_EQ(f[2], std::numeric_limits<float>::infinity());
    EXPECT_EQ(f[3], 0.1f);

    a = tp::read_npy(fixture("i8.npy"));
    EXPECT_EQ(a.shape, (std::vector<int64_t>{2, 2}));
    EXPECT_EQ(values<int64_t>(a), (std::vector<int64_t>{-1, int64_t(1) << 40, 3, -4}));
    a = tp::read_npy(fixture("i4.npy"));
    EXPECT_EQ(a.descr, "<i4");
    EXPECT_EQ(values<int32_t>(a), (std::vector<int32_t>{-5, 0, 70000}));
    a = tp::read_npy(fixture("u1.npy"));
    EXPECT_EQ(a.descr, "|u1");
    EXPECT_EQ(values<uint8_t>(a), (std::vector<uint8_t>{0, 1, 2, 254, 255}));
    a = tp::read_npy(fixture("scalar.npy"));
    EXPECT_TRUE(a.shape.empty());
    EXPECT_EQ(a.numel(), 1);
    EXPECT_EQ(values<float>(a), std::vector<float>{2.5f});
    EXPECT_EQ(tp::read_npy_f32(fixture("v2.npy")), (std::vector<float>{1.5f, -1.5f, 3.0f}));  // format 2.0

    expect_error([] { tp::read_npy(fixture("fortran.npy")); }, {"fortran.npy", "fortran_order"});
    expect_error([] { tp::read_npy(fixture("bigendian.npy")); }, {"bigendian.npy", "big-endian"});
    expect_error([] { tp::read_npy_f32(fixture("i8.npy")); }, {"i8.npy", "not a float array"});
}

TEST(Npy, WriteReadRoundTripAndNumpyReadsOurFiles) {
    const std::string dir = tp_test::temp_dir("npy");
    std::vector<float> f = {1.5f, -2.0f, 3.25f, 0.0f, -0.0f, 1e-38f};
    std::vector<double> d = {0.1, -1e300};
    std::vector<int64_t> i = {-3, int64_t(1) << 60, 7};
    std::vector<uint8_t> u = {9, 200};
    tp::write_npy_f32(dir + "/f.npy", {2, 3}, f.data());
    tp::write_npy_f64(dir + "/d.npy", {2}, d.data());
    tp::write_npy_i64(dir + "/i.npy", {3, 1}, i.data());
    tp::write_npy(dir + "/u.npy", "|u1", {2}, u.data());
    tp::write_npy_f32(dir + "/s.npy", {}, f.data());
    tp::write_npy_f32(dir + "/e.npy", {0, 5}, nullptr);

    std::vector<int64_t> shape;
    EXPECT_EQ(tp::read_npy_f32(dir + "/f.npy", &shape), f);
    EXPECT_EQ(shape, (std::vector<int64_t>{2, 3}));
    EXPECT_EQ(values<double>(tp::read_npy(dir + "/d.npy")), d);
    auto ia = tp::read_npy(dir + "/i.npy");
    EXPECT_EQ(ia.shape, (std::vector<int64_t>{3, 1}));
    EXPECT_EQ(values<int64_t>(ia), i);
    EXPECT_EQ(values<uint8_t>(tp::read_npy(dir + "/u.npy")), u);
    EXPECT_EQ(tp::read_npy(dir + "/s.npy").shape, std::vector<int64_t>{});
    EXPECT_EQ(tp::read_npy(dir + "/e.npy").numel(), 0);
    // numpy's alignment: the data starts at a multiple of 64, the header ends in '\n'.
    const std::string bytes = tp_test::read_file(dir + "/f.npy");
    EXPECT_EQ((bytes.size() - f.size() * 4) % 64, 0u);
    EXPECT_EQ(bytes[bytes.size() - f.size() * 4 - 1], '\n');

    expect_error([&] { tp::write_npy(dir + "/x.npy", "<f2", {1}, f.data()); }, {"x.npy", "'<f2'"});

    // numpy.save writes exactly these bytes (tests/data/npy/numpy_*.npy, made by tests/reference/make_npy_fixtures.py
    // with numpy 1.24), so numpy reads our files as its own.
    for (const char* name : {"f", "d", "i", "u", "s", "e"}) {
        const std::string want = tp_test::source_dir() + "/tests/data/npy/numpy_" + name + ".npy";
        ASSERT_TRUE(tp_test::file_exists(want)) << want;
        EXPECT_EQ(tp_test::read_file(dir + "/" + name + ".npy"), tp_test::read_file(want)) << name << ".npy";
    }
}

TEST(Npy, MalformedFilesAreErrors) {
    const std::string dir = tp_test::temp_dir("npy-bad");
    const std::string good = tp_test::read_file(fixture("f4.npy"));
    const std::string p = dir + "/bad.npy";
    for (size_t cut = 0; cut < good.size(); ++cut) {
        tp_test::write_file(p, good.substr(0, cut));
        EXPECT_THROW(tp::read_npy(p), tp::Error) << "cut at " << cut;
    }
    tp_test::write_file(p, good + "xx");
    expect_error([&] { tp::read_npy(p); }, {p, "needs 24 data bytes", "has 26"});
    std::string b = good;
    b[1] = 'X';
    tp_test::write_file(p, b);
    expect_error([&] { tp::read_npy(p); }, {p, "bad magic"});
    auto with_header = [&](const std::string& dict) {
        std::string h = "\x93NUMPY\x01";
        h.push_back('\0');
        h.push_back(static_cast<char>(dict.size()));
        h.push_back('\0');
        return h + dict;
    };
    tp_test::write_file(p, with_header("{'descr': '<f4', 'fortran_order': False, 'shape': (2, x), }\n"));
    expect_error([&] { tp::read_npy(p); }, {p, "bad .npy header"});
    tp_test::write_file(p, with_header("{'descr': '<c8', 'fortran_order': False, 'shape': (), }\n") + "12345678");
    expect_error([&] { tp::read_npy(p); }, {p, "unsupported dtype '<c8'"});
    tp_test::write_file(p, with_header("{'descr': [('a', '<f4')], 'fortran_order': False, 'shape': (), }\n"));
    expect_error([&] { tp::read_npy(p); }, {p, "structured"});
    tp_test::write_file(p, with_header("{'descr': '<f4', 'shape': (1,), }\n") + "abcd");
    expect_error([&] { tp::read_npy(p); }, {p, "lacks"});
}

}  // namespace
