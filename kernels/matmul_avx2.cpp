// AVX2 + FMA + F16C matmul kernels (compiled with -mavx2 -mfma -mf16c, see CMakeLists.txt): micro-kernels, packing
// and dequantisation for the driver in kernels/matmul.cpp. Called only when the dispatcher chose Isa::AVX2. No
// standard-library templates here (see kernels/matmul_internal.h).
//
// Same algorithms as kernels/matmul_avx512.cpp with 8-lane vectors: the GEMM micro-kernel is a 6 x 16 register tile
// (12 ymm accumulators) over one panel, one FMA per (element, k) in k order, continued through y between K blocks,
// then + bias; small M uses 8-lane dot products (lane l takes k = l mod 8) and a fixed horizontal reduction.
#include <immintrin.h>

#include <cstring>

#include "kernels/matmul_internal.h"

namespace tp {
namespace kern {
namespace {

constexpr int MR = 6;
constexpr int NR = 16;
constexpr int KC = 256;
constexpr int NC = 512;


// Lanes [0, n) set (n clamped to 0..8), for maskload / maskstore.
inline __m256i tail_mask(int64_t n) {
    const __m256i iota = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
    return _mm256_cmpgt_epi32(_mm256_set1_epi32(int(n < 0 ? 0 : n > 8 ? 8 : n)), iota);
}

inline float bf16_bits_to_f32(uint16_t h) {
    const uint32_t u = uint32_t(h) << 16;
    float f;
    std::memcpy(&f, &u, 4);
    return f;
}

// Dequantises elements [k0, k0 + len) of one weight row to f32. Block types: k0 and len are multiples of 32.
void dequant_segment(GGMLType t, const uint8_t* row, int64_t k0, int64_t len, float* dst) {
    switch (t) {
        case GGMLType::F32: std::memcpy(dst, reinterpret_cast<const float*>(row) + k0, size_t(len) * 4); return;
        case GGMLType::F16: {
            const uint16_t* s = reinterpret_cast<const uint16_t*>(row) + k0;
            int64_t i = 0;
            for (; i + 8 <= len; i += 8)
                _mm256_storeu_ps(dst + i, _mm256_cvtph_ps(_mm_loadu_si128(reinterpret_cast<const __m128i*>(s + i))));
            for (; i < len; ++i) dst[i] = _cvtsh_ss(s[i]);
            return;
        }
        case GGMLType::BF16: {
            const uint16_t* s = reinterpret_cast<const uint16_t*>(row) + k0;
            int64_t i = 0;
            for (; i + 8 <= len; i += 8) {
                __m256i v = _mm256_cvtepu16_epi32(_mm_loadu_si128(reinterpret_cast<const __m128i*>(s + i)));
                _mm256_storeu_ps(dst + i, _mm256_castsi256_ps(_mm256_slli_epi32(v, 16)));
            }
            for (; i < len; ++i) dst[i] = bf16_bits_to_f32(s[i]);
            return;
        }
        case GGMLType::Q8_0: {
            const BlockQ8_0* b = reinterpret_cast<const BlockQ8_0*>(row) + k0 / QK8_0;
            const int64_t nb = len / QK8_0;
            for (int64_t i = 0; i < nb; ++i, dst += QK8_0) {
                const __m256 d = _mm256_set1_ps(_cvtsh_ss(b[i].d));
                for (int c = 0; c < 4; ++c) {
                    const __m128i q = _mm_loadl_epi64(reinterpret_cast<const __m128i*>(b[i].qs + 8 * c));
                    _mm256_storeu_ps(dst + 8 * c, _mm256_mul_ps(_mm256_cvtepi32_ps(_mm256_cvtepi8_epi32(q)), d));
                }
            }
            return;
        }
        case GGMLType::Q4_0: {
            const BlockQ4_0* b = reinterpret_cast<const BlockQ4_0*>(row) + k0 / QK4_0;
            const int64_t nb = len / QK4_0;
            const __m128i low = _mm_set1_epi8(0x0F);
            const __m256i eight = _mm256_set1_epi32(8);
            for (int64_t i = 0; i < nb; ++i, dst += QK4_0) {
                const __m256 d = _mm256_set1_ps(_cvtsh_ss(b[i].d));
                const __m128i q = _mm_loadu_si128(reinterpret_cast<const __m128i*>(b[i].qs));
                const __m128i lo = _mm_and_si128(q, low);
                const __m128i hi = _mm_and_si128(_mm_srli_epi16(q, 4), low);
                const __m128i parts[4] = {lo, _mm_srli_si128(lo, 8), hi, _mm_srli_si128(hi, 8)};
                for (int c = 0; c < 4; ++c) {
                    const __m256i v = _mm256_sub_epi32(_mm256_cvtepu8_epi32(parts[c]), eight);
                    _mm256_storeu_ps(dst + 8 * c, _mm256_mul_ps(_mm256_cvtepi32_ps(v), d));
                }
            }
            return;
        }
        default: return;  // the dispatcher rejects other types
    }
}

// dst[c * ld + r] = src[r][off + c] for an 8 x 8 block.
inline void transpose8(const float* const* src, int64_t off, float* dst, int64_t ld) {
    const __m256 r0 = _mm256_loadu_ps(src[0] + off), r1 = _mm256_loadu_ps(src[1] + off);
    const __m256 r2 = _mm256_loadu_ps(src[2] + off), r3 = _mm256_loadu_ps(src[3] + off);
    const __m256 r4 = _mm256_loadu_ps(src[4] + off), r5 = _mm256_loadu_ps(src[5] + off);
    const __m256 r6 = _mm256_loadu_ps(src[6] + off), r7 = _mm256_loadu_ps(src[7] + off);
    const __m256 t0 = _mm256_unpacklo_ps(r0, r1), t1 = _mm256_unpackhi_ps(r0, r1);
    const __m256 t2 = _mm256_unpacklo_ps(r2, r3), t3 = _mm256_unpackhi_ps(r2, r3);
    const __m256 t4 = _mm256_unpacklo_ps(r4, r5), t5 = _mm256_unpackhi_ps(r4, r5);
    const __m256 t6 = _mm256_unpacklo_ps(r6, r7), t7 = _mm256_unpackhi_ps(r6, r7);
    const __m256 s0 = _mm256_shuffle_ps(t0, t2, _MM_SHUFFLE(1, 0, 1, 0));
    const __m256 s1 = _mm256_shuffle_ps(t0, t2, _MM_SHUFFLE(3, 2, 3, 2));
    const __m256 s2 = _mm256_shuffle_ps(t1, t3, _MM_SHUFFLE(1, 0, 1, 0));
    const __m256 s3 = _mm256_shuffle_ps(t1, t3, _MM_SHUFFLE(3, 2, 3, 2));
    const __m256 s4 = _mm256_shuffle_ps(t4, t6, _MM_SHUFFLE(1, 0, 1, 0));
    const __m256 s5 = _mm256_shuffle_ps(t4, t6, _MM_SHUFFLE(3, 2, 3, 2));
    const __m256 s6 = _mm256_shuffle_ps(t5, t7, _MM_SHUFFLE(1, 0, 1, 0));
    const __m256 s7 = _mm256_shuffle_ps(t5, t7, _MM_SHUFFLE(3, 2, 3, 2));
    _mm256_storeu_ps(dst + 0 * ld, _mm256_permute2f128_ps(s0, s4, 0x20));
    _mm256_storeu_ps(dst + 1 * ld, _mm256_permute2f128_ps(s1, s5, 0x20));
    _mm256_storeu_ps(dst + 2 * ld, _mm256_permute2f128_ps(s2, s6, 0x20));
    _mm256_storeu_ps(dst + 3 * ld, _mm256_permute2f128_ps(s3, s7, 0x20));
    _mm256_storeu_ps(dst + 4 * ld, _mm256_permute2f128_ps(s0, s4, 0x31));
    _mm256_storeu_ps(dst + 5 * ld, _mm256_permute2f128_ps(s1, s5, 0x31));
    _mm256_storeu_ps(dst + 6 * ld, _mm256_permute2f128_ps(s2, s6, 0x31));
    _mm256_storeu_ps(dst + 7 * ld, _mm256_permute2f128_ps(s3, s7, 0x31));
}

void transpose_panel(const float* const* rows, int kc, float* dst) {
    int k = 0;
    for (; k + 8 <= kc; k += 8)
        for (int g = 0; g < NR; g += 8) transpose8(rows + g, k, dst + int64_t(k) * NR + g, NR);
    for (; k < kc; ++k)
        for (int j = 0; j < NR; ++j) dst[int64_t(k) * NR + j] = rows[j][k];
}

// ap[k * R + i] = x[i * ldx + k], i < R, k < kc.
void pack_a(int rows, const float* x, int64_t ldx, int kc, float* ap) {
    for (int i = 0; i < rows; ++i) {
        const float* xr = x + i * ldx;
        for (int k = 0; k < kc; ++k) ap[k * rows + i] = xr[k];
    }
}

inline void store_cols(float* c, int nv, __m256 v0, __m256 v1) {
    if (nv >= 16) {
        _mm256_storeu_ps(c, v0);
        _mm256_storeu_ps(c + 8, v1);
    } else {
        _mm256_maskstore_ps(c, tail_mask(nv), v0);
        _mm256_maskstore_ps(c + 8, tail_mask(nv - 8), v1);
    }
}

inline __m256 load_lo(const float* c, int nv) { return nv >= 8 ? _mm256_loadu_ps(c) : _mm256_maskload_ps(c, tail_mask(nv)); }
inline __m256 load_hi(const float* c, int nv) {
    return nv >= 16 ? _mm256_loadu_ps(c + 8) : _mm256_maskload_ps(c + 8, tail_mask(nv - 8));
}

// c[i, j] (i < R, j < nv) = (accumulate ? c : 0) + sum_k ap[k, i] * bp[k, j] (FMA chain in k order), + bias[j].
template <int R>
void ukernel(int kc, const float* ap, const float* bp, float* c, int64_t ldc, int nv, bool accumulate,
             const float* bias) {
    __m256 c0[R], c1[R];
    if (accumulate) {
        #pragma GCC unroll 8
        for (int i = 0; i < R; ++i) {
            c0[i] = load_lo(c + i * ldc, nv);
            c1[i] = load_hi(c + i * ldc, nv);
        }
    } else {
        #pragma GCC unroll 8
        for (int i = 0; i < R; ++i) c0[i] = c1[i] = _mm256_setzero_ps();
    }
    for (int k = 0; k < kc; ++k) {
        const __m256 b0 = _mm256_load_ps(bp + k * NR);
        const __m256 b1 = _mm256_load_ps(bp + k * NR + 8);
        const float* a = ap + k * R;
        #pragma GCC unroll 8
        for (int i = 0; i < R; ++i) {
            const __m256 av = _mm256_broadcast_ss(a + i);
            c0[i] = _mm256_fmadd_ps(av, b0, c0[i]);
            c1[i] = _mm256_fmadd_ps(av, b1, c1[i]);
        }
    }
    if (bias) {
        const __m256 bb0 = load_lo(bias, nv), bb1 = load_hi(bias, nv);
        #pragma GCC unroll 8
        for (int i = 0; i < R; ++i) {
            c0[i] = _mm256_add_ps(c0[i], bb0);
            c1[i] = _mm256_add_ps(c1[i], bb1);
        }
    }
    #pragma GCC unroll 8
    for (int i = 0; i < R; ++i) store_cols(c + i * ldc, nv, c0[i], c1[i]);
}

void ukernel_rows(int rows, int kc, const float* ap, const float* bp, size_t panel_stride, float* c, int64_t ldc,
                  int nv, bool accumulate, const float* bias) {
    (void)panel_stride;  // nr = one panel
    switch (rows) {
#define TP_ROWS(r) \
    case r: ukernel<r>(kc, ap, bp, c, ldc, nv, accumulate, bias); break;
        TP_ROWS(1) TP_ROWS(2) TP_ROWS(3) TP_ROWS(4) TP_ROWS(5) TP_ROWS(6)
#undef TP_ROWS
        default: break;
    }
}

// ---- small M ----

// out[m * GN + n] = dot(x row m, w row n) for m < GM, n < GN (8-lane partial sums, fixed reduction).
template <int GM, int GN>
void dot_tile(const float* x, int64_t ldx, const float* const* w, int64_t K, float* out) {
    __m256 acc[GM][GN];
    for (int m = 0; m < GM; ++m)
        for (int n = 0; n < GN; ++n) acc[m][n] = _mm256_setzero_ps();
    int64_t k = 0;
    for (; k + 8 <= K; k += 8) {
        __m256 wv[GN];
        for (int n = 0; n < GN; ++n) wv[n] = _mm256_loadu_ps(w[n] + k);
        for (int m = 0; m < GM; ++m) {
            const __m256 xv = _mm256_loadu_ps(x + m * ldx + k);
            for (int n = 0; n < GN; ++n) acc[m][n] = _mm256_fmadd_ps(xv, wv[n], acc[m][n]);
        }
    }
    if (k < K) {
        const __m256i mk = tail_mask(K - k);
        __m256 wv[GN];
        for (int n = 0; n < GN; ++n) wv[n] = _mm256_maskload_ps(w[n] + k, mk);
        for (int m = 0; m < GM; ++m) {
            const __m256 xv = _mm256_maskload_ps(x + m * ldx + k, mk);
            for (int n = 0; n < GN; ++n) acc[m][n] = _mm256_fmadd_ps(xv, wv[n], acc[m][n]);
        }
    }
    for (int m = 0; m < GM; ++m)
        for (int n = 0; n < GN; ++n) {
            const __m256 v = acc[m][n];  // fixed tree: 8 -> 4 -> 2 -> 1
            const __m128 a4 = _mm_add_ps(_mm256_castps256_ps128(v), _mm256_extractf128_ps(v, 1));
            const __m128 a2 = _mm_add_ps(a4, _mm_movehl_ps(a4, a4));
            const __m128 a1 = _mm_add_ss(a2, _mm_shuffle_ps(a2, a2, 1));
            out[m * GN + n] = _mm_cvtss_f32(a1);
        }
}

template <int GN>
void dot_gn(int gm, const float* x, int64_t ldx, const float* const* w, int64_t K, float* out) {
    switch (gm) {
        case 3: dot_tile<3, GN>(x, ldx, w, K, out); break;
        case 2: dot_tile<2, GN>(x, ldx, w, K, out); break;
        default: dot_tile<1, GN>(x, ldx, w, K, out); break;
    }
}

void dot(int gm, int gn, const float* x, int64_t ldx, const float* const* w, int64_t K, float* out) {
    if (gn == 8) dot_gn<8>(gm, x, ldx, w, K, out);
    else if (gn == 4) dot_gn<4>(gm, x, ldx, w, K, out);
    else dot_gn<1>(gm, x, ldx, w, K, out);
}

}  // namespace

extern const IsaKernels kKernelsAvx2 = {
    "avx2",
    {MR, NR, KC, NC, &dequant_segment, &transpose_panel, &pack_a, &ukernel_rows, &dot, 3, 1},
};

}  // namespace kern
}  // namespace tp
