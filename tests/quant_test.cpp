// ggml type table, fp16 / bf16 conversions and the reference q8_0 / q4_0 quantizers (formats/quant.cpp).
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>
#include <random>
#include <vector>

#include "base/error.h"
#include "formats/ggml_types.h"

using namespace tp;

namespace {

uint32_t bits(float f) {
    uint32_t u;
    std::memcpy(&u, &f, 4);
    return u;
}
float from_bits(uint32_t u) {
    float f;
    std::memcpy(&f, &u, 4);
    return f;
}

// Independent fp16 reference: the nearest of all finite halves (ties to the even bit pattern), with values at or
// above 65520 (halfway to the next power of two) going to infinity, as IEEE round-to-nearest-even does.
struct HalfTable {
    std::vector<double> pos;  // value of half bit pattern h, h = 0 .. 0x7BFF
    HalfTable() {
        for (uint32_t h = 0; h <= 0x7BFF; h++) {
            const uint32_t e = h >> 10, m = h & 0x3FF;
            pos.push_back(e == 0 ? std::ldexp(static_cast<double>(m), -24)
                                 : std::ldexp(1.0 + m / 1024.0, static_cast<int>(e) - 15));
        }
    }
    uint16_t nearest(float f) const {
        const uint16_t sign = std::signbit(f) ? 0x8000 : 0;
        const double a = std::fabs(static_cast<double>(f));
        if (a >= 65520.0) return sign | 0x7C00;
        auto it = std::upper_bound(pos.begin(), pos.end(), a);  // first value > a
        const size_t hi = static_cast<size_t>(it - pos.begin());
        const size_t lo = hi - 1;  // pos[0] = 0 <= a
        if (hi == pos.size()) return sign | static_cast<uint16_t>(lo);
        const double dlo = a - pos[lo], dhi = pos[hi] - a;
        size_t pick = dlo < dhi ? lo : dhi < dlo ? hi : ((lo & 1) == 0 ? lo : hi);
        return sign | static_cast<uint16_t>(pick);
    }
};

}  // namespace

TEST(GGMLTypes, TableMatchesGgml) {
    struct Row {
        uint32_t id;
        const char* name;
        int block;
        size_t size;
        bool impl;
    } rows[] = {{0, "f32", 1, 4, true},     {1, "f16", 1, 2, true},      {2, "q4_0", 32, 18, true},
                {8, "q8_0", 32, 34, true},  {12, "q4_K", 256, 144, false}, {14, "q6_K", 256, 210, false},
                {30, "bf16", 1, 2, true}};
    for (const Row& r : rows) {
        const GGMLTypeInfo* info = ggml_type_info(r.id);
        ASSERT_NE(info, nullptr) << r.id;
        EXPECT_STREQ(info->name, r.name);
        EXPECT_EQ(info->block_size, r.block) << r.name;
        EXPECT_EQ(info->type_size, r.size) << r.name;
        EXPECT_EQ(info->implemented, r.impl) << r.name;
        EXPECT_STREQ(ggml_type_name(static_cast<GGMLType>(r.id)), r.name);
    }
    for (uint32_t unknown : {3u, 6u, 7u, 9u, 10u, 11u, 13u, 15u, 16u, 29u, 31u, 1000u, 0xFFFFFFFFu})
        EXPECT_EQ(ggml_type_info(unknown), nullptr) << unknown;
}

TEST(GGMLTypes, FromName) {
    EXPECT_EQ(ggml_type_from_name("f32"), GGMLType::F32);
    EXPECT_EQ(ggml_type_from_name("F16"), GGMLType::F16);
    EXPECT_EQ(ggml_type_from_name("BF16"), GGMLType::BF16);
    EXPECT_EQ(ggml_type_from_name("Q8_0"), GGMLType::Q8_0);
    EXPECT_EQ(ggml_type_from_name("q4_0"), GGMLType::Q4_0);
    try {
        ggml_type_from_name("q5_1");
        FAIL() << "no throw";
    } catch (const Error& e) {
        EXPECT_NE(std::string(e.what()).find("q5_1"), std::string::npos) << e.what();
    }
    EXPECT_THROW(ggml_type_from_name(""), Error);
}

TEST(GGMLTypes, RowSize) {
    EXPECT_EQ(ggml_row_size(GGMLType::F32, 10), 40u);
    EXPECT_EQ(ggml_row_size(GGMLType::F16, 7), 14u);
    EXPECT_EQ(ggml_row_size(GGMLType::BF16, 3), 6u);
    EXPECT_EQ(ggml_row_size(GGMLType::Q8_0, 64), 68u);
    EXPECT_EQ(ggml_row_size(GGMLType::Q4_0, 64), 36u);
    EXPECT_EQ(ggml_row_size(GGMLType::Q4_K, 512), 288u);
    EXPECT_EQ(ggml_row_size(GGMLType::Q6_K, 256), 210u);
    EXPECT_EQ(ggml_row_size(GGMLType::Q8_0, 0), 0u);
    try {
        ggml_row_size(GGMLType::Q8_0, 33);
        FAIL() << "no throw";
    } catch (const Error& e) {
        std::string m = e.what();
        EXPECT_NE(m.find("q8_0"), std::string::npos) << m;
        EXPECT_NE(m.find("33"), std::string::npos) << m;
    }
    EXPECT_THROW(ggml_row_size(GGMLType::Q4_K, 32), Error);
    EXPECT_THROW(ggml_row_size(GGMLType::F32, -1), Error);
    EXPECT_THROW(ggml_row_size(static_cast<GGMLType>(3), 32), Error);
}

TEST(Half, KnownBitPatterns) {
    EXPECT_EQ(fp32_to_fp16(1.0f), 0x3C00);
    EXPECT_EQ(fp32_to_fp16(-2.0f), 0xC000);
    EXPECT_EQ(fp32_to_fp16(0.5f), 0x3800);
    EXPECT_EQ(fp32_to_fp16(0.0f), 0x0000);
    EXPECT_EQ(fp32_to_fp16(-0.0f), 0x8000);
    EXPECT_EQ(fp32_to_fp16(0.1f), 0x2E66);
    EXPECT_EQ(fp32_to_fp16(65504.0f), 0x7BFF);     // largest half
    EXPECT_EQ(fp32_to_fp16(65519.996f), 0x7BFF);   // just below the halfway point to 65536
    EXPECT_EQ(fp32_to_fp16(65520.0f), 0x7C00);     // halfway: ties to even = infinity
    EXPECT_EQ(fp32_to_fp16(1e10f), 0x7C00);
    EXPECT_EQ(fp32_to_fp16(-1e10f), 0xFC00);
    EXPECT_EQ(fp32_to_fp16(std::numeric_limits<float>::infinity()), 0x7C00);
    EXPECT_EQ(fp32_to_fp16(-std::numeric_limits<float>::infinity()), 0xFC00);
    EXPECT_EQ(fp32_to_fp16(std::ldexp(1.0f, -14)), 0x0400);  // smallest normal
    EXPECT_EQ(fp32_to_fp16(std::ldexp(1.0f, -24)), 0x0001);  // smallest subnormal
    EXPECT_EQ(fp32_to_fp16(std::ldexp(1.0f, -25)), 0x0000);  // halfway to 0: ties to even = 0
    EXPECT_EQ(fp32_to_fp16(std::ldexp(1.5f, -25)), 0x0001);
    EXPECT_EQ(fp32_to_fp16(std::ldexp(3.0f, -25)), 0x0002);  // 1.5 ulp: tie between 1 and 2 -> 2 (even)
    EXPECT_EQ(fp32_to_fp16(std::ldexp(5.0f, -25)), 0x0002);  // 2.5 ulp: tie between 2 and 3 -> 2 (even)
    EXPECT_EQ(fp32_to_fp16(1.0f + std::ldexp(1.0f, -11)), 0x3C00);       // tie: 1.0 (even)
    EXPECT_EQ(fp32_to_fp16(1.0f + 3 * std::ldexp(1.0f, -11)), 0x3C02);   // tie: 1+2^-9 (even)
    EXPECT_EQ(fp32_to_fp16(1.0f + std::ldexp(1.0f, -11) + std::ldexp(1.0f, -20)), 0x3C01);  // above the tie
    EXPECT_EQ(fp32_to_fp16(std::ldexp(1.0f, -140)), 0x0000);  // float subnormal
    EXPECT_EQ(fp32_to_fp16(-std::ldexp(1.0f, -140)), 0x8000);

    EXPECT_EQ(fp16_to_fp32(0x3C00), 1.0f);
    EXPECT_EQ(fp16_to_fp32(0x0001), std::ldexp(1.0f, -24));
    EXPECT_EQ(fp16_to_fp32(0x03FF), std::ldexp(1023.0f, -24));
    EXPECT_EQ(fp16_to_fp32(0x7BFF), 65504.0f);
    EXPECT_EQ(fp16_to_fp32(0xC000), -2.0f);
    EXPECT_TRUE(std::signbit(fp16_to_fp32(0x8000)));
    EXPECT_EQ(fp16_to_fp32(0x7C00), std::numeric_limits<float>::infinity());
    EXPECT_EQ(fp16_to_fp32(0xFC00), -std::numeric_limits<float>::infinity());
}

TEST(Half, NaNStaysNaN) {
    for (uint32_t nan_bits : {0x7FC00000u, 0x7F800001u, 0xFFC00000u, 0x7FFFFFFFu, 0xFF800001u}) {
        const uint16_t h = fp32_to_fp16(from_bits(nan_bits));
        EXPECT_EQ(h & 0x7C00, 0x7C00) << std::hex << nan_bits;
        EXPECT_NE(h & 0x03FF, 0) << std::hex << nan_bits;  // not turned into infinity
        EXPECT_EQ((h & 0x8000) != 0, (nan_bits & 0x80000000u) != 0) << std::hex << nan_bits;
        EXPECT_TRUE(std::isnan(fp16_to_fp32(h)));
    }
}

TEST(Half, EveryHalfRoundTrips) {
    for (uint32_t h = 0; h <= 0xFFFF; h++) {
        const float f = fp16_to_fp32(static_cast<uint16_t>(h));
        const bool nan = (h & 0x7C00) == 0x7C00 && (h & 0x3FF) != 0;
        if (nan) {
            ASSERT_TRUE(std::isnan(f)) << std::hex << h;
            ASSERT_TRUE(std::isnan(fp16_to_fp32(fp32_to_fp16(f)))) << std::hex << h;
        } else {
            ASSERT_EQ(fp32_to_fp16(f), h) << std::hex << h;
        }
    }
}

TEST(Half, MatchesNearestEvenReference) {
    const HalfTable table;
    std::mt19937 rng(1234);
    std::uniform_int_distribution<uint32_t> any;
    int checked = 0;
    auto check = [&](float f) {
        if (std::isnan(f)) return;
        ASSERT_EQ(fp32_to_fp16(f), table.nearest(f)) << "f = " << f << " bits 0x" << std::hex << bits(f);
        checked++;
    };
    // Random bit patterns over the whole float range, and random floats in the half range.
    for (int k = 0; k < 200000; k++) check(from_bits(any(rng)));
    for (int k = 0; k < 200000; k++) {
        const uint32_t exp = 102 + any(rng) % 41;  // 2^-25 .. 2^15
        check(from_bits((any(rng) & 0x807FFFFFu) | (exp << 23)));
    }
    // Every tie and its neighbours: midpoints between consecutive halves.
    for (size_t h = 0; h + 1 < table.pos.size(); h += 7) {
        const float mid = static_cast<float>((table.pos[h] + table.pos[h + 1]) / 2);
        check(mid);
        check(std::nextafter(mid, 0.0f));
        check(std::nextafter(mid, 1e30f));
        check(-mid);
    }
    EXPECT_GT(checked, 400000);
}

TEST(BFloat16, KnownBitPatterns) {
    EXPECT_EQ(fp32_to_bf16(1.0f), 0x3F80);
    EXPECT_EQ(fp32_to_bf16(-2.0f), 0xC000);
    EXPECT_EQ(fp32_to_bf16(from_bits(0x3F808000u)), 0x3F80);  // tie, even below
    EXPECT_EQ(fp32_to_bf16(from_bits(0x3F818000u)), 0x3F82);  // tie, even above
    EXPECT_EQ(fp32_to_bf16(from_bits(0x3F808001u)), 0x3F81);  // just above the tie
    EXPECT_EQ(fp32_to_bf16(from_bits(0x3F807FFFu)), 0x3F80);  // just below the tie
    EXPECT_EQ(fp32_to_bf16(from_bits(0x7F7FFFFFu)), 0x7F80);  // FLT_MAX rounds to infinity
    EXPECT_EQ(fp32_to_bf16(std::numeric_limits<float>::infinity()), 0x7F80);
    EXPECT_EQ(fp32_to_bf16(-std::numeric_limits<float>::infinity()), 0xFF80);
    EXPECT_EQ(fp32_to_bf16(from_bits(0x00000001u)), 0x0000);  // float subnormals round like any other value
    EXPECT_EQ(fp32_to_bf16(from_bits(0x00018000u)), 0x0002);
    EXPECT_EQ(fp32_to_bf16(from_bits(0x7F800001u)), 0x7FC0);  // signalling NaN -> quiet NaN, not infinity
    EXPECT_EQ(fp32_to_bf16(from_bits(0xFFC00000u)), 0xFFC0);
    EXPECT_EQ(bf16_to_fp32(0x3F80), 1.0f);
    EXPECT_EQ(bits(bf16_to_fp32(0x1234)), 0x12340000u);
    EXPECT_TRUE(std::isnan(bf16_to_fp32(0x7FC1)));
}

TEST(BFloat16, RoundsToNearestEven) {
    std::mt19937 rng(7);
    std::uniform_int_distribution<uint32_t> any;
    for (int k = 0; k < 200000; k++) {
        const uint32_t u = any(rng);
        const float f = from_bits(u);
        if (std::isnan(f)) continue;
        const uint16_t b = fp32_to_bf16(f);
        // The two candidates are truncation and truncation + 1 ulp; pick the nearer, ties to even.
        const uint16_t lo = static_cast<uint16_t>(u >> 16);
        const uint32_t rest = u & 0xFFFF;
        const uint16_t want = rest > 0x8000 || (rest == 0x8000 && (lo & 1)) ? static_cast<uint16_t>(lo + 1) : lo;
        ASSERT_EQ(b, want) << std::hex << u;
    }
}

TEST(Quant, Q8_0HandComputedBlock) {
    // amax = 127 -> d = 1.0 exactly (fp16 0x3C00) and q = roundf(x): halves round away from zero.
    float x[64] = {127.0f, -127.0f, 0.5f, -0.5f, 1.49f, 2.5f, -2.5f, 0.0f, 3.7f, -126.6f};
    for (int j = 10; j < 32; j++) x[j] = static_cast<float>(j);
    // second block: all zero -> d = 0, q = 0
    std::vector<uint8_t> out(ggml_row_size(GGMLType::Q8_0, 64));
    ASSERT_EQ(out.size(), 68u);
    quantize_row_ref(GGMLType::Q8_0, x, out.data(), 64);
    const int8_t want_q[10] = {127, -127, 1, -1, 1, 3, -3, 0, 4, -127};
    EXPECT_EQ(out[0], 0x00);
    EXPECT_EQ(out[1], 0x3C);
    for (int j = 0; j < 10; j++) EXPECT_EQ(static_cast<int8_t>(out[2 + j]), want_q[j]) << j;
    for (int j = 10; j < 32; j++) EXPECT_EQ(static_cast<int8_t>(out[2 + j]), j) << j;
    for (int j = 34; j < 68; j++) EXPECT_EQ(out[j], 0) << j;

    // A block whose scale is not exact: amax = 1 -> d = 1/127, fp16(1/127) = 0x2008.
    float y[32];
    for (int j = 0; j < 32; j++) y[j] = (j - 16) / 16.0f;  // -1 .. 0.9375
    BlockQ8_0 b;
    quantize_row_ref(GGMLType::Q8_0, y, &b, 32);
    EXPECT_EQ(b.d, 0x2008);
    EXPECT_EQ(b.qs[0], -127);
    EXPECT_EQ(b.qs[16], 0);
    EXPECT_EQ(b.qs[17], 8);   // 127/16 = 7.9375 -> 8
    EXPECT_EQ(b.qs[24], 64);  // 63.5 -> 64 (away from zero)
    EXPECT_EQ(b.qs[8], -64);  // -63.5 -> -64

    float back[64];
    dequantize_row_ref(GGMLType::Q8_0, out.data(), back, 64);
    for (int j = 0; j < 10; j++) EXPECT_EQ(back[j], static_cast<float>(want_q[j]));
    for (int j = 32; j < 64; j++) EXPECT_EQ(back[j], 0.0f);
}

TEST(Quant, Q4_0HandComputedBlock) {
    // max by magnitude is -8 (sign kept) -> d = -8 / -8 = 1.0, q = min(15, trunc(x + 8.5)).
    float x[32] = {};
    x[0] = -8.0f;   // q 0
    x[1] = 7.0f;    // q 15
    x[2] = 7.6f;    // trunc(16.1) = 16 -> clamped to 15
    x[3] = -0.5f;   // trunc(8.0) = 8
    x[4] = 0.5f;    // trunc(9.0) = 9
    x[5] = -7.5f;   // trunc(1.0) = 1
    x[6] = 3.49f;   // trunc(11.99) = 11
    x[16] = 2.0f;   // q 10
    x[17] = -3.0f;  // q 5
    x[31] = 7.49f;  // trunc(15.99) = 15
    BlockQ4_0 b;
    quantize_row_ref(GGMLType::Q4_0, x, &b, 32);
    EXPECT_EQ(b.d, 0x3C00);
    const uint8_t lo[16] = {0, 15, 15, 8, 9, 1, 11, 8, 8, 8, 8, 8, 8, 8, 8, 8};
    const uint8_t hi[16] = {10, 5, 8, 8, 8, 8, 8, 8, 8, 8, 8, 8, 8, 8, 8, 15};
    for (int j = 0; j < 16; j++) EXPECT_EQ(b.qs[j], lo[j] | (hi[j] << 4)) << j;
    EXPECT_EQ(b.qs[0], 0xA0);
    EXPECT_EQ(b.qs[1], 0x5F);

    // Positive maximum: d = 8 / -8 = -1 (fp16 0xBC00); the maximum itself gets q = 0 -> x = -8 * -1 = 8.
    float y[32] = {};
    y[5] = 8.0f;
    y[6] = -4.0f;  // x * id = 4 -> q 12
    BlockQ4_0 c;
    quantize_row_ref(GGMLType::Q4_0, y, &c, 32);
    EXPECT_EQ(c.d, 0xBC00);
    EXPECT_EQ(c.qs[5] & 0x0F, 0);
    EXPECT_EQ(c.qs[6] & 0x0F, 12);
    float back[32];
    dequantize_row_ref(GGMLType::Q4_0, &c, back, 32);
    EXPECT_EQ(back[5], 8.0f);
    EXPECT_EQ(back[6], -4.0f);
    EXPECT_EQ(back[0], 0.0f);  // q 8 -> 0
}

// Error bounds, derived from the ggml algorithms. Let d be the f32 scale and d16 = fp16(d) the stored one.
//  q8_0: q = round(x / d) with |x / d| <= 127, so |x - q d| <= d / 2 and |q| <= 127, hence
//        |x - q d16| <= d / 2 + 127 |d - d16|.
//  q4_0: d = max / -8, so x / d lies in [-8, 8]; q - 8 = floor(x / d + 0.5) clamped to 7. Unclamped elements
//        (x / d < 7.5) get |x - (q-8) d| <= |d| / 2; the clamped ones (x / d in [7.5, 8], i.e. values near -max)
//        are off by at most |d|. With |q - 8| <= 8 the fp16 scale adds at most 8 |d - d16|.
// A few float ulps of slack cover the rounding in x * (1/d).
TEST(Quant, ErrorBoundsOnRandomData) {
    std::mt19937 rng(42);
    std::normal_distribution<float> normal(0.0f, 1.0f);
    std::uniform_real_distribution<float> uni(-1.0f, 1.0f);
    const int64_t n = 32 * 512;
    std::vector<float> x(n), back(n);
    std::vector<uint8_t> q8(ggml_row_size(GGMLType::Q8_0, n)), q4(ggml_row_size(GGMLType::Q4_0, n));
    int clamped_seen = 0;
    for (float scale : {1e-4f, 0.02f, 1.0f, 300.0f}) {
        for (int64_t k = 0; k < n; k++) {
            x[k] = (k % 3 ? normal(rng) : uni(rng)) * scale;
            if (k % 97 == 0) x[k] *= 20.0f;  // outliers
        }
        // Equal-magnitude opposite-sign pairs force the q4_0 clamp case.
        for (int64_t b = 0; b < n / 32; b += 5) {
            float m = 0;
            for (int j = 0; j < 32; j++) m = std::max(m, std::fabs(x[b * 32 + j]));
            x[b * 32 + 3] = m;
            x[b * 32 + 4] = -m;
        }

        quantize_row_ref(GGMLType::Q8_0, x.data(), q8.data(), n);
        dequantize_row_ref(GGMLType::Q8_0, q8.data(), back.data(), n);
        const BlockQ8_0* b8 = reinterpret_cast<const BlockQ8_0*>(q8.data());
        for (int64_t b = 0; b < n / 32; b++) {
            float amax = 0;
            for (int j = 0; j < 32; j++) amax = std::max(amax, std::fabs(x[b * 32 + j]));
            const float d = amax / 127, d16 = fp16_to_fp32(b8[b].d);
            ASSERT_EQ(b8[b].d, fp32_to_fp16(d));
            const double bound = d / 2.0 + 127.0 * std::fabs(d - d16) + 2e-5 * amax;
            for (int j = 0; j < 32; j++) {
                const int64_t k = b * 32 + j;
                ASSERT_EQ(back[k], b8[b].qs[j] * d16);  // layout: x = d * q
                ASSERT_LE(std::fabs(double(x[k]) - back[k]), bound) << "q8_0 scale " << scale << " element " << k;
            }
        }

        quantize_row_ref(GGMLType::Q4_0, x.data(), q4.data(), n);
        dequantize_row_ref(GGMLType::Q4_0, q4.data(), back.data(), n);
        const BlockQ4_0* b4 = reinterpret_cast<const BlockQ4_0*>(q4.data());
        for (int64_t b = 0; b < n / 32; b++) {
            float amax = 0, max = 0;
            for (int j = 0; j < 32; j++)
                if (amax < std::fabs(x[b * 32 + j])) amax = std::fabs(x[b * 32 + j]), max = x[b * 32 + j];
            const float d = max / -8, d16 = fp16_to_fp32(b4[b].d);
            ASSERT_EQ(b4[b].d, fp32_to_fp16(d));
            const double ad = std::fabs(d), fp16_err = 8.0 * std::fabs(d - d16);
            for (int j = 0; j < 32; j++) {
                const int64_t k = b * 32 + j;
                const uint8_t byte = b4[b].qs[j % 16];
                const int q = (j < 16 ? (byte & 0x0F) : (byte >> 4)) - 8;
                ASSERT_EQ(back[k], q * d16);  // layout: low nibble element j, high nibble element j + 16
                const double r = d ? x[k] / d : 0.0;
                const bool clamped = r >= 7.5 - 1e-5;
                clamped_seen += clamped;
                const double bound = (clamped ? ad : ad / 2.0) + fp16_err + 1e-5 * ad;
                ASSERT_LE(std::fabs(double(x[k]) - back[k]), bound) << "q4_0 scale " << scale << " element " << k;
            }
            // The element of largest magnitude is exact up to the fp16 rounding of d.
            ASSERT_LE(std::fabs(double(max) - (-8.0f * d16)), fp16_err + 1e-6 * ad);
        }
    }
    EXPECT_GT(clamped_seen, 100);  // the clamp case really was exercised
}

TEST(Quant, PlainTypesAndZeroRows) {
    const float x[4] = {1.0f, -0.1f, 65504.0f, 3.0e38f};
    uint16_t h[4], b[4];
    float back[4];
    quantize_row_ref(GGMLType::F16, x, h, 4);
    EXPECT_EQ(h[0], 0x3C00);
    EXPECT_EQ(h[3], 0x7C00);
    quantize_row_ref(GGMLType::BF16, x, b, 4);
    EXPECT_EQ(b[0], 0x3F80);
    dequantize_row_ref(GGMLType::F16, h, back, 4);
    EXPECT_EQ(back[2], 65504.0f);
    dequantize_row_ref(GGMLType::BF16, b, back, 4);
    EXPECT_EQ(back[0], 1.0f);
    quantize_row_ref(GGMLType::F32, x, back, 4);
    EXPECT_EQ(std::memcmp(back, x, sizeof(x)), 0);

    float zeros[32] = {};
    BlockQ4_0 z4;
    BlockQ8_0 z8;
    quantize_row_ref(GGMLType::Q4_0, zeros, &z4, 32);
    quantize_row_ref(GGMLType::Q8_0, zeros, &z8, 32);
    EXPECT_EQ(z4.d, 0x8000);  // d = 0 / -8 = -0.0, as ggml stores it
    EXPECT_EQ(z8.d, 0);
    for (int j = 0; j < 16; j++) EXPECT_EQ(z4.qs[j], 0x88);  // q = 8 means 0
    for (int j = 0; j < 32; j++) EXPECT_EQ(z8.qs[j], 0);
}

TEST(Quant, NonFiniteInputDoesNotCrash) {
    float x[32];
    for (int j = 0; j < 32; j++) x[j] = static_cast<float>(j);
    x[7] = std::numeric_limits<float>::quiet_NaN();
    BlockQ8_0 b8;
    BlockQ4_0 b4;
    quantize_row_ref(GGMLType::Q8_0, x, &b8, 32);
    quantize_row_ref(GGMLType::Q4_0, x, &b4, 32);
    x[7] = std::numeric_limits<float>::infinity();
    quantize_row_ref(GGMLType::Q8_0, x, &b8, 32);
    quantize_row_ref(GGMLType::Q4_0, x, &b4, 32);
    EXPECT_EQ(b8.d & 0x7C00, 0x7C00);  // the scale of an infinite block is not finite
}

TEST(Quant, UnimplementedAndBadSizesThrow) {
    std::vector<float> x(256, 1.0f);
    std::vector<uint8_t> out(1024);
    try {
        quantize_row_ref(GGMLType::Q4_K, x.data(), out.data(), 256);
        FAIL() << "no throw";
    } catch (const Error& e) {
        EXPECT_NE(std::string(e.what()).find("q4_K"), std::string::npos) << e.what();
    }
    EXPECT_THROW(dequantize_row_ref(GGMLType::Q6_K, out.data(), x.data(), 256), Error);
    EXPECT_THROW(quantize_row_ref(GGMLType::Q8_0, x.data(), out.data(), 48), Error);
    EXPECT_THROW(dequantize_row_ref(GGMLType::Q4_0, out.data(), x.data(), 31), Error);
}
