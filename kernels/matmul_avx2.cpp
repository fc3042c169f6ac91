// AVX2 + FMA + F16C matmul kernels (compiled with -mavx2 -mfma -mf16c, see CMakeLists.txt). Called only when the
// dispatcher chose Isa::AVX2. No standard-library templates here (see kernels/matmul_internal.h).
//
// Same algorithms as kernels/matmul_avx512.cpp with 8-lane vectors: large M uses packed KC x 16 weight panels and a
// 6 x 16 register tile (12 ymm accumulators), one FMA per (element, k) in k order, continued through y between K
// blocks, then + bias; small M uses 8-lane dot products (lane l takes k = l mod 8), a fixed horizontal reduction,
// then + bias.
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

inline int64_t imin(int64_t a, int64_t b) { return a < b ? a : b; }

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

// Packs weight columns [nb0, nb1) x depth [k0, k0 + kc) into consecutive kc x NR panels: bp[k * NR + j].
void pack_b(const MatmulProblem& p, int64_t nb0, int64_t nb1, int64_t k0, int kc, float* bp, float* tmp,
            const float* zeros) {
    const size_t seg_bytes = p.w_stride * size_t(kc) / size_t(p.K);  // bytes of one row's [k0, k0 + kc)
    const size_t seg_off = p.w_stride * size_t(k0) / size_t(p.K);
    for (int64_t jb = nb0; jb < nb1; jb += NR) {
        // Prefetch the next panel's row segments: NR short strided reads are too irregular for the hardware
        // prefetcher, and the weights usually come from L3 or DRAM.
        for (int64_t n = jb + NR; n < jb + 2 * NR && n < nb1; ++n) {
            const char* s = reinterpret_cast<const char*>(p.w + size_t(n) * p.w_stride + seg_off);
            for (size_t b = 0; b < seg_bytes; b += 64) _mm_prefetch(s + b, _MM_HINT_T0);
        }
        const float* rows[NR];
        for (int j = 0; j < NR; ++j) {
            const int64_t n = jb + j;
            if (n >= nb1) {
                rows[j] = zeros;
            } else {
                // f32 rows are copied too: transposing straight from W reads NR rows a (often 4 KiB-multiple)
                // stride apart, which thrashes L1 sets.
                dequant_segment(p.type, p.w + size_t(n) * p.w_stride, k0, kc, tmp + j * KC);
                rows[j] = tmp + j * KC;
            }
        }
        float* dst = bp + ((jb - nb0) / NR) * int64_t(kc) * NR;
        int k = 0;
        for (; k + 8 <= kc; k += 8)
            for (int g = 0; g < NR; g += 8) transpose8(rows + g, k, dst + int64_t(k) * NR + g, NR);
        for (; k < kc; ++k)
            for (int j = 0; j < NR; ++j) dst[int64_t(k) * NR + j] = rows[j][k];
    }
}

// ap[k * R + i] = x[i * ldx + k], i < R, k < kc.
template <int R>
void pack_a(const float* x, int64_t ldx, int kc, float* ap) {
    for (int i = 0; i < R; ++i) {
        const float* xr = x + i * ldx;
        for (int k = 0; k < kc; ++k) ap[k * R + i] = xr[k];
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

template <int R>
void row_block(const MatmulProblem& p, int64_t mb, int64_t nc0, int64_t nc1, int64_t k0, int kc, bool accumulate,
               bool last, const float* bp, float* ap) {
    pack_a<R>(p.x + mb * p.ldx + k0, p.ldx, kc, ap);
    for (int64_t jb = nc0; jb < nc1; jb += NR) {
        const int nv = int(imin(NR, nc1 - jb));
        const float* bias = (last && p.bias) ? p.bias + jb : nullptr;
        ukernel<R>(kc, ap, bp + ((jb - nc0) / NR) * int64_t(kc) * NR, p.y + mb * p.ldy + jb, p.ldy, nv, accumulate,
                   bias);
    }
}

void gemm(const MatmulProblem& p, int64_t m0, int64_t m1, int64_t n0, int64_t n1, float* scratch) {
    float* bp = scratch;          // KC * NC
    float* tmp = bp + KC * NC;    // NR * KC
    float* ap = tmp + NR * KC;    // MR * KC
    float* zeros = ap + MR * KC;  // KC
    std::memset(zeros, 0, sizeof(float) * KC);
    for (int64_t nc0 = n0; nc0 < n1; nc0 += NC) {
        const int64_t nc1 = imin(nc0 + NC, n1);
        for (int64_t k0 = 0; k0 < p.K; k0 += KC) {
            const int kc = int(imin(KC, p.K - k0));
            const bool accumulate = k0 > 0, last = k0 + kc == p.K;
            pack_b(p, nc0, nc1, k0, kc, bp, tmp, zeros);
            for (int64_t mb = m0; mb < m1; mb += MR) {
                switch (imin(MR, m1 - mb)) {
#define TP_ROWS(r) \
    case r: row_block<r>(p, mb, nc0, nc1, k0, kc, accumulate, last, bp, ap); break;
                    TP_ROWS(1) TP_ROWS(2) TP_ROWS(3) TP_ROWS(4) TP_ROWS(5) TP_ROWS(6)
#undef TP_ROWS
                    default: break;
                }
            }
        }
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

template <int GM, int GN>
void dot_store(const MatmulProblem& p, int64_t mb, int64_t nb, const float* const* rows) {
    float out[GM * GN];
    dot_tile<GM, GN>(p.x + mb * p.ldx, p.ldx, rows, p.K, out);
    for (int m = 0; m < GM; ++m) {
        float* yr = p.y + (mb + m) * p.ldy + nb;
        for (int n = 0; n < GN; ++n) yr[n] = p.bias ? out[m * GN + n] + p.bias[nb + n] : out[m * GN + n];
    }
}

template <int GN, int GMX>
void dot_rows(const MatmulProblem& p, int64_t nb, const float* const* rows) {
    int64_t mb = 0;
    for (; mb + GMX <= p.M; mb += GMX) dot_store<GMX, GN>(p, mb, nb, rows);
    const int64_t rem = p.M - mb;
    if constexpr (GMX > 1) if (rem == 1) dot_store<1, GN>(p, mb, nb, rows);
    if constexpr (GMX > 2) if (rem == 2) dot_store<2, GN>(p, mb, nb, rows);
    if constexpr (GMX > 3) if (rem == 3) dot_store<3, GN>(p, mb, nb, rows);
}

void gemv(const MatmulProblem& p, int64_t n0, int64_t n1, float* scratch) {
    const int64_t kpad = (p.K + 15) & ~int64_t(15);
    const int gn = p.M <= 1 ? 8 : 4;
    for (int64_t nb = n0; nb < n1; nb += gn) {
        const int g = int(imin(gn, n1 - nb));
        const float* rows[8];
        for (int j = 0; j < g; ++j) {
            const uint8_t* wr = p.w + size_t(nb + j) * p.w_stride;
            if (p.type == GGMLType::F32) {
                rows[j] = reinterpret_cast<const float*>(wr);
            } else {
                dequant_segment(p.type, wr, 0, p.K, scratch + j * kpad);
                rows[j] = scratch + j * kpad;
            }
        }
        if (g == 8) {
            dot_rows<8, 1>(p, nb, rows);
        } else if (g == 4) {
            dot_rows<4, 3>(p, nb, rows);
        } else {
            for (int j = 0; j < g; ++j) dot_rows<1, 3>(p, nb + j, rows + j);
        }
    }
}

}  // namespace

extern const IsaKernels kKernelsAvx2 = {"avx2", MR, NR, KC, NC, &gemm, &gemv};

}  // namespace kern
}  // namespace tp
