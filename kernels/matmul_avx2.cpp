// AVX2 + FMA + F16C matmul kernels (compiled with -mavx2 -mfma -mf16c, see CMakeLists.txt): micro-kernels, packing
// and dequantisation for the driver in kernels/matmul.cpp. Called only when the dispatcher chose Isa::AVX2. No
// standard-library templates here (see kernels/matmul_internal.h).
//
// F32: a 6 x 16 register tile (12 ymm accumulators) over one panel, one FMA per (element, k) in k order, continued
// through y between K blocks, then + bias. BF16 (FMA emulation of VDPBF16PS) and int8 (VPMADDWD on widened bytes):
// the exact sequences of kernels/kernels.h, bit for bit equal to the AVX-512 kernels.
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
void pack_a(int rows, const float* x, int64_t ldx, int kc, void* out) {
    float* ap = static_cast<float*>(out);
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

void ukernel_rows(int rows, int kc, const void* a, const uint8_t* b, size_t panel_stride, float* c, int64_t ldc,
                  int nv, bool accumulate, const float* bias) {
    (void)panel_stride;  // nr = one panel
    const float* ap = static_cast<const float*>(a);
    const float* bp = reinterpret_cast<const float*>(b);
    switch (rows) {
#define TP_ROWS(r) \
    case r: ukernel<r>(kc, ap, bp, c, ldc, nv, accumulate, bias); break;
        TP_ROWS(1) TP_ROWS(2) TP_ROWS(3) TP_ROWS(4) TP_ROWS(5) TP_ROWS(6)
#undef TP_ROWS
        default: break;
    }
}

// ---- BF16, emulated with FMA: each product of two bf16 values is exact in f32, so fma(a, w, acc) rounds exactly
// once, as each step of VDPBF16PS does (odd element of the pair first) ----

inline float bf16_to_f32(uint16_t h) {
    const uint32_t u = uint32_t(h) << 16;
    float f;
    std::memcpy(&f, &u, 4);
    return f;
}

// RNE to bf16 with subnormals to +-0 (tp::round_bf16), 8 lanes, returned widened to f32.
inline __m256 round_bf16_ps(__m256 x) {
    const __m256i u = _mm256_castps_si256(x);
    const __m256i expo = _mm256_and_si256(u, _mm256_set1_epi32(0x7F800000));
    const __m256i is_small = _mm256_cmpeq_epi32(expo, _mm256_setzero_si256());
    const __m256i abs = _mm256_and_si256(u, _mm256_set1_epi32(0x7FFFFFFF));
    const __m256i is_nan = _mm256_cmpgt_epi32(abs, _mm256_set1_epi32(0x7F800000));
    const __m256i lsb = _mm256_and_si256(_mm256_srli_epi32(u, 16), _mm256_set1_epi32(1));
    __m256i r = _mm256_add_epi32(u, _mm256_add_epi32(_mm256_set1_epi32(0x7FFF), lsb));
    r = _mm256_blendv_epi8(r, _mm256_or_si256(u, _mm256_set1_epi32(0x00400000)), is_nan);
    r = _mm256_blendv_epi8(r, _mm256_and_si256(u, _mm256_set1_epi32(int(0x80000000u))), is_small);
    return _mm256_castsi256_ps(_mm256_and_si256(r, _mm256_set1_epi32(int(0xFFFF0000u))));
}

// float [p][rows][2].
void prep_bf16(int rows, const float* x, int64_t ldx, int kc, void* out) {
    float* ap = static_cast<float*>(out);
    const int pairs = (kc + 1) / 2;
    float buf[16];
    for (int i = 0; i < rows; ++i) {
        const float* xr = x + i * ldx;
        int k = 0;
        for (; k + 16 <= 2 * pairs && k + 16 <= kc; k += 16) {
            _mm256_storeu_ps(buf, round_bf16_ps(_mm256_loadu_ps(xr + k)));
            _mm256_storeu_ps(buf + 8, round_bf16_ps(_mm256_loadu_ps(xr + k + 8)));
            for (int t = 0; t < 16; ++t) ap[((k + t) / 2 * rows + i) * 2 + (t & 1)] = buf[t];
        }
        for (; k < 2 * pairs; ++k) ap[(k / 2 * rows + i) * 2 + (k & 1)] = k < kc ? bf16_to_f32(round_bf16(xr[k])) : 0.0f;
    }
}

template <int R>
void ukernel_bf16_r(int kc, const float* ap, const uint32_t* bp, float* c, int64_t ldc, int nv, bool accumulate,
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
    const __m256i hi_mask = _mm256_set1_epi32(int(0xFFFF0000u));
    const int pairs = (kc + 1) / 2;
    for (int p = 0; p < pairs; ++p) {
        const __m256i v0 = _mm256_load_si256(reinterpret_cast<const __m256i*>(bp + p * kPanel));
        const __m256i v1 = _mm256_load_si256(reinterpret_cast<const __m256i*>(bp + p * kPanel + 8));
        const float* a = ap + p * R * 2;
        const __m256 h0 = _mm256_castsi256_ps(_mm256_and_si256(v0, hi_mask));
        const __m256 h1 = _mm256_castsi256_ps(_mm256_and_si256(v1, hi_mask));
        #pragma GCC unroll 8
        for (int i = 0; i < R; ++i) {
            const __m256 av = _mm256_broadcast_ss(a + 2 * i + 1);
            c0[i] = _mm256_fmadd_ps(av, h0, c0[i]);
            c1[i] = _mm256_fmadd_ps(av, h1, c1[i]);
        }
        const __m256 l0 = _mm256_castsi256_ps(_mm256_slli_epi32(v0, 16));
        const __m256 l1 = _mm256_castsi256_ps(_mm256_slli_epi32(v1, 16));
        #pragma GCC unroll 8
        for (int i = 0; i < R; ++i) {
            const __m256 av = _mm256_broadcast_ss(a + 2 * i);
            c0[i] = _mm256_fmadd_ps(av, l0, c0[i]);
            c1[i] = _mm256_fmadd_ps(av, l1, c1[i]);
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

void ukernel_bf16(int rows, int kc, const void* a, const uint8_t* b, size_t panel_stride, float* c, int64_t ldc,
                  int nv, bool accumulate, const float* bias) {
    (void)panel_stride;  // nr = one panel
    const float* ap = static_cast<const float*>(a);
    const uint32_t* bp = reinterpret_cast<const uint32_t*>(b);
    switch (rows) {
#define TP_ROWS(r) \
    case r: ukernel_bf16_r<r>(kc, ap, bp, c, ldc, nv, accumulate, bias); break;
        TP_ROWS(1) TP_ROWS(2) TP_ROWS(3) TP_ROWS(4) TP_ROWS(5) TP_ROWS(6)
#undef TP_ROWS
        default: break;
    }
}

// ---- int8: Q8_0 / Q4_0 panels (unsigned bytes) x activations quantised per 32-block, widened to int16 so that
// VPMADDWD sums exact pairs (VPMADDUBSW would saturate unsigned x signed byte pairs) ----

constexpr int MR_Q = 2;

// One 32-block of one row as tp::quantize_act_block: returns sum q, writes q as int32 and d.
inline int quantize_block(const float* x, int32_t* q, float* d) {
    const __m256 absmask = _mm256_castsi256_ps(_mm256_set1_epi32(0x7FFFFFFF));
    __m256 v[4], amax = _mm256_setzero_ps();
    __m256 fin = _mm256_castsi256_ps(_mm256_set1_epi32(-1));
    for (int t = 0; t < 4; ++t) {
        v[t] = _mm256_loadu_ps(x + 8 * t);
        const __m256 a = _mm256_and_ps(v[t], absmask);
        fin = _mm256_and_ps(fin, _mm256_cmp_ps(a, _mm256_set1_ps(3.40282347e38f), _CMP_LE_OQ));
        amax = _mm256_max_ps(amax, a);
    }
    if (_mm256_movemask_ps(fin) != 0xFF) {
        for (int i = 0; i < 32; ++i) q[i] = 0;
        *d = __builtin_nanf("");
        return 0;
    }
    __m128 m4 = _mm_max_ps(_mm256_castps256_ps128(amax), _mm256_extractf128_ps(amax, 1));
    m4 = _mm_max_ps(m4, _mm_movehl_ps(m4, m4));
    m4 = _mm_max_ss(m4, _mm_shuffle_ps(m4, m4, 1));
    float dd = _mm_cvtss_f32(m4) / 127.0f;
    if (!(dd >= 1.17549435e-38f)) dd = 0.0f;
    const __m256 id = _mm256_set1_ps(dd != 0.0f ? 1.0f / dd : 0.0f);
    __m256i sum = _mm256_setzero_si256();
    for (int t = 0; t < 4; ++t) {
        const __m256i qi = _mm256_cvtps_epi32(_mm256_mul_ps(v[t], id));
        _mm256_storeu_si256(reinterpret_cast<__m256i*>(q + 8 * t), qi);
        sum = _mm256_add_epi32(sum, qi);
    }
    __m128i s4 = _mm_add_epi32(_mm256_castsi256_si128(sum), _mm256_extracti128_si256(sum, 1));
    s4 = _mm_add_epi32(s4, _mm_shuffle_epi32(s4, 0x4E));
    s4 = _mm_add_epi32(s4, _mm_shuffle_epi32(s4, 0xB1));
    *d = dd;
    return _mm_cvtsi128_si32(s4);
}

// Per 32-block: int32 corr[rows], float d[rows], int16 [group][rows][4].
template <int OFFSET>
void prep_q(int rows, const float* x, int64_t ldx, int kc, void* out) {
    uint8_t* ap = static_cast<uint8_t*>(out);
    for (int b = 0; b < kc / 32; ++b) {
        int32_t* corr = reinterpret_cast<int32_t*>(ap);
        float* d = reinterpret_cast<float*>(ap + 4 * rows);
        int16_t* q = reinterpret_cast<int16_t*>(ap + 8 * rows);
        for (int i = 0; i < rows; ++i) {
            int32_t qb[32];
            corr[i] = -OFFSET * quantize_block(x + i * ldx + 32 * b, qb, &d[i]);
            for (int g = 0; g < 8; ++g)
                for (int kk = 0; kk < 4; ++kk) q[(g * rows + i) * 4 + kk] = int16_t(qb[4 * g + kk]);
        }
        ap += size_t(rows) * 72;
    }
}

template <int R, bool Q8>
void ukernel_q_r(int kc, const uint8_t* ap, const uint8_t* bp, float* c, int64_t ldc, int nv, bool accumulate,
                 const float* bias) {
    constexpr size_t kData = Q8 ? kQ8BlockData : kQ4BlockData, kRec = kQRecordHeader + 2 * kData;
    __m256 f0[R], f1[R];
    if (accumulate) {
        for (int i = 0; i < R; ++i) {
            f0[i] = load_lo(c + i * ldc, nv);
            f1[i] = load_hi(c + i * ldc, nv);
        }
    } else {
        for (int i = 0; i < R; ++i) f0[i] = f1[i] = _mm256_setzero_ps();
    }
    const __m128i low4 = _mm_set1_epi8(0x0F);
    for (int b = 0; b < kc / 32; ++b) {
        const uint8_t* ab = ap + size_t(b) * R * 72;
        const int32_t* corr = reinterpret_cast<const int32_t*>(ab);
        const float* dx = reinterpret_cast<const float*>(ab + 4 * R);
        const int16_t* q = reinterpret_cast<const int16_t*>(ab + 8 * R);
        const uint8_t* r = bp + size_t(b / 2) * kRec;
        const uint16_t* scales = reinterpret_cast<const uint16_t*>(r) + (b % 2) * kPanel;
        const uint8_t* w = r + kQRecordHeader + size_t(b % 2) * kData;
        __m256i s[R][4];
        for (int i = 0; i < R; ++i)
            for (int t = 0; t < 4; ++t) s[i][t] = _mm256_setzero_si256();
        for (int g = 0; g < 8; ++g) {
            __m256i av[R];
            for (int i = 0; i < R; ++i) {
                int64_t a4;
                std::memcpy(&a4, q + (g * R + i) * 4, 8);
                av[i] = _mm256_set1_epi64x(a4);
            }
            for (int t = 0; t < 4; ++t) {
                __m128i raw;
                if (Q8) {
                    raw = _mm_load_si128(reinterpret_cast<const __m128i*>(w + g * 64 + t * 16));
                } else {
                    raw = _mm_load_si128(reinterpret_cast<const __m128i*>(w + (g / 2) * 64 + t * 16));
                    raw = _mm_and_si128(g % 2 ? _mm_srli_epi16(raw, 4) : raw, low4);
                }
                const __m256i wv = _mm256_cvtepu8_epi16(raw);
                for (int i = 0; i < R; ++i) s[i][t] = _mm256_add_epi32(s[i][t], _mm256_madd_epi16(wv, av[i]));
            }
        }
        const __m256 dw0 = _mm256_cvtph_ps(_mm_loadu_si128(reinterpret_cast<const __m128i*>(scales)));
        const __m256 dw1 = _mm256_cvtph_ps(_mm_loadu_si128(reinterpret_cast<const __m128i*>(scales + 8)));
        for (int i = 0; i < R; ++i) {
            // Lanes hold two half sums per column: [c0 c0 c1 c1 c2 c2 c3 c3] per 4 columns.
            const __m256i cv = _mm256_set1_epi32(corr[i]);
            const __m256i t0 = _mm256_add_epi32(_mm256_permute4x64_epi64(_mm256_hadd_epi32(s[i][0], s[i][1]), 0xD8), cv);
            const __m256i t1 = _mm256_add_epi32(_mm256_permute4x64_epi64(_mm256_hadd_epi32(s[i][2], s[i][3]), 0xD8), cv);
            const __m256 dxv = _mm256_set1_ps(dx[i]);
            f0[i] = _mm256_fmadd_ps(_mm256_cvtepi32_ps(t0), _mm256_mul_ps(dw0, dxv), f0[i]);
            f1[i] = _mm256_fmadd_ps(_mm256_cvtepi32_ps(t1), _mm256_mul_ps(dw1, dxv), f1[i]);
        }
    }
    if (bias) {
        const __m256 bb0 = load_lo(bias, nv), bb1 = load_hi(bias, nv);
        for (int i = 0; i < R; ++i) {
            f0[i] = _mm256_add_ps(f0[i], bb0);
            f1[i] = _mm256_add_ps(f1[i], bb1);
        }
    }
    for (int i = 0; i < R; ++i) store_cols(c + i * ldc, nv, f0[i], f1[i]);
}

template <bool Q8>
void ukernel_q(int rows, int kc, const void* a, const uint8_t* bp, size_t panel_stride, float* c, int64_t ldc, int nv,
               bool accumulate, const float* bias) {
    (void)panel_stride;  // nr = one panel
    const uint8_t* ap = static_cast<const uint8_t*>(a);
    if (rows == 2) ukernel_q_r<2, Q8>(kc, ap, bp, c, ldc, nv, accumulate, bias);
    else ukernel_q_r<1, Q8>(kc, ap, bp, c, ldc, nv, accumulate, bias);
}

}  // namespace

extern const FormatKernels kAvx2F32 = {MR, NR, KC, NC, 128, &pack_a, &ukernel_rows};
extern const FormatKernels kAvx2Bf16 = {MR, kPanel, KC, NC, 128, &prep_bf16, &ukernel_bf16};
extern const FormatKernels kAvx2Q8 = {MR_Q, kPanel, KC, NC, 72, &prep_q<128>, &ukernel_q<true>};
extern const FormatKernels kAvx2Q4 = {MR_Q, kPanel, KC, NC, 72, &prep_q<8>, &ukernel_q<false>};
extern const F32Helpers kAvx2F32Helpers = {&dequant_segment, &transpose_panel};
extern const IsaKernels kKernelsAvx2 = {"avx2", {&kAvx2F32, &kAvx2Bf16, &kAvx2Q8, &kAvx2Q4}, &kAvx2F32Helpers};

}  // namespace kern
}  // namespace tp
