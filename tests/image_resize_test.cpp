// Our antialiased resize against torchvision's Resize(antialias=True), from goldens made by
// tests/reference/make_golden.py with Debian's torchvision.
#include <cmath>
#include <cstdio>
#include <fstream>

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include "formats/npy.h"
#include "runtime/image.h"
#include "tests/test_util.h"

namespace {

std::string golden_dir() { return tp_test::source_dir() + "/tests/data/golden/resize/"; }

// The README's claims (section "run details"): at most 1 grey level on the uint8 output (from .5 rounding ties) and
// 4.6e-5 on the unrounded float output (0..255 scale), against torchvision 0.14's Resize(antialias=True).
constexpr int kReadmeMaxU8 = 1;
constexpr double kReadmeMaxF32 = 4.6e-5;

TEST(ImageResize, MatchesTorchvisionAntialias) {
    std::ifstream f(golden_dir() + "meta.json");
    ASSERT_TRUE(f.good()) << "missing " << golden_dir() << "meta.json";
    nlohmann::json meta = nlohmann::json::parse(f);
    ASSERT_GE(meta["cases"].size(), 4u);
    int max_u8_overall = 0;
    double max_f32_overall = 0;
    int n_f32 = 0;
    for (const auto& c : meta["cases"]) {
        const std::string name = c["name"];
        tp::NpyArray in = tp::read_npy(golden_dir() + name + ".input.npy");
        tp::NpyArray want = tp::read_npy(golden_dir() + name + ".u8.npy");
        ASSERT_EQ(in.descr, "|u1");
        const int h = static_cast<int>(in.shape[0]), w = static_cast<int>(in.shape[1]);
        const int oh = c["output_hw"][0], ow = c["output_hw"][1];
        tp::RgbImage got = tp::resize_antialias(in.bytes.data(), w, h, ow, oh);
        ASSERT_EQ(got.rgb.size(), want.bytes.size()) << name;
        int max_diff = 0;
        for (size_t i = 0; i < got.rgb.size(); ++i) max_diff = std::max(max_diff, std::abs(int(got.rgb[i]) - int(want.bytes[i])));
        EXPECT_LE(max_diff, kReadmeMaxU8) << name;
        max_u8_overall = std::max(max_u8_overall, max_diff);
        if (c.value("has_f32", false)) {
            std::vector<int64_t> shape;
            std::vector<float> want_f = tp::read_npy_f32(golden_dir() + name + ".f32.npy", &shape);
            std::vector<float> got_f = tp::resize_antialias_f32(in.bytes.data(), w, h, ow, oh);
            ASSERT_EQ(got_f.size(), want_f.size());
            const double md = tp_test::max_abs_diff(got_f, want_f);  // NaN if any value is not finite
            EXPECT_TRUE(tp_test::within(md, kReadmeMaxF32)) << name << ": " << md;  // 0..255 scale
            max_f32_overall = tp_test::max_nan(max_f32_overall, md);
            ++n_f32;
        }
    }
    EXPECT_GE(n_f32, 4) << "float goldens checked";
    std::printf("max |ours - torchvision|: uint8 %d, float (0..255 scale) %.3g\n", max_u8_overall, max_f32_overall);
}

}  // namespace
