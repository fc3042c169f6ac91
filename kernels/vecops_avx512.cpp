// AVX-512 versions of kernels/vecops.h (compiled with the _avx512 flags; called when active_isa() >= AVX512).
// No standard-library templates here (see kernels/vecops_internal.h).
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"
#pragma GCC diagnostic ignored "-Wuninitialized"
#include <immintrin.h>

#include <cmath>

#include "kernels/vecops_internal.h"

namespace tp {
namespace kern {
namespace {

inline __mmask16 tail_mask(int64_t n) { return n >= 16 ? __mmask16(0xFFFF) : __mmask16((1u << n) - 1u); }

// exp(x) for x >= -87.33 (below: 0), x <= 88.37: n = round(x log2 e), r = x - n ln 2 (two-part ln 2), Cephes' expf
// polynomial, times 2^n.
inline __m512 exp_ps(__m512 x) {
    const __mmask16 keep = _mm512_cmp_ps_mask(x, _mm512_set1_ps(-87.3365f), _CMP_GE_OQ);
    x = _mm512_min_ps(_mm512_max_ps(x, _mm512_set1_ps(-87.3365f)), _mm512_set1_ps(88.3762f));
    const __m512 n = _mm512_roundscale_ps(_mm512_mul_ps(x, _mm512_set1_ps(1.44269504088896341f)),
                                          _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC);
    __m512 r = _mm512_fnmadd_ps(n, _mm512_set1_ps(0.693359375f), x);
    r = _mm512_fnmadd_ps(n, _mm512_set1_ps(-2.12194440e-4f), r);
    __m512 p = _mm512_set1_ps(1.9875691500e-4f);
    p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(1.3981999507e-3f));
    p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(8.3334519073e-3f));
    p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(4.1665795894e-2f));
    p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(1.6666665459e-1f));
    p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(5.0000001201e-1f));
    p = _mm512_fmadd_ps(p, _mm512_mul_ps(r, r), _mm512_add_ps(r, _mm512_set1_ps(1.0f)));
    return _mm512_maskz_mov_ps(keep, _mm512_scalef_ps(p, n));
}

void softmax(float* x, int64_t n) {
    __m512 mv = _mm512_set1_ps(-INFINITY);
    int64_t i = 0;
    for (; i + 16 <= n; i += 16) mv = _mm512_max_ps(mv, _mm512_loadu_ps(x + i));
    if (i < n) mv = _mm512_mask_max_ps(mv, tail_mask(n - i), mv, _mm512_maskz_loadu_ps(tail_mask(n - i), x + i));
    const __m512 mx = _mm512_set1_ps(_mm512_reduce_max_ps(mv));
    __m512d s0 = _mm512_setzero_pd(), s1 = _mm512_setzero_pd();
    for (i = 0; i < n; i += 16) {
        const __mmask16 m = tail_mask(n - i);
        const __m512 e = _mm512_maskz_mov_ps(m, exp_ps(_mm512_sub_ps(_mm512_maskz_loadu_ps(m, x + i), mx)));
        _mm512_mask_storeu_ps(x + i, m, e);
        s0 = _mm512_add_pd(s0, _mm512_cvtps_pd(_mm512_castps512_ps256(e)));
        s1 = _mm512_add_pd(s1, _mm512_cvtps_pd(_mm256_castpd_ps(_mm512_extractf64x4_pd(_mm512_castps_pd(e), 1))));
    }
    const __m512 inv = _mm512_set1_ps(static_cast<float>(1.0 / _mm512_reduce_add_pd(_mm512_add_pd(s0, s1))));
    for (i = 0; i < n; i += 16) {
        const __mmask16 m = tail_mask(n - i);
        _mm512_mask_storeu_ps(x + i, m, _mm512_mul_ps(_mm512_maskz_loadu_ps(m, x + i), inv));
    }
}

inline __m512 erf_ps(__m512 a) {
    const __m512 x = _mm512_max_ps(_mm512_min_ps(a, _mm512_set1_ps(4.0f)), _mm512_set1_ps(-4.0f));
    const __m512 x2 = _mm512_mul_ps(x, x);
    __m512 p = _mm512_fmadd_ps(x2, _mm512_set1_ps(-2.72614225801306e-10f), _mm512_set1_ps(2.77068142495902e-08f));
    p = _mm512_fmadd_ps(x2, p, _mm512_set1_ps(-2.10102402082508e-06f));
    p = _mm512_fmadd_ps(x2, p, _mm512_set1_ps(-5.69250639462346e-05f));
    p = _mm512_fmadd_ps(x2, p, _mm512_set1_ps(-7.34990630326855e-04f));
    p = _mm512_fmadd_ps(x2, p, _mm512_set1_ps(-2.95459980854025e-03f));
    p = _mm512_fmadd_ps(x2, p, _mm512_set1_ps(-1.60960333262415e-02f));
    p = _mm512_mul_ps(x, p);
    __m512 q = _mm512_fmadd_ps(x2, _mm512_set1_ps(-1.45660718464996e-05f), _mm512_set1_ps(-2.13374055278905e-04f));
    q = _mm512_fmadd_ps(x2, q, _mm512_set1_ps(-1.68282697438203e-03f));
    q = _mm512_fmadd_ps(x2, q, _mm512_set1_ps(-7.37332916720468e-03f));
    q = _mm512_fmadd_ps(x2, q, _mm512_set1_ps(-1.42647390514189e-02f));
    return _mm512_div_ps(p, q);
}

void gelu(float* x, int64_t n) {
    const __m512 half = _mm512_set1_ps(0.5f), one = _mm512_set1_ps(1.0f), s = _mm512_set1_ps(0.70710678118654752f);
    for (int64_t i = 0; i < n; i += 16) {
        const __mmask16 m = tail_mask(n - i);
        const __m512 v = _mm512_maskz_loadu_ps(m, x + i);
        const __m512 e = erf_ps(_mm512_mul_ps(v, s));
        _mm512_mask_storeu_ps(x + i, m, _mm512_mul_ps(_mm512_mul_ps(half, v), _mm512_add_ps(one, e)));
    }
}

inline __m512d lo_pd(__m512 v) { return _mm512_cvtps_pd(_mm512_castps512_ps256(v)); }
inline __m512d hi_pd(__m512 v) {
    return _mm512_cvtps_pd(_mm256_castpd_ps(_mm512_extractf64x4_pd(_mm512_castps_pd(v), 1)));
}

void layer_norm(const float* x, float* y, int64_t rows, int64_t dim, const float* w, const float* b, double eps) {
    for (int64_t r = 0; r < rows; ++r) {
        const float* xr = x + r * dim;
        float* yr = y + r * dim;
        __m512d s0 = _mm512_setzero_pd(), s1 = _mm512_setzero_pd();
        for (int64_t i = 0; i < dim; i += 16) {
            const __m512 v = _mm512_maskz_loadu_ps(tail_mask(dim - i), xr + i);
            s0 = _mm512_add_pd(s0, lo_pd(v));
            s1 = _mm512_add_pd(s1, hi_pd(v));
        }
        const double mean = _mm512_reduce_add_pd(_mm512_add_pd(s0, s1)) / double(dim);
        const __m512d mv = _mm512_set1_pd(mean);
        s0 = s1 = _mm512_setzero_pd();
        for (int64_t i = 0; i < dim; i += 16) {
            const __mmask16 m = tail_mask(dim - i);
            const __m512 v = _mm512_maskz_loadu_ps(m, xr + i);
            const __m512d d0 = _mm512_maskz_sub_pd(__mmask8(m), lo_pd(v), mv);
            const __m512d d1 = _mm512_maskz_sub_pd(__mmask8(m >> 8), hi_pd(v), mv);
            s0 = _mm512_fmadd_pd(d0, d0, s0);
            s1 = _mm512_fmadd_pd(d1, d1, s1);
        }
        const double var = _mm512_reduce_add_pd(_mm512_add_pd(s0, s1)) / double(dim);
        const __m512d inv = _mm512_set1_pd(1.0 / std::sqrt(var + eps));
        for (int64_t i = 0; i < dim; i += 16) {
            const __mmask16 m = tail_mask(dim - i);
            const __m512 v = _mm512_maskz_loadu_ps(m, xr + i);
            __m512d o0 = _mm512_mul_pd(_mm512_sub_pd(lo_pd(v), mv), inv);
            __m512d o1 = _mm512_mul_pd(_mm512_sub_pd(hi_pd(v), mv), inv);
            if (w) {
                const __m512 wv = _mm512_maskz_loadu_ps(m, w + i);
                o0 = _mm512_mul_pd(o0, lo_pd(wv));
                o1 = _mm512_mul_pd(o1, hi_pd(wv));
            }
            if (b) {
                const __m512 bv = _mm512_maskz_loadu_ps(m, b + i);
                o0 = _mm512_add_pd(o0, lo_pd(bv));
                o1 = _mm512_add_pd(o1, hi_pd(bv));
            }
            const __m512 o = _mm512_insertf32x8(_mm512_castps256_ps512(_mm512_cvtpd_ps(o0)), _mm512_cvtpd_ps(o1), 1);
            _mm512_mask_storeu_ps(yr + i, m, o);
        }
    }
}

void rms_norm(const float* x, float* y, int64_t rows, int64_t dim, const float* w, double eps) {
    for (int64_t r = 0; r < rows; ++r) {
        const float* xr = x + r * dim;
        float* yr = y + r * dim;
        __m512d s0 = _mm512_setzero_pd(), s1 = _mm512_setzero_pd();
        for (int64_t i = 0; i < dim; i += 16) {
            const __m512 v = _mm512_maskz_loadu_ps(tail_mask(dim - i), xr + i);  // masked lanes read as 0
            const __m512d v0 = lo_pd(v), v1 = hi_pd(v);
            s0 = _mm512_fmadd_pd(v0, v0, s0);  // the square of a float is exact in double: fma = mul then add
            s1 = _mm512_fmadd_pd(v1, v1, s1);
        }
        const double ss = _mm512_reduce_add_pd(_mm512_add_pd(s0, s1));
        const __m512d inv = _mm512_set1_pd(1.0 / std::sqrt(ss / double(dim) + eps));
        for (int64_t i = 0; i < dim; i += 16) {
            const __mmask16 m = tail_mask(dim - i);
            const __m512 v = _mm512_maskz_loadu_ps(m, xr + i);
            __m512d o0 = _mm512_mul_pd(lo_pd(v), inv), o1 = _mm512_mul_pd(hi_pd(v), inv);
            if (w) {
                const __m512 wv = _mm512_maskz_loadu_ps(m, w + i);
                o0 = _mm512_mul_pd(o0, lo_pd(wv));
                o1 = _mm512_mul_pd(o1, hi_pd(wv));
            }
            const __m512 o = _mm512_insertf32x8(_mm512_castps256_ps512(_mm512_cvtpd_ps(o0)), _mm512_cvtpd_ps(o1), 1);
            _mm512_mask_storeu_ps(yr + i, m, o);
        }
    }
}

void silu_mul(float* g, const float* u, int64_t n) {
    const __m512 one = _mm512_set1_ps(1.0f);
    for (int64_t i = 0; i < n; i += 16) {
        const __mmask16 m = tail_mask(n - i);
        const __m512 v = _mm512_maskz_loadu_ps(m, g + i);
        const __m512 s = _mm512_div_ps(v, _mm512_add_ps(one, exp_ps(_mm512_sub_ps(_mm512_setzero_ps(), v))));
        _mm512_mask_storeu_ps(g + i, m, _mm512_mul_ps(s, _mm512_maskz_loadu_ps(m, u + i)));
    }
}

constexpr int kMaxDwChannels = 4096;

void dwconv(const float* x, int H, int W, int C, const float* w, const float* b, float* y) {
    if (C > kMaxDwChannels) {
        // Not reached by the model (C <= 2048); keeps the stack table bounded.
        kVecScalar.dwconv(x, H, W, C, w, b, y);
        return;
    }
    alignas(64) float wt[9 * kMaxDwChannels];  // taps-major: wt[t * C + c] = w[c * 9 + t]
    for (int c = 0; c < C; ++c)
        for (int t = 0; t < 9; ++t) wt[t * C + c] = w[c * 9 + t];
    for (int h = 0; h < H; ++h)
        for (int wx = 0; wx < W; ++wx) {
            float* out = y + (size_t(h) * W + wx) * C;
            for (int c = 0; c < C; c += 16) {
                const __mmask16 m = tail_mask(C - c);
                __m512 acc = _mm512_maskz_loadu_ps(m, b + c);
                for (int ky = 0; ky < 3; ++ky) {
                    const int iy = h + ky - 1;
                    if (iy < 0 || iy >= H) continue;
                    for (int kx = 0; kx < 3; ++kx) {
                        const int ix = wx + kx - 1;
                        if (ix < 0 || ix >= W) continue;
                        const float* in = x + (size_t(iy) * W + ix) * C + c;
                        acc = _mm512_fmadd_ps(_mm512_maskz_loadu_ps(m, wt + (ky * 3 + kx) * C + c),
                                              _mm512_maskz_loadu_ps(m, in), acc);
                    }
                }
                _mm512_mask_storeu_ps(out + c, m, acc);
            }
        }
}

}  // namespace

extern const VecKernels kVecAvx512 = {&softmax, &gelu, &layer_norm, &dwconv, &rms_norm, &silu_mul};

}  // namespace kern
}  // namespace tp
