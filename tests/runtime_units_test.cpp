// Unit tests of the small runtime pieces that have exact, hand-checkable answers.
#include <cmath>
#include <limits>

#include <gtest/gtest.h>

#include "base/error.h"
#include "runtime/image.h"
#include "runtime/proprio.h"
#include "runtime/samplers/sampler.h"
#include "tests/test_util.h"

namespace {

TEST(Proprio, BinsFollowTheWrittenFormula) {
    tp::ModelConfig c = tp::ModelConfig::tiny();
    c.d_q = 4;
    c.proprio_mean = {0.0, 1.0, 0.0, 0.0};
    c.proprio_std = {1.0, 2.0, 1.0, 1.0};
    std::vector<int> bins;
    // q0 = 0 -> n = 0 -> floor(3/6 * 255) = 127; q1 = 1 -> n = 0 -> 127; q2 = 10 -> clipped to 3 -> 255; q3 = -5 -> 0
    std::vector<int32_t> ids;
    tp::proprio_token_ids(c, {0.0, 1.0, 10.0, -5.0}, ids, &bins);
    EXPECT_EQ(bins, (std::vector<int>{127, 127, 255, 0}));
    EXPECT_EQ(ids, (std::vector<int32_t>{51289 - 1 - 127, 51289 - 1 - 127, 51289 - 1 - 255, 51289 - 1}));
    // exactly representable edge: n = -3 + 6 * 2 / 255 * ... use q = 3 (top) and q = -3 (bottom), both inclusive
    tp::proprio_token_ids(c, {3.0, 1.0 + 2.0 * -3.0, 0.0, 0.0}, ids, &bins);
    EXPECT_EQ(bins[0], 255);
    EXPECT_EQ(bins[1], 0);
}

TEST(Proprio, RejectsNonFiniteAndWrongLength) {
    tp::ModelConfig c = tp::ModelConfig::tiny();
    std::vector<int32_t> ids;
    std::vector<double> q(c.d_q, 0.0);
    q[3] = std::numeric_limits<double>::quiet_NaN();
    try {
        tp::proprio_token_ids(c, q, ids, nullptr);
        FAIL() << "NaN accepted";
    } catch (const tp::Error& e) {
        EXPECT_NE(std::string(e.what()).find("index 3"), std::string::npos) << e.what();
    }
    q[3] = std::numeric_limits<double>::infinity();
    EXPECT_THROW(tp::proprio_token_ids(c, q, ids, nullptr), tp::Error);
    try {
        tp::proprio_token_ids(c, std::vector<double>(c.d_q - 1, 0.0), ids, nullptr);
        FAIL() << "wrong length accepted";
    } catch (const tp::Error& e) {
        EXPECT_NE(std::string(e.what()).find("expected 15"), std::string::npos) << e.what();
    }
}

TEST(Sampler, NoiseIsDeterministicAndStandardNormal) {
    std::vector<float> a(20000), b(20000), c(20000);
    tp::gaussian_noise(42, a.data(), 20000);
    tp::gaussian_noise(42, b.data(), 20000);
    tp::gaussian_noise(43, c.data(), 20000);
    EXPECT_EQ(a, b);
    EXPECT_NE(a, c);
    double mean = 0, var = 0;
    for (float v : a) mean += v;
    mean /= a.size();
    for (float v : a) var += (v - mean) * (v - mean);
    var /= a.size();
    EXPECT_NEAR(mean, 0.0, 0.03);
    EXPECT_NEAR(var, 1.0, 0.03);
}

TEST(Image, ResizeToSameSizeIsIdentityAndConstantStaysConstant) {
    std::vector<uint8_t> img(32 * 32 * 3);
    for (size_t i = 0; i < img.size(); ++i) img[i] = static_cast<uint8_t>((i * 37) % 251);
    auto same = tp::resize_antialias(img.data(), 32, 32, 32, 32);
    EXPECT_EQ(same.rgb, img);
    std::vector<uint8_t> flat(50 * 50 * 3, 200);
    for (int out : {17, 50, 112, 224}) {
        auto r = tp::resize_antialias(flat.data(), 50, 50, out, out);
        for (uint8_t v : r.rgb) ASSERT_EQ(v, 200) << "size " << out;
    }
}

TEST(Image, NonSquareImageIsRejectedWithItsSize) {
    std::vector<uint8_t> img(30 * 20 * 3, 0);
    std::vector<float> chw;
    try {
        tp::prepare_image(img.data(), 30, 20, 224, "static image", chw);
        FAIL() << "non-square accepted";
    } catch (const tp::Error& e) {
        std::string m = e.what();
        EXPECT_NE(m.find("static image"), std::string::npos) << m;
        EXPECT_NE(m.find("30x20"), std::string::npos) << m;
    }
}

TEST(Image, ClipNormalisation) {
    std::vector<uint8_t> img(4 * 4 * 3);
    for (int i = 0; i < 16; ++i) {
        img[i * 3] = 255;
        img[i * 3 + 1] = 0;
        img[i * 3 + 2] = 128;
    }
    std::vector<float> chw;
    tp::prepare_image(img.data(), 4, 4, 4, "x", chw);
    EXPECT_NEAR(chw[0], (1.0 - 0.48145466) / 0.26862954, 1e-5);
    EXPECT_NEAR(chw[16], (0.0 - 0.4578275) / 0.26130258, 1e-5);
    EXPECT_NEAR(chw[32], (128 / 255.0 - 0.40821073) / 0.27577711, 1e-5);
}

}  // namespace

#include "runtime/ops.h"

namespace {

TEST(Ops, GeluMatchesTheExactFormula) {
    std::vector<float> x;
    for (int i = -40000; i <= 40000; ++i) x.push_back(i * 2.5e-4f);  // [-10, 10]
    x.push_back(1e30f);
    x.push_back(-1e30f);
    std::vector<float> y = x;
    tp::gelu_erf(y.data(), static_cast<int64_t>(y.size()));
    double worst = 0;
    for (size_t i = 0; i < x.size(); ++i) {
        const double exact = 0.5 * x[i] * (1.0 + std::erf(x[i] / std::sqrt(2.0)));
        const double err = std::fabs(y[i] - exact) / (1.0 + std::fabs(exact));
        worst = tp_test::max_nan(worst, err);
    }
    // Eigen's erf is within 4.2e-7 of the exact erf; GELU scales that by |x| / 2 (measured worst: 1.1e-6)
    EXPECT_LT(worst, 2e-6);
}

TEST(Ops, SoftmaxAndNorms) {
    std::vector<float> s = {1.0f, 2.0f, 3.0f};
    tp::softmax_row(s.data(), 3);
    const double z = std::exp(1.0) + std::exp(2.0) + std::exp(3.0);
    EXPECT_NEAR(s[2], std::exp(3.0) / z, 1e-7);
    std::vector<float> v = {1.0f, 2.0f, 3.0f, 6.0f}, out(4);
    tp::layer_norm_to(v.data(), out.data(), 1, 4, nullptr, nullptr, 0.0);
    EXPECT_NEAR(out[0], (1.0 - 3.0) / std::sqrt(3.5), 1e-6);
    tp::rms_norm_to(v.data(), out.data(), 1, 4, nullptr, 0.0);
    EXPECT_NEAR(out[3], 6.0 / std::sqrt(12.5), 1e-6);
}

}  // namespace
