// AVX2 + FMA selector kernels (compiled with -mavx2 -mfma -mf16c, see CMakeLists.txt); see kernels/selector_kernels.h.
// Called only when active_isa() is AVX2. File-local code only (see the header's note on inline functions).
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"  // GCC bug 105593 in its own intrinsics headers
#pragma GCC diagnostic ignored "-Wuninitialized"
#include <immintrin.h>

#include "kernels/selector_kernels.h"

namespace tp {
namespace kern {
namespace {

// Lane-enable masks for maskload: lanes [0, n) on.
inline __m256i mask_epi32(int64_t n) {
    const __m256i idx = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
    return _mm256_cmpgt_epi32(_mm256_set1_epi32(static_cast<int>(n < 8 ? (n < 0 ? 0 : n) : 8)), idx);
}
inline __m256i mask_epi64(int64_t n) {
    const __m256i idx = _mm256_setr_epi64x(0, 1, 2, 3);
    return _mm256_cmpgt_epi64(_mm256_set1_epi64x(n < 4 ? (n < 0 ? 0 : n) : 4), idx);
}

inline double hsum_pd(__m256d v) {  // 4 -> 2 -> 1
    const __m128d a2 = _mm_add_pd(_mm256_castpd256_pd128(v), _mm256_extractf128_pd(v, 1));
    return _mm_cvtsd_f64(_mm_add_sd(a2, _mm_unpackhi_pd(a2, a2)));
}
inline float hsum_ps(__m256 v) {  // 8 -> 4 -> 2 -> 1
    const __m128 a4 = _mm_add_ps(_mm256_castps256_ps128(v), _mm256_extractf128_ps(v, 1));
    const __m128 a2 = _mm_add_ps(a4, _mm_movehl_ps(a4, a4));
    return _mm_cvtss_f32(_mm_add_ss(a2, _mm_movehdup_ps(a2)));
}

// RA x RB tile of double dot products: lane l takes d = l mod 4, FMA in d order, then hsum_pd. Full chunks use
// plain loads, the tail a masked one (zeros beyond D add nothing); both are written out in one function so the
// accumulators stay in registers.
template <int RA, int RB>
void dot_tile_f64(const double* a, const double* b, int64_t D, double* out, int64_t ldo) {
    __m256d acc[RA][RB];
    for (int r = 0; r < RA; ++r)
        for (int k = 0; k < RB; ++k) acc[r][k] = _mm256_setzero_pd();
    int64_t d = 0;
    for (; d + 4 <= D; d += 4) {
        __m256d x[RA];
        for (int r = 0; r < RA; ++r) x[r] = _mm256_loadu_pd(a + r * D + d);
        for (int k = 0; k < RB; ++k) {
            const __m256d y = _mm256_loadu_pd(b + k * D + d);
            for (int r = 0; r < RA; ++r) acc[r][k] = _mm256_fmadd_pd(x[r], y, acc[r][k]);
        }
    }
    if (d < D) {
        const __m256i m = mask_epi64(D - d);
        __m256d x[RA];
        for (int r = 0; r < RA; ++r) x[r] = _mm256_maskload_pd(a + r * D + d, m);
        for (int k = 0; k < RB; ++k) {
            const __m256d y = _mm256_maskload_pd(b + k * D + d, m);
            for (int r = 0; r < RA; ++r) acc[r][k] = _mm256_fmadd_pd(x[r], y, acc[r][k]);
        }
    }
    for (int r = 0; r < RA; ++r)
        for (int k = 0; k < RB; ++k) out[r * ldo + k] = hsum_pd(acc[r][k]);
}

void dot_f64_avx2(const double* a, int64_t na, const double* b, int64_t nb, int64_t D, double* out, int64_t ldo) {
    int64_t r = 0;
    for (; r + 2 <= na; r += 2) {
        int64_t k = 0;
        for (; k + 3 <= nb; k += 3) dot_tile_f64<2, 3>(a + r * D, b + k * D, D, out + r * ldo + k, ldo);
        for (; k < nb; ++k) dot_tile_f64<2, 1>(a + r * D, b + k * D, D, out + r * ldo + k, ldo);
    }
    for (; r < na; ++r)
        for (int64_t k = 0; k < nb; ++k) dot_tile_f64<1, 1>(a + r * D, b + k * D, D, out + r * ldo + k, ldo);
}

// q[r][d] = sum_k e[r][k] g[k][d]: four partial sums (k mod 4) per element, FMA in k order, then
// (p0 + p1) + (p2 + p3). RB weight rows share each load of g. Full 8-float chunks use plain loads, the tail a masked
// one; both in one function so the accumulators stay in registers.
template <int RB>
void weighted_rows(const float* e, int64_t n, const float* g, int64_t D, float* q) {
    int64_t d = 0;
    for (; d < D; d += 8) {
        const bool tail = d + 8 > D;
        const __m256i m = mask_epi32(D - d);
        __m256 p[RB][4];
        for (int r = 0; r < RB; ++r)
            for (int l = 0; l < 4; ++l) p[r][l] = _mm256_setzero_ps();
        int64_t k = 0;
        if (!tail) {
            for (; k + 4 <= n; k += 4)
                for (int l = 0; l < 4; ++l) {
                    const __m256 gv = _mm256_loadu_ps(g + (k + l) * D + d);
                    for (int r = 0; r < RB; ++r) p[r][l] = _mm256_fmadd_ps(_mm256_set1_ps(e[r * n + k + l]), gv, p[r][l]);
                }
        } else {
            for (; k + 4 <= n; k += 4)
                for (int l = 0; l < 4; ++l) {
                    const __m256 gv = _mm256_maskload_ps(g + (k + l) * D + d, m);
                    for (int r = 0; r < RB; ++r) p[r][l] = _mm256_fmadd_ps(_mm256_set1_ps(e[r * n + k + l]), gv, p[r][l]);
                }
        }
        for (int l = 0; l < 3; ++l)
            if (k + l < n) {
                const __m256 gv = _mm256_maskload_ps(g + (k + l) * D + d, m);
                for (int r = 0; r < RB; ++r) p[r][l] = _mm256_fmadd_ps(_mm256_set1_ps(e[r * n + k + l]), gv, p[r][l]);
            }
        for (int r = 0; r < RB; ++r)
            _mm256_maskstore_ps(q + r * D + d, m,
                                _mm256_add_ps(_mm256_add_ps(p[r][0], p[r][1]), _mm256_add_ps(p[r][2], p[r][3])));
    }
}

void weighted_sum_f32_avx2(const float* e, int64_t ne, const float* g, int64_t n, int64_t D, float* q) {
    int64_t r = 0;
    for (; r + 2 <= ne; r += 2) weighted_rows<2>(e + r * n, n, g, D, q + r * D);
    for (; r < ne; ++r) weighted_rows<1>(e + r * n, n, g, D, q + r * D);
}

// RQ x RH tile of f32 dot products: lane l takes d = l mod 8, FMA in d order, then hsum_ps.
template <int RQ, int RH>
void score_tile(const float* q, const float* h, int64_t D, float* s, int64_t lds) {
    __m256 acc[RQ][RH];
    for (int r = 0; r < RQ; ++r)
        for (int j = 0; j < RH; ++j) acc[r][j] = _mm256_setzero_ps();
    int64_t d = 0;
    for (; d + 8 <= D; d += 8) {
        __m256 x[RQ];
        for (int r = 0; r < RQ; ++r) x[r] = _mm256_loadu_ps(q + r * D + d);
        for (int j = 0; j < RH; ++j) {
            const __m256 y = _mm256_loadu_ps(h + j * D + d);
            for (int r = 0; r < RQ; ++r) acc[r][j] = _mm256_fmadd_ps(x[r], y, acc[r][j]);
        }
    }
    if (d < D) {
        const __m256i m = mask_epi32(D - d);
        __m256 x[RQ];
        for (int r = 0; r < RQ; ++r) x[r] = _mm256_maskload_ps(q + r * D + d, m);
        for (int j = 0; j < RH; ++j) {
            const __m256 y = _mm256_maskload_ps(h + j * D + d, m);
            for (int r = 0; r < RQ; ++r) acc[r][j] = _mm256_fmadd_ps(x[r], y, acc[r][j]);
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

void scores_f32_avx2(const float* q, int64_t nq, const float* h, int64_t nh, int64_t D, float* s, int64_t lds) {
    int64_t r = 0;
    for (; r + 2 <= nq; r += 2) score_rows<2>(q + r * D, h, nh, D, s + r * lds, lds);
    for (; r < nq; ++r) score_rows<1>(q + r * D, h, nh, D, s + r * lds, lds);
}

// A lane takes ceil(D / 8) FMAs, then 3 tree levels; a partial sum takes ceil(n / 4) FMAs, then 2 levels.
int64_t scores_depth_avx2(int64_t D) { return (D + 7) / 8 + 3; }
int64_t weighted_sum_depth_avx2(int64_t n) { return (n + 3) / 4 + 2; }

}  // namespace

const SelectorKernels kSelectorKernelsAvx2 = {"avx2", dot_f64_avx2, weighted_sum_f32_avx2, scores_f32_avx2,
                                              scores_depth_avx2, weighted_sum_depth_avx2};

}  // namespace kern
}  // namespace tp
