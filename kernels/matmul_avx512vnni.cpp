// AVX-512 VNNI int8 kernels (compiled with -mavx512f/bw/vl/dq -mavx512vnni, see CMakeLists.txt) for Q8_0 / Q4_0
// weights: activations quantised per 32-block (prep_q, = tp::quantize_act_block), VPDPBUSD of the unsigned weight
// bytes (q + 128, or the Q4 nibble) with the signed activation bytes, the offset removed by starting each block's
// integer accumulator at -offset * sum q, then per block acc = fma(float(isum), dw * dx, acc). The integer sums
// are exact, so the results equal the scalar and AVX2 kernels bit for bit. Called only when the dispatcher chose
// Isa::AVX512_VNNI or above. No standard-library templates here (see kernels/matmul_internal.h).
// GCC 12 reports its own intrinsics' `__Y = __Y` placeholders as maybe-uninitialized (GCC bug 105593).
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"
#pragma GCC diagnostic ignored "-Wuninitialized"
#include <immintrin.h>

#include <cstring>

#include "kernels/matmul_internal.h"

namespace tp {
namespace kern {
namespace {

constexpr int MR = 6;           // 6 rows x 32 columns: 12 int32 block accumulators + 12 f32 accumulators
constexpr int NR = 2 * kPanel;
constexpr int KC = 256;
constexpr int NC = 512;

inline __mmask16 tail_mask(int64_t n) { return n >= 16 ? __mmask16(0xFFFF) : __mmask16((1u << n) - 1u); }

// One 32-block of one row as tp::quantize_act_block: returns sum q.
inline int quantize_block(const float* x, int8_t* q, float* d) {
    const __m512 v0 = _mm512_loadu_ps(x), v1 = _mm512_loadu_ps(x + 16);
    const __m512 a0 = _mm512_abs_ps(v0), a1 = _mm512_abs_ps(v1);
    const __m512 big = _mm512_set1_ps(3.40282347e38f);
    const __mmask16 fin = _mm512_cmp_ps_mask(a0, big, _CMP_LE_OQ) & _mm512_cmp_ps_mask(a1, big, _CMP_LE_OQ);
    if (fin != 0xFFFF) {
        std::memset(q, 0, 32);
        *d = __builtin_nanf("");
        return 0;
    }
    float dd = _mm512_reduce_max_ps(_mm512_max_ps(a0, a1)) / 127.0f;
    if (!(dd >= 1.17549435e-38f)) dd = 0.0f;
    const __m512 id = _mm512_set1_ps(dd != 0.0f ? 1.0f / dd : 0.0f);
    const __m512i q0 = _mm512_cvtps_epi32(_mm512_mul_ps(v0, id)), q1 = _mm512_cvtps_epi32(_mm512_mul_ps(v1, id));
    _mm_storeu_si128(reinterpret_cast<__m128i*>(q), _mm512_cvtepi32_epi8(q0));
    _mm_storeu_si128(reinterpret_cast<__m128i*>(q + 16), _mm512_cvtepi32_epi8(q1));
    *d = dd;
    return _mm512_reduce_add_epi32(_mm512_add_epi32(q0, q1));
}

// Per 32-block: int32 corr[rows] (-OFFSET * sum q), float d[rows], int8 [group][rows][4].
template <int OFFSET>
void prep_q(int rows, const float* x, int64_t ldx, int kc, void* out) {
    uint8_t* ap = static_cast<uint8_t*>(out);
    for (int b = 0; b < kc / 32; ++b) {
        int32_t* corr = reinterpret_cast<int32_t*>(ap);
        float* d = reinterpret_cast<float*>(ap + 4 * rows);
        uint32_t* q = reinterpret_cast<uint32_t*>(ap + 8 * rows);
        for (int i = 0; i < rows; ++i) {
            alignas(64) uint32_t qb[8];
            corr[i] = -OFFSET * quantize_block(x + i * ldx + 32 * b, reinterpret_cast<int8_t*>(qb), &d[i]);
            for (int g = 0; g < 8; ++g) q[g * rows + i] = qb[g];
        }
        ap += size_t(rows) * 40;
    }
}

template <int R, bool TWO, bool Q8>
void ukernel_r(int kc, const uint8_t* ap, const uint8_t* bp, size_t panel_stride, float* c, int64_t ldc, int nv,
               bool accumulate, const float* bias) {
    constexpr size_t kData = Q8 ? kQ8BlockData : kQ4BlockData, kRec = kQRecordHeader + 2 * kData;
    const __mmask16 m0 = tail_mask(nv), m1 = nv > 16 ? tail_mask(nv - 16) : __mmask16(0);
    __m512 f0[R], f1[R];
    if (accumulate) {
        #pragma GCC unroll 8
        for (int i = 0; i < R; ++i) {
            f0[i] = _mm512_maskz_loadu_ps(m0, c + i * ldc);
            if (TWO) f1[i] = _mm512_maskz_loadu_ps(m1, c + i * ldc + 16);
        }
    } else {
        #pragma GCC unroll 8
        for (int i = 0; i < R; ++i) f0[i] = f1[i] = _mm512_setzero_ps();
    }
    const __m512i low4 = _mm512_set1_epi8(0x0F);
    for (int b = 0; b < kc / 32; ++b) {
        const uint8_t* ab = ap + size_t(b) * R * 40;
        const int32_t* corr = reinterpret_cast<const int32_t*>(ab);
        const float* dx = reinterpret_cast<const float*>(ab + 4 * R);
        const int32_t* q = reinterpret_cast<const int32_t*>(ab + 8 * R);
        const uint8_t* r0 = bp + size_t(b / 2) * kRec;
        const uint8_t* r1 = r0 + panel_stride;
        const uint8_t* w0 = r0 + kQRecordHeader + size_t(b % 2) * kData;
        const uint8_t* w1 = r1 + kQRecordHeader + size_t(b % 2) * kData;
        __m512i s0[R], s1[R];
        #pragma GCC unroll 8
        for (int i = 0; i < R; ++i) s0[i] = s1[i] = _mm512_set1_epi32(corr[i]);
        #pragma GCC unroll 8
        for (int g = 0; g < (Q8 ? 8 : 4); ++g) {  // (kernels/matmul_internal.h, kPrefetchBytes)
            _mm_prefetch(reinterpret_cast<const char*>(w0 + g * 64) + kPrefetchBytes, _MM_HINT_T0);
            if (TWO) _mm_prefetch(reinterpret_cast<const char*>(w1 + g * 64) + kPrefetchBytes, _MM_HINT_T0);
        }
        #pragma GCC unroll 8
        for (int g = 0; g < 8; ++g) {
            __m512i wv0, wv1;
            if (Q8) {
                wv0 = _mm512_load_si512(w0 + g * 64);
                wv1 = TWO ? _mm512_load_si512(w1 + g * 64) : wv0;
            } else {
                const __m512i v0 = _mm512_load_si512(w0 + (g / 2) * 64);
                wv0 = _mm512_and_si512(g % 2 ? _mm512_srli_epi16(v0, 4) : v0, low4);
                if (TWO) {
                    const __m512i v1 = _mm512_load_si512(w1 + (g / 2) * 64);
                    wv1 = _mm512_and_si512(g % 2 ? _mm512_srli_epi16(v1, 4) : v1, low4);
                } else {
                    wv1 = wv0;
                }
            }
            #pragma GCC unroll 8
            for (int i = 0; i < R; ++i) {
                const __m512i av = _mm512_set1_epi32(q[g * R + i]);
                s0[i] = _mm512_dpbusd_epi32(s0[i], wv0, av);
                if (TWO) s1[i] = _mm512_dpbusd_epi32(s1[i], wv1, av);
            }
        }
        const __m512 dw0 = _mm512_cvtph_ps(
            _mm256_load_si256(reinterpret_cast<const __m256i*>(r0 + size_t(b % 2) * 32)));
        const __m512 dw1 = TWO ? _mm512_cvtph_ps(_mm256_load_si256(reinterpret_cast<const __m256i*>(
                                     r1 + size_t(b % 2) * 32)))
                               : dw0;
        #pragma GCC unroll 8
        for (int i = 0; i < R; ++i) {
            const __m512 dxv = _mm512_set1_ps(dx[i]);
            f0[i] = _mm512_fmadd_ps(_mm512_cvtepi32_ps(s0[i]), _mm512_mul_ps(dw0, dxv), f0[i]);
            if (TWO) f1[i] = _mm512_fmadd_ps(_mm512_cvtepi32_ps(s1[i]), _mm512_mul_ps(dw1, dxv), f1[i]);
        }
    }
    if (bias) {
        const __m512 bb0 = _mm512_maskz_loadu_ps(m0, bias), bb1 = _mm512_maskz_loadu_ps(m1, bias + 16);
        #pragma GCC unroll 8
        for (int i = 0; i < R; ++i) {
            f0[i] = _mm512_add_ps(f0[i], bb0);
            if (TWO) f1[i] = _mm512_add_ps(f1[i], bb1);
        }
    }
    #pragma GCC unroll 8
    for (int i = 0; i < R; ++i) {
        _mm512_mask_storeu_ps(c + i * ldc, m0, f0[i]);
        if (TWO) _mm512_mask_storeu_ps(c + i * ldc + 16, m1, f1[i]);
    }
}

template <bool Q8>
void ukernel(int rows, int kc, const void* a, const uint8_t* bp, size_t panel_stride, float* c, int64_t ldc, int nv,
             bool accumulate, const float* bias) {
    const uint8_t* ap = static_cast<const uint8_t*>(a);
    if (nv > kPanel) {
        switch (rows) {
#define TP_ROWS(r) \
    case r: ukernel_r<r, true, Q8>(kc, ap, bp, panel_stride, c, ldc, nv, accumulate, bias); break;
            TP_ROWS(1) TP_ROWS(2) TP_ROWS(3) TP_ROWS(4) TP_ROWS(5) TP_ROWS(6)
#undef TP_ROWS
            default: break;
        }
    } else {
        switch (rows) {
#define TP_ROWS(r) \
    case r: ukernel_r<r, false, Q8>(kc, ap, bp, panel_stride, c, ldc, nv, accumulate, bias); break;
            TP_ROWS(1) TP_ROWS(2) TP_ROWS(3) TP_ROWS(4) TP_ROWS(5) TP_ROWS(6)
#undef TP_ROWS
            default: break;
        }
    }
}

}  // namespace

extern const FormatKernels kAvx512VnniQ8 = {MR, NR, KC, NC, 40, &prep_q<128>, &ukernel<true>};
extern const FormatKernels kAvx512VnniQ4 = {MR, NR, KC, NC, 40, &prep_q<8>, &ukernel<false>};
// BF16 without AVX512_BF16: the AVX2 emulation (bitwise the same results).
extern const IsaKernels kKernelsAvx512Vnni = {
    "avx512vnni", {&kAvx512F32, &kAvx2Bf16, &kAvx512VnniQ8, &kAvx512VnniQ4}, &kAvx512F32Helpers};

}  // namespace kern
}  // namespace tp
