// Kernels: CPU features / ISA selection, and matmul for every weight type on every ISA this CPU runs, against the
// scalar reference (f32 / f16 weights: error bound relative to sum |x||w| * K * eps; bf16 and int8 formats: bit for
// bit), with and without pre-packed panels, plus bitwise determinism over thread counts; and against an independent
// double-precision product (Eigen), within each compute format's own error bound, so a convention the driver and
// matmul_ref might share (layout, bias, blocking) is checked by code that is not ours.
#include <gtest/gtest.h>

#include <array>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <limits>
#include <memory>
#include <random>
#include <string>
#include <vector>

#include <Eigen/Dense>

#include "base/error.h"
#include "kernels/kernels.h"
#include "kernels/vecops.h"

namespace {

using tp::GGMLType;
using tp::Isa;

const GGMLType kTypes[] = {GGMLType::F32, GGMLType::F16, GGMLType::BF16, GGMLType::Q8_0, GGMLType::Q4_0};

std::vector<Isa> supported_isas() {
    std::vector<Isa> v;
    for (int i = 0; i < tp::kIsaCount; ++i) {
        if (tp::isa_supported(Isa(i))) v.push_back(Isa(i));
        else std::printf("ISA %s: not supported by this CPU, its kernels not run\n", tp::isa_name(Isa(i)));
    }
    return v;
}

bool is_block(GGMLType t) { return t == GGMLType::Q8_0 || t == GGMLType::Q4_0; }
// Formats whose kernels must equal matmul_ref bit for bit (kernels/kernels.h).
bool is_exact(GGMLType t) { return t == GGMLType::BF16 || is_block(t); }

// Restores the process's active ISA after a test that switches it.
struct IsaGuard {
    Isa saved = tp::active_isa();
    ~IsaGuard() { tp::set_active_isa(saved); }
};

struct Weights {
    GGMLType type;
    int64_t N, K;
    std::vector<uint8_t> bytes;
    std::vector<float> deq;  // reference dequantisation, N x K
    std::shared_ptr<tp::PackedWeights> packed;
    tp::WeightRef ref() const { return {type, bytes.data(), N, K}; }
    tp::WeightRef packed_ref() const { return {type, bytes.data(), N, K, packed.get()}; }
};

Weights make_weights(GGMLType t, int64_t N, int64_t K, std::mt19937& rng, float scale = 1.0f) {
    Weights w{t, N, K, {}, {}, nullptr};
    std::normal_distribution<float> nd(0.0f, scale);
    const size_t stride = tp::ggml_row_size(t, K);
    w.bytes.resize(stride * size_t(N) + 1);
    w.deq.resize(size_t(N * K));
    std::vector<float> row(static_cast<size_t>(K));
    for (int64_t n = 0; n < N; ++n) {
        for (auto& v : row) v = nd(rng);
        if (K > 0) {
            tp::quantize_row_ref(t, row.data(), w.bytes.data() + size_t(n) * stride, K);
            tp::dequantize_row_ref(t, w.bytes.data() + size_t(n) * stride, w.deq.data() + n * K, K);
        }
    }
    return w;
}

std::vector<float> randv(size_t n, std::mt19937& rng, float scale = 1.0f) {
    std::normal_distribution<float> nd(0.0f, scale);
    std::vector<float> v(n);
    for (auto& x : v) x = nd(rng);
    return v;
}

const float kSentinel = -12345.678f;

struct Problem {
    int64_t M, N, K, ldx, ldy;
    std::vector<float> x, bias;
    Weights w;
    bool with_bias;
};

Problem make_problem(GGMLType t, int64_t M, int64_t N, int64_t K, bool with_bias, int64_t pad_x, int64_t pad_y,
                     uint32_t seed) {
    std::mt19937 rng(seed);
    Problem p{M, N, K, K + pad_x, N + pad_y, {}, {}, make_weights(t, N, K, rng), with_bias};
    p.x = randv(size_t(M * p.ldx), rng);
    p.bias = randv(size_t(N), rng);
    return p;
}

std::vector<float> run(const Problem& p, tp::ThreadPool* pool, bool packed = false) {
    std::vector<float> y(size_t(p.M * p.ldy), kSentinel);
    tp::matmul(p.x.data(), p.M, p.ldx, packed ? p.w.packed_ref() : p.w.ref(), p.with_bias ? p.bias.data() : nullptr,
               y.data(), p.ldy, pool);
    return y;
}

// f32 / f16: |y - ref| <= 2 K eps (sum_k |x_k w_k| + |bias|) per element (both sides have error <= K eps sum |.|);
// bf16 / int8: y == ref bit for bit. And the padding between rows of y is untouched.
void check_against_ref(const Problem& p, const std::vector<float>& y, const std::string& what) {
    std::vector<float> yr(size_t(p.M * p.ldy), kSentinel);
    tp::matmul_ref(p.x.data(), p.M, p.ldx, p.w.ref(), p.with_bias ? p.bias.data() : nullptr, yr.data(), p.ldy);
    const double eps = std::numeric_limits<float>::epsilon();
    int bad = 0;
    for (int64_t m = 0; m < p.M; ++m) {
        for (int64_t n = 0; n < p.N && is_exact(p.w.type); ++n) {
            const float got = y[size_t(m * p.ldy + n)], want = yr[size_t(m * p.ldy + n)];
            if (std::memcmp(&got, &want, 4) != 0 && bad++ < 5)
                ADD_FAILURE() << what << ": y[" << m << "," << n << "] = " << got << ", ref " << want
                              << " (must be bitwise equal)";
        }
        for (int64_t n = 0; n < p.N && !is_exact(p.w.type); ++n) {
            double mag = p.with_bias ? std::fabs(p.bias[size_t(n)]) : 0.0;
            for (int64_t k = 0; k < p.K; ++k)
                mag += std::fabs(double(p.x[size_t(m * p.ldx + k)]) * p.w.deq[size_t(n * p.K + k)]);
            const double tol = 2.0 * double(p.K + 1) * eps * mag + 1e-30;
            const double got = y[size_t(m * p.ldy + n)], want = yr[size_t(m * p.ldy + n)];
            if (!(std::fabs(got - want) <= tol) && bad++ < 5)
                ADD_FAILURE() << what << ": y[" << m << "," << n << "] = " << got << ", ref " << want << ", tol "
                              << tol;
        }
        for (int64_t n = p.N; n < p.ldy; ++n)
            if (y[size_t(m * p.ldy + n)] != kSentinel && bad++ < 5)
                ADD_FAILURE() << what << ": padding y[" << m << "," << n << "] was written";
    }
}

std::string describe(Isa isa, GGMLType t, int64_t M, int64_t N, int64_t K, bool bias) {
    return std::string(tp::isa_name(isa)) + " " + tp::ggml_type_name(t) + " M=" + std::to_string(M) +
           " N=" + std::to_string(N) + " K=" + std::to_string(K) + (bias ? " bias" : "");
}

// ----------------------------------------------------------------------------------------------------------------

TEST(CpuFeatures, DescribeAndBestIsa) {
    const tp::CpuFeatures& f = tp::cpu_features();
    EXPECT_FALSE(f.describe().empty());
    if (f.avx2) {
        EXPECT_TRUE(f.avx);
    }
    if (f.avx512bw || f.avx512vl || f.avx512dq) {
        EXPECT_TRUE(f.avx512f);
    }
    EXPECT_TRUE(tp::isa_supported(Isa::Scalar));
    EXPECT_TRUE(tp::isa_supported(tp::best_isa()));
    EXPECT_STREQ(tp::isa_name(Isa::Scalar), "scalar");
    EXPECT_STREQ(tp::isa_name(Isa::AVX2), "avx2");
    EXPECT_STREQ(tp::isa_name(Isa::AVX512), "avx512");
    EXPECT_STREQ(tp::isa_name(Isa::AVX512_VNNI), "avx512vnni");
    EXPECT_STREQ(tp::isa_name(Isa::AVX512_BF16), "avx512bf16");
    // A ladder: a level is supported only when every level below it is.
    for (int i = 1; i < tp::kIsaCount; ++i) {
        if (tp::isa_supported(Isa(i))) {
            EXPECT_TRUE(tp::isa_supported(Isa(i - 1))) << tp::isa_name(Isa(i));
        }
    }
    std::printf("cpu: %s; best isa: %s\n", f.describe().c_str(), tp::isa_name(tp::best_isa()));
}

TEST(CpuFeatures, EnvOverrideIsCapped) {
    const char* old = std::getenv("THINKPROPRIO_ISA");
    const std::string saved = old ? old : "";
    const Isa hw = [] {
        unsetenv("THINKPROPRIO_ISA");
        return tp::best_isa();
    }();
    setenv("THINKPROPRIO_ISA", "scalar", 1);
    EXPECT_EQ(tp::best_isa(), Isa::Scalar);
    setenv("THINKPROPRIO_ISA", "AVX2", 1);
    EXPECT_EQ(tp::best_isa(), int(hw) >= int(Isa::AVX2) ? Isa::AVX2 : hw);
    setenv("THINKPROPRIO_ISA", "avx512", 1);
    EXPECT_EQ(tp::best_isa(), int(hw) >= int(Isa::AVX512) ? Isa::AVX512 : hw);  // capped at what the CPU has
    setenv("THINKPROPRIO_ISA", "avx512bf16", 1);
    EXPECT_EQ(tp::best_isa(), hw);
    setenv("THINKPROPRIO_ISA", "auto", 1);
    EXPECT_EQ(tp::best_isa(), hw);
    setenv("THINKPROPRIO_ISA", "sse9", 1);
    try {
        tp::best_isa();
        ADD_FAILURE() << "no error for THINKPROPRIO_ISA=sse9";
    } catch (const tp::Error& e) {
        EXPECT_NE(std::string(e.what()).find("sse9"), std::string::npos);
    }
    if (old) setenv("THINKPROPRIO_ISA", saved.c_str(), 1);
    else unsetenv("THINKPROPRIO_ISA");
}

TEST(CpuFeatures, SetActiveIsa) {
    IsaGuard guard;
    for (int ii = 0; ii < tp::kIsaCount; ++ii) {
        const Isa i = Isa(ii);
        if (tp::isa_supported(i)) {
            tp::set_active_isa(i);
            EXPECT_EQ(tp::active_isa(), i);
        } else {
            EXPECT_THROW(tp::set_active_isa(i), tp::Error);
        }
    }
}

// ----------------------------------------------------------------------------------------------------------------

TEST(Matmul, AllTypesIsasAndShapesMatchReference) {
    IsaGuard guard;
    struct Shape {
        int64_t M, N, K;
    };
    // Small-M (GEMV) and large-M (GEMM) paths, tile edges in M (MR 4/6/12) and N (NR 8/16/32), several K blocks
    // (KC 256), more than one N block (NC 512).
    const std::vector<Shape> block_shapes = {
        {1, 1, 32},    {1, 37, 64},   {2, 9, 96},    {3, 5, 32},     {5, 17, 128},  {10, 64, 288},
        {16, 33, 64},  {17, 31, 96},  {23, 47, 320}, {50, 100, 544}, {13, 3, 800},  {197, 70, 64},
        {40, 600, 96}, {64, 64, 64},  {7, 1, 32},    {25, 1, 64},    {12, 32, 256}, {36, 64, 512},
        {20, 9, 1024}, {32, 40, 1056}};
    // Plain types allow any K.
    const std::vector<Shape> plain_shapes = {
        {1, 1, 1},    {1, 3, 7},      {2, 5, 15},     {4, 9, 17},   {10, 33, 147}, {16, 1, 300}, {17, 2, 3},
        {30, 40, 147}, {49, 49, 32}, {64, 144, 33},  {100, 20, 257}, {13, 600, 24}, {3, 7, 513},
        {24, 7, 1030}};
    for (Isa isa : supported_isas()) {
        tp::set_active_isa(isa);
        for (GGMLType t : kTypes) {
            const auto& shapes = is_block(t) ? block_shapes : plain_shapes;
            uint32_t seed = 1;
            for (const Shape& s : shapes) {
                for (bool bias : {false, true}) {
                    const int64_t pad_x = bias ? 3 : 0, pad_y = bias ? 0 : 5;
                    Problem p = make_problem(t, s.M, s.N, s.K, bias, pad_x, pad_y, seed++);
                    const std::vector<float> y = run(p, nullptr);
                    check_against_ref(p, y, describe(isa, t, s.M, s.N, s.K, bias));
                    // Pre-packed panels give the same bits.
                    p.w.packed = tp::pack_weights(p.w.ref(), nullptr);
                    if (p.w.packed && is_exact(t)) {
                        const std::vector<float> yp = run(p, nullptr, true);
                        ASSERT_EQ(0, std::memcmp(y.data(), yp.data(), y.size() * sizeof(float)))
                            << describe(isa, t, s.M, s.N, s.K, bias) << ": pre-packed panels differ";
                    }
                    if (HasFailure()) return;
                }
            }
            if (!is_block(t)) {
                // Block shapes work for plain types too.
                for (const Shape& s : block_shapes) {
                    const Problem p = make_problem(t, s.M, s.N, s.K, true, 1, 2, seed++);
                    check_against_ref(p, run(p, nullptr), describe(isa, t, s.M, s.N, s.K, true));
                    if (HasFailure()) return;
                }
            }
        }
    }
}

// Every type and ISA, GEMV and GEMM paths, against Y = X W^T + b in double (Eigen; W the reference dequantisation).
// Per element the allowed difference is the compute format's error (kernels/kernels.h) plus f32 summation:
//  f32 / f16: gamma_{K+2} (sum_k |x_k w_k| + |b|);
//  bf16: activations rounded to bf16 (relative 2^-8) then f32 sums: (2^-8 + gamma_{K+2}) (sum |x w|) + ...;
//  q8_0 / q4_0: activations quantised per 32-block, |x - d q| <= d / 2 (d = max|x| / 127, kept in f32; 0.51 d covers
//  the rounding of x / d), or <= d / 508 with residual activations (0.51 d / 254), then f32 sums of the blocks.
TEST(Matmul, EveryTypeAndIsaMatchesAnEigenDoubleProduct) {
    IsaGuard guard;
    using MatD = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
    struct Shape {
        int64_t M, N, K;
    };
    const Shape shapes[] = {{1, 37, 64}, {10, 64, 288}, {64, 70, 96}, {150, 33, 1024}};
    const double u = std::numeric_limits<float>::epsilon() / 2;
    tp::ThreadPool pool(2);
    int checked = 0;
    for (Isa isa : supported_isas()) {
        tp::set_active_isa(isa);
        for (GGMLType t : kTypes)
            for (bool residual : {false, true}) {
                if (residual && !is_block(t)) continue;
                uint32_t seed = 500;
                for (const Shape& s : shapes) {
                    Problem p = make_problem(t, s.M, s.N, s.K, true, 0, 0, seed++);
                    p.w.packed = tp::pack_weights(p.w.ref(), nullptr);
                    tp::WeightRef w = p.w.packed_ref();
                    w.residual_activations = residual;
                    std::vector<float> y(size_t(p.M * p.N));
                    tp::matmul(p.x.data(), p.M, p.K, w, p.bias.data(), y.data(), p.N, &pool);

                    const MatD X = Eigen::Map<const Eigen::Matrix<float, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>>(
                                       p.x.data(), p.M, p.K).cast<double>();
                    const MatD W = Eigen::Map<const Eigen::Matrix<float, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>>(
                                       p.w.deq.data(), p.N, p.K).cast<double>();
                    const Eigen::RowVectorXd b = Eigen::Map<const Eigen::RowVectorXf>(p.bias.data(), p.N).cast<double>();
                    const MatD Y = (X * W.transpose()).rowwise() + b;
                    const MatD mag = (X.cwiseAbs() * W.cwiseAbs().transpose()).rowwise() + b.cwiseAbs();
                    // Per element of X, the activation error the format allows (0 for f32 / f16).
                    MatD dx = MatD::Zero(p.M, p.K);
                    if (t == GGMLType::BF16) dx = X.cwiseAbs() * std::ldexp(1.0, -8);
                    if (is_block(t))
                        for (int64_t m = 0; m < p.M; ++m)
                            for (int64_t k0 = 0; k0 < p.K; k0 += 32) {
                                const double d = X.row(m).segment(k0, 32).cwiseAbs().maxCoeff() / 127.0;
                                dx.row(m).segment(k0, 32).setConstant(0.51 * d / (residual ? 254.0 : 1.0));
                            }
                    const MatD act = dx * W.cwiseAbs().transpose();
                    const double g = double(p.K + 2) * u / (1 - double(p.K + 2) * u);
                    const std::string what = describe(isa, t, s.M, s.N, s.K, true) + (residual ? " residual" : "");
                    int bad = 0;
                    for (int64_t m = 0; m < p.M; ++m)
                        for (int64_t n = 0; n < p.N; ++n) {
                            const double tol = act(m, n) + g * (mag(m, n) + act(m, n)) + 1e-30;
                            const double err = std::fabs(double(y[size_t(m * p.N + n)]) - Y(m, n));
                            if (!(err <= tol) && bad++ < 5)
                                ADD_FAILURE() << what << ": y[" << m << "," << n << "] = " << y[size_t(m * p.N + n)]
                                              << ", Eigen double " << Y(m, n) << ", |diff| " << err << " > " << tol;
                        }
                    ++checked;
                    if (HasFailure()) return;
                }
            }
    }
    std::printf("  %d (ISA, type, activation passes, shape) products checked against Eigen in double\n", checked);
}

// x = rows of the identity: every path must reproduce the reference dequantisation exactly (this checks the
// SIMD dequantisers and the packing bit for bit).
TEST(Matmul, IdentityReproducesDequantisedWeights) {
    IsaGuard guard;
    std::mt19937 rng(7);
    for (Isa isa : supported_isas()) {
        tp::set_active_isa(isa);
        for (GGMLType t : kTypes) {
            if (is_block(t)) continue;  // int8 activations: 1 = 127 * (1 / 127) is not exact (checked vs matmul_ref)
            for (int64_t M : {int64_t(5), int64_t(64)}) {  // GEMV and GEMM paths
                const int64_t K = 64, N = 45;
                const Weights w = make_weights(t, N, K, rng, 3.0f);
                std::vector<float> x(size_t(M * K), 0.0f);
                for (int64_t m = 0; m < M; ++m) x[size_t(m * K + (m * 7) % K)] = 1.0f;
                std::vector<float> y(size_t(M * N));
                tp::matmul(x.data(), M, K, w.ref(), nullptr, y.data(), N, nullptr);
                for (int64_t m = 0; m < M; ++m)
                    for (int64_t n = 0; n < N; ++n)
                        ASSERT_EQ(y[size_t(m * N + n)], w.deq[size_t(n * K + (m * 7) % K)])
                            << tp::isa_name(isa) << " " << tp::ggml_type_name(t) << " M=" << M << " m=" << m
                            << " n=" << n;
            }
        }
    }
}

TEST(Matmul, BitwiseIdenticalForAnyThreadCount) {
    IsaGuard guard;
    struct Shape {
        int64_t M, N, K;
    };
    // Each over 3 x 2^19 multiply-adds, so that 2 and 3 threads really split the work (matmul runs small problems
    // on fewer threads); GEMV and GEMM paths, N split, M split and both.
    const std::vector<Shape> shapes = {{10, 300, 768}, {3, 1000, 768}, {100, 200, 320}, {197, 70, 288},
                                       {400, 32, 256}, {61, 96, 544},  {16, 517, 256}, {27, 100, 1024}};
    tp::ThreadPool p1(1), p2(2), p3(3);
    for (Isa isa : supported_isas()) {
        tp::set_active_isa(isa);
        for (GGMLType t : kTypes) {
            uint32_t seed = 100;
            for (const Shape& s : shapes) {
                const Problem p = make_problem(t, s.M, s.N, s.K, true, 4, 1, seed++);
                const std::vector<float> y0 = run(p, nullptr);
                const std::string what = describe(isa, t, s.M, s.N, s.K, true);
                for (tp::ThreadPool* pool : {&p1, &p2, &p3}) {
                    const std::vector<float> y = run(p, pool);
                    ASSERT_EQ(0, std::memcmp(y.data(), y0.data(), y.size() * sizeof(float)))
                        << what << " differs with " << pool->size() << " threads";
                }
                Problem pp = p;
                pp.w.packed = tp::pack_weights(p.w.ref(), &p2);
                if (pp.w.packed && is_exact(t))
                    for (tp::ThreadPool* pool : {&p1, &p2, &p3}) {
                        const std::vector<float> y = run(pp, pool, true);
                        ASSERT_EQ(0, std::memcmp(y.data(), y0.data(), y.size() * sizeof(float)))
                            << what << " pre-packed differs with " << pool->size() << " threads";
                    }
                check_against_ref(p, y0, what);
            }
        }
    }
}

// matmul_serial (the caller's scratch): bitwise as matmul, on both paths, pre-packed or not, for every row count up
// to the M its scratch was sized for (the attention tasks size it once per call for their largest window).
TEST(Matmul, SerialWithCallerScratchEqualsMatmulBitwise) {
    IsaGuard guard;
    struct Shape {
        int64_t M, N, K;
    };
    const std::vector<Shape> shapes = {{144, 144, 32}, {144, 32, 144}, {32, 32, 300}, {130, 600, 64}, {7, 45, 96}};
    tp::ThreadPool p2(2);
    for (Isa isa : supported_isas()) {
        tp::set_active_isa(isa);
        for (GGMLType t : kTypes) {
            uint32_t seed = 300;
            for (const Shape& s : shapes) {
                if (is_block(t) && s.K % 32 != 0) continue;
                Problem p = make_problem(t, s.M, s.N, s.K, true, 3, 2, seed++);
                p.w.packed = tp::pack_weights(p.w.ref(), &p2);
                for (bool packed : {false, true}) {
                    if (packed && !p.w.packed) continue;
                    const tp::WeightRef w = packed ? p.w.packed_ref() : p.w.ref();
                    const size_t bytes = tp::matmul_serial_scratch_bytes(s.M, w);
                    void* scratch = std::aligned_alloc(64, (bytes + 63) / 64 * 64);
                    for (int64_t m : {s.M, s.M / 2 + 1, int64_t(13), int64_t(1)}) {
                        if (m > s.M) continue;
                        Problem q = p;
                        q.M = m;
                        const std::vector<float> want = run(q, &p2, packed);
                        std::vector<float> y(size_t(m * q.ldy), kSentinel);
                        tp::matmul_serial(q.x.data(), m, q.ldx, w, q.bias.data(), y.data(), q.ldy, scratch);
                        ASSERT_EQ(0, std::memcmp(y.data(), want.data(), y.size() * sizeof(float)))
                            << describe(isa, t, m, s.N, s.K, true) << (packed ? " pre-packed" : "");
                    }
                    std::free(scratch);
                }
            }
        }
    }
    std::vector<float> y(4);
    EXPECT_THROW(tp::matmul_serial(y.data(), 1, 4, {GGMLType::F32, y.data(), 1, 4}, nullptr, y.data() + 1, 1, nullptr),
                 tp::Error);
}

// matmul_multi: each product bitwise as its own matmul call, fused (same K and type, small M; a chunk of tiles
// may span two products) or not (different K, large M, residual activations), pre-packed or not, any pool size.
TEST(Matmul, MultiEqualsSeparateCallsBitwise) {
    IsaGuard guard;
    tp::ThreadPool p1(1), p2(2), p3(3);
    struct Case {
        int64_t M, N0, N1, N2, K0, K2;
        bool residual;
    };
    const std::vector<Case> cases = {{10, 2816 / 4, 2816 / 4, 300, 1024, 1024, false},
                                     {3, 100, 33, 517, 256, 256, false},
                                     {10, 64, 200, 96, 512, 256, false},   // third K differs: not fused
                                     {100, 64, 80, 48, 256, 256, false},   // large M: not fused
                                     {10, 64, 128, 40, 256, 256, true}};   // residual activations: not fused
    for (Isa isa : supported_isas()) {
        tp::set_active_isa(isa);
        for (GGMLType t : kTypes) {
            uint32_t seed = 300;
            for (const Case& c : cases) {
                std::mt19937 rng(seed++);
                const int64_t ks[3] = {c.K0, c.K0, c.K2}, ns[3] = {c.N0, c.N1, c.N2};
                const int64_t ldx = std::max(c.K0, c.K2) + 3;
                const std::vector<float> x = randv(size_t(c.M * ldx), rng);
                std::vector<Weights> w;
                std::vector<std::vector<float>> bias;
                for (int i = 0; i < 3; ++i) {
                    w.push_back(make_weights(t, ns[i], ks[i], rng));
                    bias.push_back(randv(size_t(ns[i]), rng));
                }
                for (bool packed : {false, true}) {
                    if (packed)
                        for (Weights& wi : w) wi.packed = tp::pack_weights(wi.ref(), &p2);
                    std::vector<std::vector<float>> want(3);
                    std::vector<tp::WeightRef> refs(3);
                    for (int i = 0; i < 3; ++i) {
                        refs[i] = packed ? w[size_t(i)].packed_ref() : w[size_t(i)].ref();
                        refs[i].residual_activations = c.residual;
                        want[size_t(i)].assign(size_t(c.M * (ns[i] + 1)), kSentinel);
                        tp::matmul(x.data(), c.M, ldx, refs[size_t(i)], i == 1 ? nullptr : bias[size_t(i)].data(),
                                   want[size_t(i)].data(), ns[i] + 1, &p2);
                    }
                    for (tp::ThreadPool* pool : {static_cast<tp::ThreadPool*>(nullptr), &p1, &p2, &p3}) {
                        std::vector<std::vector<float>> got(3);
                        tp::MatmulTarget targets[3];
                        for (int i = 0; i < 3; ++i) {
                            got[size_t(i)].assign(size_t(c.M * (ns[i] + 1)), kSentinel);
                            targets[i] = {refs[size_t(i)], i == 1 ? nullptr : bias[size_t(i)].data(),
                                          got[size_t(i)].data(), ns[i] + 1};
                        }
                        tp::matmul_multi(x.data(), c.M, ldx, targets, 3, pool);
                        for (int i = 0; i < 3; ++i)
                            ASSERT_EQ(0, std::memcmp(got[size_t(i)].data(), want[size_t(i)].data(),
                                                     got[size_t(i)].size() * sizeof(float)))
                                << describe(isa, t, c.M, ns[i], ks[i], i != 1) << " product " << i
                                << (packed ? " pre-packed" : "") << " with "
                                << (pool ? pool->size() : 0) << " threads";
                    }
                }
            }
        }
    }
}

TEST(Matmul, ScalarAndSimdF32AgreeWithinTolerance) {
    IsaGuard guard;
    const Problem p = make_problem(GGMLType::F32, 77, 130, 300, true, 0, 0, 42);
    tp::set_active_isa(Isa::Scalar);
    const std::vector<float> ys = run(p, nullptr);
    const double eps = std::numeric_limits<float>::epsilon();
    for (Isa isa : supported_isas()) {
        tp::set_active_isa(isa);
        const std::vector<float> y = run(p, nullptr);
        for (int64_t m = 0; m < p.M; ++m)
            for (int64_t n = 0; n < p.N; ++n) {
                double mag = std::fabs(p.bias[size_t(n)]);
                for (int64_t k = 0; k < p.K; ++k)
                    mag += std::fabs(double(p.x[size_t(m * p.K + k)]) * p.w.deq[size_t(n * p.K + k)]);
                ASSERT_NEAR(y[size_t(m * p.N + n)], ys[size_t(m * p.N + n)], 2.0 * (p.K + 1) * eps * mag)
                    << tp::isa_name(isa) << " m=" << m << " n=" << n;
            }
    }
}

TEST(Matmul, ZeroSizes) {
    IsaGuard guard;
    for (Isa isa : supported_isas()) {
        tp::set_active_isa(isa);
        std::vector<float> x(8, 1.0f), bias = {1.5f, -2.0f, 3.0f}, y(6, kSentinel);
        float w = 0;
        // K = 0: y = bias (or 0).
        tp::matmul(x.data(), 2, 0, {GGMLType::F32, &w, 3, 0}, bias.data(), y.data(), 3, nullptr);
        EXPECT_EQ(y, (std::vector<float>{1.5f, -2.0f, 3.0f, 1.5f, -2.0f, 3.0f}));
        tp::matmul(x.data(), 2, 0, {GGMLType::F32, &w, 3, 0}, nullptr, y.data(), 3, nullptr);
        EXPECT_EQ(y, std::vector<float>(6, 0.0f));
        // M = 0 or N = 0: nothing written.
        std::fill(y.begin(), y.end(), kSentinel);
        tp::matmul(x.data(), 0, 4, {GGMLType::F32, x.data(), 2, 4}, nullptr, y.data(), 2, nullptr);
        tp::matmul(x.data(), 2, 4, {GGMLType::F32, x.data(), 0, 4}, nullptr, y.data(), 2, nullptr);
        EXPECT_EQ(y, std::vector<float>(6, kSentinel));
    }
}

TEST(Matmul, RejectsBadArguments) {
    std::vector<float> x(64 * 64, 1.0f), y(64 * 64);
    std::vector<uint8_t> w(64 * 64 * 4);
    // Block type with K not a multiple of 32.
    EXPECT_THROW(tp::matmul(x.data(), 2, 48, {GGMLType::Q8_0, w.data(), 4, 48}, nullptr, y.data(), 4, nullptr),
                 tp::Error);
    // Types without kernels.
    EXPECT_THROW(tp::matmul(x.data(), 2, 256, {GGMLType::Q4_K, w.data(), 4, 256}, nullptr, y.data(), 4, nullptr),
                 tp::Error);
    // Strides shorter than rows.
    EXPECT_THROW(tp::matmul(x.data(), 2, 31, {GGMLType::F32, w.data(), 4, 32}, nullptr, y.data(), 4, nullptr),
                 tp::Error);
    EXPECT_THROW(tp::matmul(x.data(), 2, 32, {GGMLType::F32, w.data(), 4, 32}, nullptr, y.data(), 3, nullptr),
                 tp::Error);
    EXPECT_THROW(tp::matmul(x.data(), -1, 32, {GGMLType::F32, w.data(), 4, 32}, nullptr, y.data(), 4, nullptr),
                 tp::Error);
    EXPECT_THROW(tp::matmul(x.data(), 2, 32, {GGMLType::F32, nullptr, 4, 32}, nullptr, y.data(), 4, nullptr),
                 tp::Error);
}

TEST(Matmul, LargeValuesAndCancellation) {
    // Rows that cancel exactly: the f32 paths must give small results, never garbage.
    IsaGuard guard;
    for (Isa isa : supported_isas()) {
        tp::set_active_isa(isa);
        for (int64_t M : {int64_t(3), int64_t(40)}) {
            const int64_t K = 64, N = 20;
            std::vector<float> x(size_t(M * K)), w(size_t(N * K)), y(size_t(M * N));
            for (int64_t i = 0; i < M * K; ++i) x[size_t(i)] = (i % 2 ? 0x1p60f : -0x1p60f);
            for (int64_t i = 0; i < N * K; ++i) w[size_t(i)] = 0x1p40f;
            tp::matmul(x.data(), M, K, {GGMLType::F32, w.data(), N, K}, nullptr, y.data(), N, nullptr);
            for (float v : y) EXPECT_EQ(v, 0.0f) << tp::isa_name(isa);  // products are powers of two: every partial sum is exact
        }
    }
}

}  // namespace

namespace {

float bits_f(uint32_t u) {
    float f;
    std::memcpy(&f, &u, 4);
    return f;
}

TEST(ComputeFormats, RoundBf16IsNearestEvenWithSubnormalsFlushed) {
    EXPECT_EQ(tp::round_bf16(1.0f), 0x3F80);
    EXPECT_EQ(tp::round_bf16(-2.0f), 0xC000);
    EXPECT_EQ(tp::round_bf16(bits_f(0x3F808000u)), 0x3F80);  // tie, even stays
    EXPECT_EQ(tp::round_bf16(bits_f(0x3F818000u)), 0x3F82);  // tie, odd rounds up
    EXPECT_EQ(tp::round_bf16(bits_f(0x3F808001u)), 0x3F81);
    EXPECT_EQ(tp::round_bf16(bits_f(0x7F7FFFFFu)), 0x7F80);  // FLT_MAX rounds to inf
    EXPECT_EQ(tp::round_bf16(bits_f(0x007FFFFFu)), 0x0000);  // subnormal -> 0 (not up to the smallest normal)
    EXPECT_EQ(tp::round_bf16(bits_f(0x807FFFFFu)), 0x8000);
    EXPECT_EQ(tp::round_bf16(bits_f(0x7F800001u)) & 0x7FC0, 0x7FC0);  // signalling NaN -> quiet NaN
    EXPECT_EQ(tp::round_bf16(INFINITY), 0x7F80);
}

TEST(ComputeFormats, ActivationBlockQuantisation) {
    float x[32];
    int8_t q[32];
    float d;
    for (int i = 0; i < 32; ++i) x[i] = 0.25f * float(i - 16);
    int s = tp::quantize_act_block(x, q, &d);
    EXPECT_EQ(d, 4.0f / 127.0f);
    EXPECT_EQ(q[0], -127);  // -4 is the largest magnitude
    EXPECT_EQ(q[16], 0);
    int sum = 0;
    for (int i = 0; i < 32; ++i) {
        sum += q[i];
        EXPECT_LE(std::fabs(q[i] * d - x[i]), 0.5f * d * 1.0001f) << i;
    }
    EXPECT_EQ(s, sum);
    for (float& v : x) v = 0.0f;
    EXPECT_EQ(tp::quantize_act_block(x, q, &d), 0);
    EXPECT_EQ(d, 0.0f);
    x[5] = NAN;
    EXPECT_EQ(tp::quantize_act_block(x, q, &d), 0);
    EXPECT_TRUE(std::isnan(d));
    x[5] = INFINITY;
    tp::quantize_act_block(x, q, &d);
    EXPECT_TRUE(std::isnan(d));
    x[5] = 1e-38f;  // smaller than 127 x the smallest normal: counts as zero
    EXPECT_EQ(tp::quantize_act_block(x, q, &d), 0);
    EXPECT_EQ(d, 0.0f);
}

// Non-finite activations give non-finite outputs on every ISA (never a finite garbage value), and a non-finite row
// does not disturb the others.
TEST(ComputeFormats, NonFiniteActivationsPropagate) {
    IsaGuard guard;
    for (Isa isa : supported_isas()) {
        tp::set_active_isa(isa);
        for (GGMLType t : kTypes) {
            for (int64_t M : {int64_t(3), int64_t(70)}) {
                Problem p = make_problem(t, M, 40, 96, true, 0, 0, 5);
                p.x[size_t(1 * p.ldx + 40)] = NAN;
                const std::vector<float> y = run(p, nullptr);
                for (int64_t n = 0; n < p.N; ++n) {
                    EXPECT_FALSE(std::isfinite(y[size_t(1 * p.ldy + n)])) << tp::isa_name(isa) << " "
                                                                           << tp::ggml_type_name(t) << " M=" << M;
                    EXPECT_TRUE(std::isfinite(y[size_t(0 * p.ldy + n)]));
                    EXPECT_TRUE(std::isfinite(y[size_t(2 * p.ldy + n)]));
                }
            }
        }
    }
}

// BF16 and int8: every ISA and both paths give the reference's bits, so also each other's; here over shapes that
// cross every tile edge of every ISA with one problem per shape.
TEST(ComputeFormats, ExactFormatsAgreeAcrossIsas) {
    IsaGuard guard;
    const std::vector<std::array<int64_t, 3>> shapes = {{1, 40, 64}, {7, 33, 96}, {10, 100, 320}, {13, 70, 2048},
                                                        {49, 65, 576}, {130, 47, 256}};
    for (GGMLType t : {GGMLType::BF16, GGMLType::Q8_0, GGMLType::Q4_0}) {
        uint32_t seed = 900;
        for (const auto& s : shapes) {
            const Problem p = make_problem(t, s[0], s[1], s[2], true, 2, 1, seed++);
            tp::set_active_isa(Isa::Scalar);
            const std::vector<float> y0 = run(p, nullptr);
            for (Isa isa : supported_isas()) {
                tp::set_active_isa(isa);
                const std::vector<float> y = run(p, nullptr);
                ASSERT_EQ(0, std::memcmp(y.data(), y0.data(), y.size() * sizeof(float)))
                    << tp::isa_name(isa) << " vs scalar: " << describe(isa, t, s[0], s[1], s[2], true);
            }
        }
    }
}

// Residual int8 activations (kernels/kernels.h): bitwise equal to matmul_ref's construction on every ISA, for any
// thread count, pre-packed or not; bias added once.
TEST(ComputeFormats, ResidualActivationsMatchReferenceOnEveryIsaAndThreadCount) {
    IsaGuard guard;
    tp::ThreadPool pool2(2);
    const std::vector<std::array<int64_t, 3>> shapes = {{1, 40, 64}, {10, 100, 320}, {49, 65, 576}, {130, 47, 256}};
    for (GGMLType t : {GGMLType::Q8_0, GGMLType::Q4_0}) {
        uint32_t seed = 1300;
        for (const auto& s : shapes) {
            Problem p = make_problem(t, s[0], s[1], s[2], true, 3, 2, seed++);
            p.w.packed = tp::pack_weights(p.w.ref(), nullptr);
            tp::WeightRef w = p.w.ref(), wp = p.w.packed_ref();
            w.residual_activations = wp.residual_activations = true;
            std::vector<float> want(size_t(p.M * p.ldy), kSentinel);
            tp::matmul_ref(p.x.data(), p.M, p.ldx, w, p.bias.data(), want.data(), p.ldy);
            std::vector<float> once(size_t(p.M * p.ldy), kSentinel);  // the plain int8 product differs
            tp::matmul_ref(p.x.data(), p.M, p.ldx, p.w.ref(), p.bias.data(), once.data(), p.ldy);
            EXPECT_NE(0, std::memcmp(want.data(), once.data(), want.size() * sizeof(float)));
            for (Isa isa : supported_isas()) {
                tp::set_active_isa(isa);
                for (tp::ThreadPool* pool : {static_cast<tp::ThreadPool*>(nullptr), &pool2})
                    for (const tp::WeightRef* ref : {&w, &wp}) {
                        std::vector<float> y(size_t(p.M * p.ldy), kSentinel);
                        tp::matmul(p.x.data(), p.M, p.ldx, *ref, p.bias.data(), y.data(), p.ldy, pool);
                        ASSERT_EQ(0, std::memcmp(y.data(), want.data(), y.size() * sizeof(float)))
                            << describe(isa, t, s[0], s[1], s[2], true) << (pool ? " 2 threads" : " 1 thread")
                            << (ref == &wp ? " packed" : "");
                    }
            }
        }
    }
}

// The point of the two passes: against the exact product with the same (dequantised) weights, on heavy-tailed
// activations (an outlier per block sets its scale, as after GELU), the residual product is more than 100x closer
// than one int8 pass (measured: 1.6 vs 0.005; f32 activations 0.0002). What remains is the residual's own rounding,
// at most 1 / 508 of the first pass's step (16 bits of the block's largest value).
TEST(ComputeFormats, ResidualActivationsAreNearlyF32Accurate) {
    std::mt19937 rng(77);
    const int64_t M = 10, N = 64, K = 2048;
    const Weights wq = make_weights(GGMLType::Q8_0, N, K, rng);
    std::vector<float> x = randv(size_t(M * K), rng, 0.1f);
    for (size_t i = 0; i < x.size(); i += 29) x[i] *= 40.0f;  // outliers set each block's scale
    std::vector<float> y8(size_t(M * N)), yr(size_t(M * N)), yf(size_t(M * N));
    tp::WeightRef w = wq.ref();
    tp::matmul(x.data(), M, K, w, nullptr, y8.data(), N, nullptr);
    w.residual_activations = true;
    tp::matmul(x.data(), M, K, w, nullptr, yr.data(), N, nullptr);
    const tp::WeightRef wf{GGMLType::F32, wq.deq.data(), N, K};
    tp::matmul(x.data(), M, K, wf, nullptr, yf.data(), N, nullptr);
    double e8 = 0, er = 0, ef = 0;
    for (int64_t m = 0; m < M; ++m)
        for (int64_t n = 0; n < N; ++n) {
            double exact = 0;
            for (int64_t k = 0; k < K; ++k) exact += double(x[size_t(m * K + k)]) * wq.deq[size_t(n * K + k)];
            const size_t i = size_t(m * N + n);
            e8 = std::max(e8, std::fabs(y8[i] - exact));
            er = std::max(er, std::fabs(yr[i] - exact));
            ef = std::max(ef, std::fabs(yf[i] - exact));
        }
    std::printf("max |error| against the exact product: one int8 pass %.3g, two passes %.3g, f32 %.3g\n", e8, er, ef);
    EXPECT_LT(er * 100, e8);
    EXPECT_LT(ef, er);  // not f32: the residual's own rounding remains
}

TEST(ComputeFormats, ActivationBlockResidual) {
    std::mt19937 rng(5);
    std::vector<float> x = randv(32, rng), r(32);
    int8_t q[32];
    float d;
    tp::quantize_act_block(x.data(), q, &d);
    tp::act_block_residual(x.data(), r.data());
    for (int i = 0; i < 32; ++i) {
        EXPECT_EQ(r[size_t(i)], x[size_t(i)] - d * float(q[i])) << i;
        EXPECT_LE(std::fabs(r[size_t(i)]), 0.5f * d * 1.0001f) << i;
    }
    std::vector<float> tiny(32, 1e-37f);  // d = 0: the residual is x itself
    tp::act_block_residual(tiny.data(), r.data());
    EXPECT_EQ(r[0], 1e-37f);
    x[3] = std::numeric_limits<float>::infinity();
    tp::act_block_residual(x.data(), r.data());
    for (int i = 0; i < 32; ++i) EXPECT_TRUE(std::isnan(r[size_t(i)])) << i;
}

TEST(PackedWeights, LayoutSizesAndErrors) {
    std::mt19937 rng(3);
    const Weights w = make_weights(GGMLType::Q8_0, 37, 96, rng);
    auto pw = tp::pack_weights(w.ref(), nullptr);
    ASSERT_TRUE(pw);
    EXPECT_EQ(pw->rows(), 37);
    EXPECT_EQ(pw->cols(), 96);
    EXPECT_EQ(reinterpret_cast<uintptr_t>(pw->data()) % 64, 0u);
    EXPECT_EQ(pw->panel_bytes(), size_t(1088 + 576));  // 3 blocks: one record of two, one of one
    EXPECT_EQ(pw->bytes(), 3 * pw->panel_bytes());      // 37 columns -> 3 panels of 16
    const Weights h = make_weights(GGMLType::F16, 4, 8, rng);
    EXPECT_FALSE(tp::pack_weights(h.ref(), nullptr));  // f16 is widened per call
    // Panels of another matrix are refused.
    const Weights w2 = make_weights(GGMLType::Q8_0, 36, 96, rng);
    std::vector<float> x(96), y(40);
    tp::WeightRef bad = w2.ref();
    bad.packed = pw.get();
    EXPECT_THROW(tp::matmul(x.data(), 1, 96, bad, nullptr, y.data(), 40, nullptr), tp::Error);
}

}  // namespace

// ---- vector ops (kernels/vecops.h): every ISA against the plain reference ----

namespace {

TEST(VecOps, SoftmaxMatchesReferenceOnEveryIsa) {
    IsaGuard guard;
    std::mt19937 rng(21);
    for (int64_t n : {int64_t(1), int64_t(3), int64_t(16), int64_t(17), int64_t(144), int64_t(1000)}) {
        std::vector<float> x = randv(size_t(n), rng, 4.0f);
        x[0] = -200.0f;  // far below the max: exp underflows to (nearly) zero
        std::vector<float> ref = x;
        tp::softmax_ref(ref.data(), n);
        for (Isa isa : supported_isas()) {
            tp::set_active_isa(isa);
            std::vector<float> y = x;
            tp::softmax_inplace(y.data(), n);
            double sum = 0.0;
            for (int64_t i = 0; i < n; ++i) {
                sum += y[size_t(i)];
                EXPECT_NEAR(y[size_t(i)], ref[size_t(i)], 4e-7 * ref[size_t(i)] + 1e-37)
                    << tp::isa_name(isa) << " n=" << n << " i=" << i;
            }
            EXPECT_NEAR(sum, 1.0, 1e-5) << tp::isa_name(isa);
            std::vector<float> y2 = x;
            tp::softmax_inplace(y2.data(), n);
            EXPECT_EQ(0, std::memcmp(y.data(), y2.data(), y.size() * 4)) << "not deterministic";
        }
    }
}

TEST(VecOps, GeluMatchesReferenceOnEveryIsa) {
    IsaGuard guard;
    std::vector<float> x;
    for (float v = -12.0f; v <= 12.0f; v += 0.0137f) x.push_back(v);
    x.push_back(0.0f);
    x.push_back(-0.0f);
    x.push_back(1e-30f);
    std::vector<float> ref = x;
    tp::gelu_erf_ref(ref.data(), int64_t(ref.size()));
    for (size_t i = 0; i < x.size(); ++i)  // the reference itself is GELU within the erf approximation's error
        ASSERT_NEAR(ref[i], 0.5 * x[i] * (1.0 + std::erf(x[i] / std::sqrt(2.0))), 5e-7 * std::fabs(x[i]) + 1e-7) << x[i];
    for (Isa isa : supported_isas()) {
        tp::set_active_isa(isa);
        std::vector<float> y = x;
        tp::gelu_erf_inplace(y.data(), int64_t(y.size()));
        for (size_t i = 0; i < x.size(); ++i)  // the SIMD polynomials fuse multiply-adds: a few ulp apart
            ASSERT_NEAR(y[i], ref[i], 5e-7 * std::fabs(x[i]) + 1e-12) << tp::isa_name(isa) << " x=" << x[i];
    }
}

TEST(VecOps, LayerNormMatchesReferenceOnEveryIsa) {
    IsaGuard guard;
    std::mt19937 rng(22);
    for (int64_t dim : {int64_t(1), int64_t(7), int64_t(16), int64_t(33), int64_t(256), int64_t(1030)}) {
        const int64_t rows = 5;
        std::vector<float> x = randv(size_t(rows * dim), rng, 3.0f), w = randv(size_t(dim), rng),
                           b = randv(size_t(dim), rng);
        for (float& v : x) v += 10.0f;  // a large mean: the two-pass variance must handle it
        for (bool affine : {false, true}) {
            std::vector<float> ref(x.size());
            tp::layer_norm_rows_ref(x.data(), ref.data(), rows, dim, affine ? w.data() : nullptr,
                                    affine ? b.data() : nullptr, 1e-5);
            for (Isa isa : supported_isas()) {
                tp::set_active_isa(isa);
                std::vector<float> y = x;  // in place
                tp::layer_norm_rows(y.data(), y.data(), rows, dim, affine ? w.data() : nullptr,
                                    affine ? b.data() : nullptr, 1e-5);
                for (size_t i = 0; i < y.size(); ++i)  // double statistics: at most one f32 rounding apart
                    ASSERT_NEAR(y[i], ref[i], 1.2e-7 * std::fabs(ref[i]) + 1e-30)
                        << tp::isa_name(isa) << " dim=" << dim << " i=" << i;
            }
        }
    }
}

TEST(VecOps, RmsNormMatchesReferenceOnEveryIsa) {
    IsaGuard guard;
    std::mt19937 rng(24);
    for (int64_t dim : {int64_t(1), int64_t(7), int64_t(16), int64_t(33), int64_t(64), int64_t(1030)}) {
        const int64_t rows = 5;
        std::vector<float> x = randv(size_t(rows * dim), rng, 3.0f), w = randv(size_t(dim), rng);
        for (bool weighted : {false, true}) {
            std::vector<float> ref(x.size());
            tp::rms_norm_rows_ref(x.data(), ref.data(), rows, dim, weighted ? w.data() : nullptr, 1e-6);
            for (int64_t r = 0; r < rows; ++r) {  // the reference is the RMS norm, computed independently in double
                double ss = 0;
                for (int64_t i = 0; i < dim; ++i) ss += double(x[size_t(r * dim + i)]) * x[size_t(r * dim + i)];
                const double inv = 1.0 / std::sqrt(ss / double(dim) + 1e-6);
                for (int64_t i = 0; i < dim; ++i) {
                    const double want = x[size_t(r * dim + i)] * inv * (weighted ? w[size_t(i)] : 1.0f);
                    ASSERT_NEAR(ref[size_t(r * dim + i)], want, 6e-8 * std::fabs(want) + 1e-30);
                }
            }
            for (Isa isa : supported_isas()) {
                tp::set_active_isa(isa);
                std::vector<float> y = x;  // in place
                tp::rms_norm_rows(y.data(), y.data(), rows, dim, weighted ? w.data() : nullptr, 1e-6);
                for (size_t i = 0; i < y.size(); ++i)  // double statistics: at most one f32 rounding apart
                    ASSERT_NEAR(y[i], ref[i], 1.2e-7 * std::fabs(ref[i]) + 1e-30)
                        << tp::isa_name(isa) << " dim=" << dim << " i=" << i;
                std::vector<float> y2(x.size());
                tp::rms_norm_rows(x.data(), y2.data(), rows, dim, weighted ? w.data() : nullptr, 1e-6);
                EXPECT_EQ(0, std::memcmp(y.data(), y2.data(), y.size() * 4)) << "in place differs, or not deterministic";
            }
        }
    }
}

TEST(VecOps, SiluMulMatchesReferenceOnEveryIsa) {
    IsaGuard guard;
    std::vector<float> g, u;
    std::mt19937 rng(25);
    for (float v = -95.0f; v <= 95.0f; v += 0.0173f) g.push_back(v);
    for (float v : {0.0f, -0.0f, 1e-30f, -1e-30f, 88.0f, -88.0f, 1e30f}) g.push_back(v);
    u = randv(g.size(), rng, 2.0f);
    std::vector<float> ref = g;
    tp::silu_mul_ref(ref.data(), u.data(), int64_t(ref.size()));
    for (size_t i = 0; i < g.size(); ++i)  // the reference is x sigmoid(x) u
        ASSERT_NEAR(ref[i], double(g[i]) / (1.0 + std::exp(-double(g[i]))) * u[i], 2.5e-7 * std::fabs(ref[i]) + 1e-30)
            << g[i];
    for (Isa isa : supported_isas()) {
        tp::set_active_isa(isa);
        for (int64_t n : {int64_t(1), int64_t(5), int64_t(16), int64_t(23), int64_t(g.size())}) {
            std::vector<float> y(g.begin(), g.begin() + n);
            tp::silu_mul_inplace(y.data(), u.data(), n);
            // exp within 2 ulp, then a division and a product: a few ulp apart (below -87.3 the SIMD exp saturates
            // where std::exp overflows: -3.9e-37 instead of -0)
            for (int64_t i = 0; i < n; ++i)
                ASSERT_NEAR(y[size_t(i)], ref[size_t(i)], 6e-7 * std::fabs(ref[size_t(i)]) + 1e-30)
                    << tp::isa_name(isa) << " g=" << g[size_t(i)];
        }
    }
}

TEST(VecOps, DepthwiseConvMatchesReferenceOnEveryIsa) {
    IsaGuard guard;
    std::mt19937 rng(23);
    for (const auto& s : std::vector<std::array<int, 3>>{{1, 1, 1}, {3, 2, 5}, {7, 7, 16}, {5, 6, 37}, {4, 3, 256}}) {
        const int H = s[0], W = s[1], C = s[2];
        const std::vector<float> x = randv(size_t(H) * W * C, rng), w = randv(size_t(C) * 9, rng),
                                 b = randv(size_t(C), rng);
        std::vector<float> ref(x.size());
        tp::dwconv3x3_ref(x.data(), H, W, C, w.data(), b.data(), ref.data());
        for (Isa isa : supported_isas()) {
            tp::set_active_isa(isa);
            std::vector<float> y(x.size(), kSentinel);
            tp::dwconv3x3(x.data(), H, W, C, w.data(), b.data(), y.data());
            for (int h = 0; h < H; ++h)
                for (int v = 0; v < W; ++v)
                    for (int c = 0; c < C; ++c) {
                        double mag = std::fabs(b[size_t(c)]);
                        for (int ky = 0; ky < 3; ++ky)
                            for (int kx = 0; kx < 3; ++kx) {
                                const int iy = h + ky - 1, ix = v + kx - 1;
                                if (iy >= 0 && iy < H && ix >= 0 && ix < W)
                                    mag += std::fabs(double(w[size_t(c) * 9 + ky * 3 + kx]) *
                                                     x[(size_t(iy) * W + ix) * C + c]);
                            }
                        const size_t i = (size_t(h) * W + v) * C + c;
                        ASSERT_NEAR(y[i], ref[i], 20 * 1.2e-7 * mag) << tp::isa_name(isa) << " " << H << "x" << W
                                                                     << "x" << C << " at " << i;
                    }
        }
    }
}

}  // namespace
