// Portable (baseline x86-64, no FMA) selector kernels and the per-ISA dispatch; see kernels/selector_kernels.h.
// No FMA in this file: the compiler cannot contract a * b + c here, so every product is rounded on its own and the
// depths below count it.
#include "kernels/selector_kernels.h"

#include "base/error.h"

namespace tp {
namespace kern {
namespace {

void dot_f64_scalar(const double* a, int64_t na, const double* b, int64_t nb, int64_t D, double* out, int64_t ldo) {
    for (int64_t r = 0; r < na; ++r)
        for (int64_t k = 0; k < nb; ++k) {
            const double* x = a + r * D;
            const double* y = b + k * D;
            double acc[4] = {0, 0, 0, 0};
            int64_t d = 0;
            for (; d + 4 <= D; d += 4)
                for (int l = 0; l < 4; ++l) acc[l] += x[d + l] * y[d + l];
            for (int l = 0; d < D; ++d, ++l) acc[l] += x[d] * y[d];
            out[r * ldo + k] = (acc[0] + acc[1]) + (acc[2] + acc[3]);
        }
}

// Four partial sums (k mod 4), combined as (p0 + p1) + (p2 + p3).
void weighted_sum_f32_scalar(const float* e, int64_t ne, const float* g, int64_t n, int64_t D, float* q) {
    for (int64_t r = 0; r < ne; ++r)
        for (int64_t d = 0; d < D; ++d) {
            float p[4] = {0.f, 0.f, 0.f, 0.f};
            for (int64_t k = 0; k < n; ++k) p[k & 3] += e[r * n + k] * g[k * D + d];
            q[r * D + d] = (p[0] + p[1]) + (p[2] + p[3]);
        }
}

// Eight lane sums (lane l takes d = l mod 8), reduced as a fixed tree.
float dot8(const float* x, const float* y, int64_t D) {
    float acc[8] = {0, 0, 0, 0, 0, 0, 0, 0};
    int64_t d = 0;
    for (; d + 8 <= D; d += 8)
        for (int l = 0; l < 8; ++l) acc[l] += x[d + l] * y[d + l];
    for (int l = 0; d < D; ++d, ++l) acc[l] += x[d] * y[d];
    return ((acc[0] + acc[4]) + (acc[2] + acc[6])) + ((acc[1] + acc[5]) + (acc[3] + acc[7]));
}

void scores_f32_scalar(const float* q, int64_t nq, const float* h, int64_t nh, int64_t D, float* s, int64_t lds) {
    for (int64_t r = 0; r < nq; ++r)
        for (int64_t j = 0; j < nh; ++j) s[r * lds + j] = dot8(q + r * D, h + j * D, D);
}

// A lane takes ceil(D / 8) rounded products and as many additions, then 3 tree levels.
int64_t scores_depth_scalar(int64_t D) { return (D + 7) / 8 + 1 + 3; }
int64_t weighted_sum_depth_scalar(int64_t n) { return (n + 3) / 4 + 1 + 2; }

}  // namespace

const SelectorKernels kSelectorKernelsScalar = {"scalar", dot_f64_scalar, weighted_sum_f32_scalar, scores_f32_scalar,
                                                scores_depth_scalar, weighted_sum_depth_scalar};

}  // namespace kern

const SelectorKernels& selector_kernels(Isa isa) {
    if (!isa_supported(isa)) fail("selector_kernels(", isa_name(isa), "): this CPU lacks it");
    // The ISA levels are a ladder: AVX512_VNNI and AVX512_BF16 use the AVX-512 selector kernels.
    if (int(isa) >= int(Isa::AVX512)) return kern::kSelectorKernelsAvx512;
    if (isa == Isa::AVX2) return kern::kSelectorKernelsAvx2;
    return kern::kSelectorKernelsScalar;
}

const SelectorKernels& selector_kernels() { return selector_kernels(active_isa()); }

}  // namespace tp
