// AVX2 + FMA versions of kernels/vecops.h (compiled with the _avx2 flags; called when active_isa() is AVX2).
// Same algorithms as kernels/vecops_avx512.cpp with 8 lanes. No standard-library templates here.
#include <immintrin.h>

#include <cmath>

#include "kernels/vecops_internal.h"

namespace tp {
namespace kern {
namespace {

inline __m256i tail_mask(int64_t n) {
    const __m256i iota = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
    return _mm256_cmpgt_epi32(_mm256_set1_epi32(int(n < 0 ? 0 : n > 8 ? 8 : n)), iota);
}
inline __m256 loadm(const float* p, int64_t n) { return n >= 8 ? _mm256_loadu_ps(p) : _mm256_maskload_ps(p, tail_mask(n)); }
inline void storem(float* p, int64_t n, __m256 v) {
    if (n >= 8) _mm256_storeu_ps(p, v);
    else _mm256_maskstore_ps(p, tail_mask(n), v);
}

// exp(x) for x >= -87.33 (below: 0), x <= 88.3: as kernels/vecops_avx512.cpp, 2^n built in the exponent bits.
inline __m256 exp_ps(__m256 x) {
    const __m256 keep = _mm256_cmp_ps(x, _mm256_set1_ps(-87.3365f), _CMP_GE_OQ);
    x = _mm256_min_ps(_mm256_max_ps(x, _mm256_set1_ps(-87.3365f)), _mm256_set1_ps(88.3f));
    const __m256 n = _mm256_round_ps(_mm256_mul_ps(x, _mm256_set1_ps(1.44269504088896341f)),
                                     _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC);
    __m256 r = _mm256_fnmadd_ps(n, _mm256_set1_ps(0.693359375f), x);
    r = _mm256_fnmadd_ps(n, _mm256_set1_ps(-2.12194440e-4f), r);
    __m256 p = _mm256_set1_ps(1.9875691500e-4f);
    p = _mm256_fmadd_ps(p, r, _mm256_set1_ps(1.3981999507e-3f));
    p = _mm256_fmadd_ps(p, r, _mm256_set1_ps(8.3334519073e-3f));
    p = _mm256_fmadd_ps(p, r, _mm256_set1_ps(4.1665795894e-2f));
    p = _mm256_fmadd_ps(p, r, _mm256_set1_ps(1.6666665459e-1f));
    p = _mm256_fmadd_ps(p, r, _mm256_set1_ps(5.0000001201e-1f));
    p = _mm256_fmadd_ps(p, _mm256_mul_ps(r, r), _mm256_add_ps(r, _mm256_set1_ps(1.0f)));
    const __m256i e = _mm256_slli_epi32(_mm256_add_epi32(_mm256_cvtps_epi32(n), _mm256_set1_epi32(127)), 23);
    return _mm256_and_ps(keep, _mm256_mul_ps(p, _mm256_castsi256_ps(e)));
}

inline float hmax(__m256 v) {
    __m128 m = _mm_max_ps(_mm256_castps256_ps128(v), _mm256_extractf128_ps(v, 1));
    m = _mm_max_ps(m, _mm_movehl_ps(m, m));
    m = _mm_max_ss(m, _mm_shuffle_ps(m, m, 1));
    return _mm_cvtss_f32(m);
}
inline double hsum(__m256d v) {
    __m128d s = _mm_add_pd(_mm256_castpd256_pd128(v), _mm256_extractf128_pd(v, 1));
    return _mm_cvtsd_f64(_mm_add_sd(s, _mm_unpackhi_pd(s, s)));
}

void softmax(float* x, int64_t n) {
    __m256 mv = _mm256_set1_ps(-INFINITY);
    for (int64_t i = 0; i < n; i += 8) {
        const __m256 v = loadm(x + i, n - i);
        mv = n - i >= 8 ? _mm256_max_ps(mv, v) : _mm256_blendv_ps(mv, _mm256_max_ps(mv, v), _mm256_castsi256_ps(tail_mask(n - i)));
    }
    const __m256 mx = _mm256_set1_ps(hmax(mv));
    __m256d s0 = _mm256_setzero_pd(), s1 = _mm256_setzero_pd();
    for (int64_t i = 0; i < n; i += 8) {
        const __m256 m = _mm256_castsi256_ps(tail_mask(n - i));
        const __m256 e = _mm256_and_ps(m, exp_ps(_mm256_sub_ps(loadm(x + i, n - i), mx)));
        storem(x + i, n - i, e);
        s0 = _mm256_add_pd(s0, _mm256_cvtps_pd(_mm256_castps256_ps128(e)));
        s1 = _mm256_add_pd(s1, _mm256_cvtps_pd(_mm256_extractf128_ps(e, 1)));
    }
    const __m256 inv = _mm256_set1_ps(static_cast<float>(1.0 / hsum(_mm256_add_pd(s0, s1))));
    for (int64_t i = 0; i < n; i += 8) storem(x + i, n - i, _mm256_mul_ps(loadm(x + i, n - i), inv));
}

inline __m256 erf_ps(__m256 a) {
    const __m256 x = _mm256_max_ps(_mm256_min_ps(a, _mm256_set1_ps(4.0f)), _mm256_set1_ps(-4.0f));
    const __m256 x2 = _mm256_mul_ps(x, x);
    __m256 p = _mm256_fmadd_ps(x2, _mm256_set1_ps(-2.72614225801306e-10f), _mm256_set1_ps(2.77068142495902e-08f));
    p = _mm256_fmadd_ps(x2, p, _mm256_set1_ps(-2.10102402082508e-06f));
    p = _mm256_fmadd_ps(x2, p, _mm256_set1_ps(-5.69250639462346e-05f));
    p = _mm256_fmadd_ps(x2, p, _mm256_set1_ps(-7.34990630326855e-04f));
    p = _mm256_fmadd_ps(x2, p, _mm256_set1_ps(-2.95459980854025e-03f));
    p = _mm256_fmadd_ps(x2, p, _mm256_set1_ps(-1.60960333262415e-02f));
    p = _mm256_mul_ps(x, p);
    __m256 q = _mm256_fmadd_ps(x2, _mm256_set1_ps(-1.45660718464996e-05f), _mm256_set1_ps(-2.13374055278905e-04f));
    q = _mm256_fmadd_ps(x2, q, _mm256_set1_ps(-1.68282697438203e-03f));
    q = _mm256_fmadd_ps(x2, q, _mm256_set1_ps(-7.37332916720468e-03f));
    q = _mm256_fmadd_ps(x2, q, _mm256_set1_ps(-1.42647390514189e-02f));
    return _mm256_div_ps(p, q);
}

void gelu(float* x, int64_t n) {
    const __m256 half = _mm256_set1_ps(0.5f), one = _mm256_set1_ps(1.0f), s = _mm256_set1_ps(0.70710678118654752f);
    for (int64_t i = 0; i < n; i += 8) {
        const __m256 v = loadm(x + i, n - i);
        storem(x + i, n - i, _mm256_mul_ps(_mm256_mul_ps(half, v), _mm256_add_ps(one, erf_ps(_mm256_mul_ps(v, s)))));
    }
}

void layer_norm(const float* x, float* y, int64_t rows, int64_t dim, const float* w, const float* b, double eps) {
    for (int64_t r = 0; r < rows; ++r) {
        const float* xr = x + r * dim;
        float* yr = y + r * dim;
        __m256d s0 = _mm256_setzero_pd(), s1 = _mm256_setzero_pd();
        for (int64_t i = 0; i < dim; i += 8) {
            const __m256 v = loadm(xr + i, dim - i);  // masked lanes read as 0
            s0 = _mm256_add_pd(s0, _mm256_cvtps_pd(_mm256_castps256_ps128(v)));
            s1 = _mm256_add_pd(s1, _mm256_cvtps_pd(_mm256_extractf128_ps(v, 1)));
        }
        const double mean = hsum(_mm256_add_pd(s0, s1)) / double(dim);
        const __m256d mv = _mm256_set1_pd(mean);
        s0 = s1 = _mm256_setzero_pd();
        for (int64_t i = 0; i < dim; i += 8) {
            const __m256i m = tail_mask(dim - i);
            const __m256 v = loadm(xr + i, dim - i);
            const __m256d m0 = _mm256_castsi256_pd(_mm256_cvtepi32_epi64(_mm256_castsi256_si128(m)));
            const __m256d m1 = _mm256_castsi256_pd(_mm256_cvtepi32_epi64(_mm256_extracti128_si256(m, 1)));
            const __m256d d0 = _mm256_and_pd(m0, _mm256_sub_pd(_mm256_cvtps_pd(_mm256_castps256_ps128(v)), mv));
            const __m256d d1 = _mm256_and_pd(m1, _mm256_sub_pd(_mm256_cvtps_pd(_mm256_extractf128_ps(v, 1)), mv));
            s0 = _mm256_fmadd_pd(d0, d0, s0);
            s1 = _mm256_fmadd_pd(d1, d1, s1);
        }
        const double var = hsum(_mm256_add_pd(s0, s1)) / double(dim);
        const __m256d inv = _mm256_set1_pd(1.0 / std::sqrt(var + eps));
        for (int64_t i = 0; i < dim; i += 8) {
            const __m256 v = loadm(xr + i, dim - i);
            __m256d o0 = _mm256_mul_pd(_mm256_sub_pd(_mm256_cvtps_pd(_mm256_castps256_ps128(v)), mv), inv);
            __m256d o1 = _mm256_mul_pd(_mm256_sub_pd(_mm256_cvtps_pd(_mm256_extractf128_ps(v, 1)), mv), inv);
            if (w) {
                const __m256 wv = loadm(w + i, dim - i);
                o0 = _mm256_mul_pd(o0, _mm256_cvtps_pd(_mm256_castps256_ps128(wv)));
                o1 = _mm256_mul_pd(o1, _mm256_cvtps_pd(_mm256_extractf128_ps(wv, 1)));
            }
            if (b) {
                const __m256 bv = loadm(b + i, dim - i);
                o0 = _mm256_add_pd(o0, _mm256_cvtps_pd(_mm256_castps256_ps128(bv)));
                o1 = _mm256_add_pd(o1, _mm256_cvtps_pd(_mm256_extractf128_ps(bv, 1)));
            }
            storem(yr + i, dim - i, _mm256_insertf128_ps(_mm256_castps128_ps256(_mm256_cvtpd_ps(o0)), _mm256_cvtpd_ps(o1), 1));
        }
    }
}

void rms_norm(const float* x, float* y, int64_t rows, int64_t dim, const float* w, double eps) {
    for (int64_t r = 0; r < rows; ++r) {
        const float* xr = x + r * dim;
        float* yr = y + r * dim;
        __m256d s0 = _mm256_setzero_pd(), s1 = _mm256_setzero_pd();
        for (int64_t i = 0; i < dim; i += 8) {
            const __m256 v = loadm(xr + i, dim - i);  // masked lanes read as 0
            const __m256d v0 = _mm256_cvtps_pd(_mm256_castps256_ps128(v)), v1 = _mm256_cvtps_pd(_mm256_extractf128_ps(v, 1));
            s0 = _mm256_fmadd_pd(v0, v0, s0);  // the square of a float is exact in double: fma = mul then add
            s1 = _mm256_fmadd_pd(v1, v1, s1);
        }
        const double ss = hsum(_mm256_add_pd(s0, s1));
        const __m256d inv = _mm256_set1_pd(1.0 / std::sqrt(ss / double(dim) + eps));
        for (int64_t i = 0; i < dim; i += 8) {
            const __m256 v = loadm(xr + i, dim - i);
            __m256d o0 = _mm256_mul_pd(_mm256_cvtps_pd(_mm256_castps256_ps128(v)), inv);
            __m256d o1 = _mm256_mul_pd(_mm256_cvtps_pd(_mm256_extractf128_ps(v, 1)), inv);
            if (w) {
                const __m256 wv = loadm(w + i, dim - i);
                o0 = _mm256_mul_pd(o0, _mm256_cvtps_pd(_mm256_castps256_ps128(wv)));
                o1 = _mm256_mul_pd(o1, _mm256_cvtps_pd(_mm256_extractf128_ps(wv, 1)));
            }
            storem(yr + i, dim - i, _mm256_insertf128_ps(_mm256_castps128_ps256(_mm256_cvtpd_ps(o0)), _mm256_cvtpd_ps(o1), 1));
        }
    }
}

void silu_mul(float* g, const float* u, int64_t n) {
    const __m256 one = _mm256_set1_ps(1.0f);
    for (int64_t i = 0; i < n; i += 8) {
        const __m256 v = loadm(g + i, n - i);
        const __m256 s = _mm256_div_ps(v, _mm256_add_ps(one, exp_ps(_mm256_sub_ps(_mm256_setzero_ps(), v))));
        storem(g + i, n - i, _mm256_mul_ps(s, loadm(u + i, n - i)));
    }
}

constexpr int kMaxDwChannels = 4096;

void dwconv(const float* x, int H, int W, int C, const float* w, const float* b, float* y) {
    if (C > kMaxDwChannels) {
        kVecScalar.dwconv(x, H, W, C, w, b, y);
        return;
    }
    alignas(32) float wt[9 * kMaxDwChannels];  // taps-major: wt[t * C + c] = w[c * 9 + t]
    for (int c = 0; c < C; ++c)
        for (int t = 0; t < 9; ++t) wt[t * C + c] = w[c * 9 + t];
    for (int h = 0; h < H; ++h)
        for (int wx = 0; wx < W; ++wx) {
            float* out = y + (size_t(h) * W + wx) * C;
            for (int c = 0; c < C; c += 8) {
                __m256 acc = loadm(b + c, C - c);
                for (int ky = 0; ky < 3; ++ky) {
                    const int iy = h + ky - 1;
                    if (iy < 0 || iy >= H) continue;
                    for (int kx = 0; kx < 3; ++kx) {
                        const int ix = wx + kx - 1;
                        if (ix < 0 || ix >= W) continue;
                        const float* in = x + (size_t(iy) * W + ix) * C + c;
                        acc = _mm256_fmadd_ps(loadm(wt + (ky * 3 + kx) * C + c, C - c), loadm(in, C - c), acc);
                    }
                }
                storem(out + c, C - c, acc);
            }
        }
}

}  // namespace

extern const VecKernels kVecAvx2 = {&softmax, &gelu, &layer_norm, &dwconv, &rms_norm, &silu_mul};

}  // namespace kern
}  // namespace tp
