// AVX-512 selector kernels (compiled with the -mavx512* flags of CMakeLists.txt); see kernels/selector_kernels.h.
// Called only when active_isa() is AVX512. File-local code only (see the header's note on inline functions).
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"  // GCC bug 105593 in its own intrinsics headers
#pragma GCC diagnostic ignored "-Wuninitialized"
#include <immintrin.h>

#include "kernels/selector_kernels.h"

namespace tp {
namespace kern {
namespace {

inline __mmask8 mask8(int64_t n) { return n >= 8 ? __mmask8(0xFF) : __mmask8((1u << n) - 1u); }
inline __mmask16 mask16(int64_t n) { return n >= 16 ? __mmask16(0xFFFF) : __mmask16((1u << n) - 1u); }

// Fixed-order horizontal sums (halving tree: 8 -> 4 -> 2 -> 1 lanes for doubles, 16 -> ... -> 1 for floats).
inline double hsum_pd(__m512d v) {
    const __m256d a4 = _mm256_add_pd(_mm512_castpd512_pd256(v), _mm512_extractf64x4_pd(v, 1));
    const __m128d a2 = _mm_add_pd(_mm256_castpd256_pd128(a4), _mm256_extractf128_pd(a4, 1));
    return _mm_cvtsd_f64(_mm_add_sd(a2, _mm_unpackhi_pd(a2, a2)));
}
inline float hsum_ps(__m512 v) {
    const __m256 a8 = _mm256_add_ps(_mm512_castps512_ps256(v),
                                    _mm256_castpd_ps(_mm512_extractf64x4_pd(_mm512_castps_pd(v), 1)));
    const __m128 a4 = _mm_add_ps(_mm256_castps256_ps128(a8), _mm256_extractf128_ps(a8, 1));
    const __m128 a2 = _mm_add_ps(a4, _mm_movehl_ps(a4, a4));
    return _mm_cvtss_f32(_mm_add_ss(a2, _mm_movehdup_ps(a2)));
}

// RA x RB tile of double dot products: lane l takes d = l mod 8, FMA in d order, then hsum_pd. (Main loop and
// masked tail are written out in one function so the accumulators stay in registers.)
template <int RA, int RB>
void dot_tile_f64(const double* a, const double* b, int64_t D, double* out, int64_t ldo) {
    __m512d acc[RA][RB];
    for (int r = 0; r < RA; ++r)
        for (int k = 0; k < RB; ++k) acc[r][k] = _mm512_setzero_pd();
    int64_t d = 0;
    for (; d + 8 <= D; d += 8) {
        __m512d x[RA];
        for (int r = 0; r < RA; ++r) x[r] = _mm512_loadu_pd(a + r * D + d);
        for (int k = 0; k < RB; ++k) {
            const __m512d y = _mm512_loadu_pd(b + k * D + d);
            for (int r = 0; r < RA; ++r) acc[r][k] = _mm512_fmadd_pd(x[r], y, acc[r][k]);
        }
    }
    if (d < D) {
        const __mmask8 m = mask8(D - d);
        __m512d x[RA];
        for (int r = 0; r < RA; ++r) x[r] = _mm512_maskz_loadu_pd(m, a + r * D + d);
        for (int k = 0; k < RB; ++k) {
            const __m512d y = _mm512_maskz_loadu_pd(m, b + k * D + d);
            for (int r = 0; r < RA; ++r) acc[r][k] = _mm512_fmadd_pd(x[r], y, acc[r][k]);
        }
    }
    for (int r = 0; r < RA; ++r)
        for (int k = 0; k < RB; ++k) out[r * ldo + k] = hsum_pd(acc[r][k]);
}

void dot_f64_avx512(const double* a, int64_t na, const double* b, int64_t nb, int64_t D, double* out, int64_t ldo) {
    int64_t r = 0;
    for (; r + 4 <= na; r += 4) {
        int64_t k = 0;
        for (; k + 4 <= nb; k += 4) dot_tile_f64<4, 4>(a + r * D, b + k * D, D, out + r * ldo + k, ldo);
        for (; k + 2 <= nb; k += 2) dot_tile_f64<4, 2>(a + r * D, b + k * D, D, out + r * ldo + k, ldo);
        for (; k < nb; ++k) dot_tile_f64<4, 1>(a + r * D, b + k * D, D, out + r * ldo + k, ldo);
    }
    for (; r < na; ++r) {
        int64_t k = 0;
        for (; k + 4 <= nb; k += 4) dot_tile_f64<1, 4>(a + r * D, b + k * D, D, out + r * ldo + k, ldo);
        for (; k < nb; ++k) dot_tile_f64<1, 1>(a + r * D, b + k * D, D, out + r * ldo + k, ldo);
    }
}

// q[r][d] = sum_k e[r][k] g[k][d]: four partial sums (k mod 4) per element, FMA in k order, then
// (p0 + p1) + (p2 + p3). RB weight rows share each load of g (16 independent FMA chains for RB = 4).
template <int RB>
void weighted_rows(const float* e, int64_t n, const float* g, int64_t D, float* q) {
    for (int64_t d = 0; d < D; d += 16) {
        const __mmask16 m = mask16(D - d);
        __m512 p[RB][4];
        for (int r = 0; r < RB; ++r)
            for (int l = 0; l < 4; ++l) p[r][l] = _mm512_setzero_ps();
        int64_t k = 0;
        for (; k + 4 <= n; k += 4)
            for (int l = 0; l < 4; ++l) {
                const __m512 gv = _mm512_maskz_loadu_ps(m, g + (k + l) * D + d);
                for (int r = 0; r < RB; ++r) p[r][l] = _mm512_fmadd_ps(_mm512_set1_ps(e[r * n + k + l]), gv, p[r][l]);
            }
        for (int l = 0; l < 3; ++l)
            if (k + l < n) {
                const __m512 gv = _mm512_maskz_loadu_ps(m, g + (k + l) * D + d);
                for (int r = 0; r < RB; ++r) p[r][l] = _mm512_fmadd_ps(_mm512_set1_ps(e[r * n + k + l]), gv, p[r][l]);
            }
        for (int r = 0; r < RB; ++r)
            _mm512_mask_storeu_ps(q + r * D + d, m,
                                  _mm512_add_ps(_mm512_add_ps(p[r][0], p[r][1]), _mm512_add_ps(p[r][2], p[r][3])));
    }
}

void weighted_sum_f32_avx512(const float* e, int64_t ne, const float* g, int64_t n, int64_t D, float* q) {
    int64_t r = 0;
    for (; r + 4 <= ne; r += 4) weighted_rows<4>(e + r * n, n, g, D, q + r * D);
    for (; r < ne; ++r) weighted_rows<1>(e + r * n, n, g, D, q + r * D);
}

// RQ x RH tile of f32 dot products: lane l takes d = l mod 16, FMA in d order, then hsum_ps.
template <int RQ, int RH>
void score_tile(const float* q, const float* h, int64_t D, float* s, int64_t lds) {
    __m512 acc[RQ][RH];
    for (int r = 0; r < RQ; ++r)
        for (int j = 0; j < RH; ++j) acc[r][j] = _mm512_setzero_ps();
    int64_t d = 0;
    for (; d + 16 <= D; d += 16) {
        __m512 x[RQ];
        for (int r = 0; r < RQ; ++r) x[r] = _mm512_loadu_ps(q + r * D + d);
        for (int j = 0; j < RH; ++j) {
            const __m512 y = _mm512_loadu_ps(h + j * D + d);
            for (int r = 0; r < RQ; ++r) acc[r][j] = _mm512_fmadd_ps(x[r], y, acc[r][j]);
        }
    }
    if (d < D) {
        const __mmask16 m = mask16(D - d);
        __m512 x[RQ];
        for (int r = 0; r < RQ; ++r) x[r] = _mm512_maskz_loadu_ps(m, q + r * D + d);
        for (int j = 0; j < RH; ++j) {
            const __m512 y = _mm512_maskz_loadu_ps(m, h + j * D + d);
            for (int r = 0; r < RQ; ++r) acc[r][j] = _mm512_fmadd_ps(x[r], y, acc[r][j]);
        }
    }
    for (int r = 0; r < RQ; ++r)
        for (int j = 0; j < RH; ++j) s[r * lds + j] = hsum_ps(acc[r][j]);
}

template <int RQ>
void score_rows(const float* q, const float* h, int64_t nh, int64_t D, float* s, int64_t lds) {
    int64_t j = 0;
    for (; j + 4 <= nh; j += 4) score_tile<RQ, 4>(q, h + j * D, D, s + j, lds);
    for (; j < nh; ++j) score_tile<RQ, 1>(q, h + j * D, D, s + j, lds);
}

void scores_f32_avx512(const float* q, int64_t nq, const float* h, int64_t nh, int64_t D, float* s, int64_t lds) {
    int64_t r = 0;
    for (; r + 4 <= nq; r += 4) score_rows<4>(q + r * D, h, nh, D, s + r * lds, lds);
    for (; r < nq; ++r) score_rows<1>(q + r * D, h, nh, D, s + r * lds, lds);
}

// A lane takes ceil(D / 16) FMAs, then 4 tree levels; a partial sum takes ceil(n / 4) FMAs, then 2 levels.
int64_t scores_depth_avx512(int64_t D) { return (D + 15) / 16 + 4; }
int64_t weighted_sum_depth_avx512(int64_t n) { return (n + 3) / 4 + 2; }

}  // namespace

const SelectorKernels kSelectorKernelsAvx512 = {"avx512", dot_f64_avx512, weighted_sum_f32_avx512, scores_f32_avx512,
                                                scores_depth_avx512, weighted_sum_depth_avx512};

}  // namespace kern
}  // namespace tp
