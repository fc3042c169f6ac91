// AVX-512 matmul kernels (compiled with -mavx512f/bw/vl/dq, see CMakeLists.txt): micro-kernels, packing and
// dequantisation for the driver in kernels/matmul.cpp. Called only when the dispatcher chose Isa::AVX512. No
// standard-library templates here (see kernels/matmul_internal.h); everything file-local.
//
// GEMM micro-kernel: a 12 x 32 register tile (24 zmm accumulators) over two adjacent 16-column panels, k in order
// with one FMA per (element, k): y[m,n] = fma chain over k = 0..K-1 (continued through y between K blocks), then
// + bias.
// GCC 12 reports its own intrinsics' `__Y = __Y` placeholders as maybe-uninitialized (GCC bug 105593).
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"
#pragma GCC diagnostic ignored "-Wuninitialized"
#include <immintrin.h>

#include <cstring>

#include "kernels/matmul_internal.h"

namespace tp {
namespace kern {
namespace {

constexpr int MR = 12;
constexpr int NR = 2 * kPanel;  // two adjacent 16-column panels
constexpr int KC = 256;
constexpr int NC = 512;


inline __mmask16 tail_mask(int64_t n) { return n >= 16 ? __mmask16(0xFFFF) : __mmask16((1u << n) - 1u); }

// Dequantises elements [k0, k0 + len) of one weight row to f32. Block types: k0 and len are multiples of 32.
void dequant_segment(GGMLType t, const uint8_t* row, int64_t k0, int64_t len, float* dst) {
    switch (t) {
        case GGMLType::F32: std::memcpy(dst, reinterpret_cast<const float*>(row) + k0, size_t(len) * 4); return;
        case GGMLType::F16: {
            const uint16_t* s = reinterpret_cast<const uint16_t*>(row) + k0;
            int64_t i = 0;
            for (; i + 16 <= len; i += 16)
                _mm512_storeu_ps(dst + i, _mm512_cvtph_ps(_mm256_loadu_si256(reinterpret_cast<const __m256i*>(s + i))));
            if (i < len) {
                const __mmask16 m = tail_mask(len - i);
                _mm512_mask_storeu_ps(dst + i, m, _mm512_cvtph_ps(_mm256_maskz_loadu_epi16(m, s + i)));
            }
            return;
        }
        case GGMLType::BF16: {
            const uint16_t* s = reinterpret_cast<const uint16_t*>(row) + k0;
            int64_t i = 0;
            for (; i + 16 <= len; i += 16) {
                __m512i v = _mm512_cvtepu16_epi32(_mm256_loadu_si256(reinterpret_cast<const __m256i*>(s + i)));
                _mm512_storeu_ps(dst + i, _mm512_castsi512_ps(_mm512_slli_epi32(v, 16)));
            }
            if (i < len) {
                const __mmask16 m = tail_mask(len - i);
                __m512i v = _mm512_cvtepu16_epi32(_mm256_maskz_loadu_epi16(m, s + i));
                _mm512_mask_storeu_ps(dst + i, m, _mm512_castsi512_ps(_mm512_slli_epi32(v, 16)));
            }
            return;
        }
        case GGMLType::Q8_0: {
            const BlockQ8_0* b = reinterpret_cast<const BlockQ8_0*>(row) + k0 / QK8_0;
            const int64_t nb = len / QK8_0;
            for (int64_t i = 0; i < nb; ++i, dst += QK8_0) {
                const __m512 d = _mm512_set1_ps(_cvtsh_ss(b[i].d));
                const __m128i q0 = _mm_loadu_si128(reinterpret_cast<const __m128i*>(b[i].qs));
                const __m128i q1 = _mm_loadu_si128(reinterpret_cast<const __m128i*>(b[i].qs + 16));
                _mm512_storeu_ps(dst, _mm512_mul_ps(_mm512_cvtepi32_ps(_mm512_cvtepi8_epi32(q0)), d));
                _mm512_storeu_ps(dst + 16, _mm512_mul_ps(_mm512_cvtepi32_ps(_mm512_cvtepi8_epi32(q1)), d));
            }
            return;
        }
        case GGMLType::Q4_0: {
            const BlockQ4_0* b = reinterpret_cast<const BlockQ4_0*>(row) + k0 / QK4_0;
            const int64_t nb = len / QK4_0;
            const __m128i low = _mm_set1_epi8(0x0F);
            const __m512i eight = _mm512_set1_epi32(8);
            for (int64_t i = 0; i < nb; ++i, dst += QK4_0) {
                const __m512 d = _mm512_set1_ps(_cvtsh_ss(b[i].d));
                const __m128i q = _mm_loadu_si128(reinterpret_cast<const __m128i*>(b[i].qs));
                const __m128i lo = _mm_and_si128(q, low);
                const __m128i hi = _mm_and_si128(_mm_srli_epi16(q, 4), low);
                const __m512i l32 = _mm512_sub_epi32(_mm512_cvtepu8_epi32(lo), eight);
                const __m512i h32 = _mm512_sub_epi32(_mm512_cvtepu8_epi32(hi), eight);
                _mm512_storeu_ps(dst, _mm512_mul_ps(_mm512_cvtepi32_ps(l32), d));
                _mm512_storeu_ps(dst + 16, _mm512_mul_ps(_mm512_cvtepi32_ps(h32), d));
            }
            return;
        }
        default: return;  // the dispatcher rejects other types
    }
}

// dst[c * ld + r] = src[r][c] for an 8 x 8 block; src[r] points at the block's row r.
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
        for (int g = 0; g < kPanel; g += 8) transpose8(rows + g, k, dst + int64_t(k) * kPanel + g, kPanel);
    for (; k < kc; ++k)
        for (int j = 0; j < kPanel; ++j) dst[int64_t(k) * kPanel + j] = rows[j][k];
}

// Row-major: ap[i * KC + k] = x[i * ldx + k], i < R, k < kc. The rows sit a fixed KC floats (1 KB) apart
// whatever kc is, so the micro-kernel addresses row i with a constant displacement and this is a plain copy.
void pack_a(int R, const float* x, int64_t ldx, int kc, void* out) {
    float* ap = static_cast<float*>(out);
    for (int i = 0; i < R; ++i) std::memcpy(ap + i * KC, x + i * ldx, sizeof(float) * size_t(kc));
}

// c[i, j] (i < R, j < nv) = (accumulate ? c : 0) + sum_k ap[i, k] * B[k, j] (FMA chain in k order), + bias[j]
// when bias is given. TWO: columns 16..31 from the second panel (nv > 16).
template <int R, bool TWO>
void ukernel(int kc, const float* ap, const float* bp, size_t panel_stride, float* c, int64_t ldc, int nv,
             bool accumulate, const float* bias) {
    __m512 c0[R], c1[R];
    const __mmask16 m0 = tail_mask(nv), m1 = nv > 16 ? tail_mask(nv - 16) : __mmask16(0);
    const float* bp1 = bp + panel_stride;
    if (accumulate) {
        #pragma GCC unroll 16
        for (int i = 0; i < R; ++i) {
            c0[i] = _mm512_maskz_loadu_ps(m0, c + i * ldc);
            if (TWO) c1[i] = _mm512_maskz_loadu_ps(m1, c + i * ldc + 16);
        }
    } else {
        #pragma GCC unroll 16
        for (int i = 0; i < R; ++i) c0[i] = c1[i] = _mm512_setzero_ps();
    }
    for (int k = 0; k < kc; ++k) {
        _mm_prefetch(reinterpret_cast<const char*>(bp + k * kPanel) + kPrefetchBytes, _MM_HINT_T0);
        if (TWO) _mm_prefetch(reinterpret_cast<const char*>(bp1 + k * kPanel) + kPrefetchBytes, _MM_HINT_T0);
        const __m512 b0 = _mm512_load_ps(bp + k * kPanel);
        const __m512 b1 = TWO ? _mm512_load_ps(bp1 + k * kPanel) : b0;
        const float* a = ap + k;
        #pragma GCC unroll 16
        for (int i = 0; i < R; ++i) {
            const __m512 av = _mm512_set1_ps(a[i * KC]);
            c0[i] = _mm512_fmadd_ps(av, b0, c0[i]);
            if (TWO) c1[i] = _mm512_fmadd_ps(av, b1, c1[i]);
        }
    }
    if (bias) {
        const __m512 bb0 = _mm512_maskz_loadu_ps(m0, bias), bb1 = _mm512_maskz_loadu_ps(m1, bias + 16);
        #pragma GCC unroll 16
        for (int i = 0; i < R; ++i) {
            c0[i] = _mm512_add_ps(c0[i], bb0);
            if (TWO) c1[i] = _mm512_add_ps(c1[i], bb1);
        }
    }
    #pragma GCC unroll 16
    for (int i = 0; i < R; ++i) {
        _mm512_mask_storeu_ps(c + i * ldc, m0, c0[i]);
        if (TWO) _mm512_mask_storeu_ps(c + i * ldc + 16, m1, c1[i]);
    }
}

void ukernel_rows(int rows, int kc, const void* a, const uint8_t* b, size_t panel_stride_bytes, float* c,
                  int64_t ldc, int nv, bool accumulate, const float* bias) {
    const float* ap = static_cast<const float*>(a);
    const float* bp = reinterpret_cast<const float*>(b);
    const size_t panel_stride = panel_stride_bytes / sizeof(float);
    if (nv > kPanel) {
        switch (rows) {
#define TP_ROWS(r) \
    case r: ukernel<r, true>(kc, ap, bp, panel_stride, c, ldc, nv, accumulate, bias); break;
            TP_ROWS(1) TP_ROWS(2) TP_ROWS(3) TP_ROWS(4) TP_ROWS(5) TP_ROWS(6)
            TP_ROWS(7) TP_ROWS(8) TP_ROWS(9) TP_ROWS(10) TP_ROWS(11) TP_ROWS(12)
#undef TP_ROWS
            default: break;
        }
    } else {
        switch (rows) {
#define TP_ROWS(r) \
    case r: ukernel<r, false>(kc, ap, bp, panel_stride, c, ldc, nv, accumulate, bias); break;
            TP_ROWS(1) TP_ROWS(2) TP_ROWS(3) TP_ROWS(4) TP_ROWS(5) TP_ROWS(6)
            TP_ROWS(7) TP_ROWS(8) TP_ROWS(9) TP_ROWS(10) TP_ROWS(11) TP_ROWS(12)
#undef TP_ROWS
            default: break;
        }
    }
}

}  // namespace

extern const FormatKernels kAvx512F32 = {MR, NR, KC, NC, 128, &pack_a, &ukernel_rows};
extern const F32Helpers kAvx512F32Helpers = {&dequant_segment, &transpose_panel};
// BF16 and int8 without VNNI / AVX512_BF16: the AVX2 kernels (bitwise the same results).
extern const IsaKernels kKernelsAvx512 = {
    "avx512", {&kAvx512F32, &kAvx2Bf16, &kAvx2Q8, &kAvx2Q4}, &kAvx512F32Helpers};

}  // namespace kern
}  // namespace tp
