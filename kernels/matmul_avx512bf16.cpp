// AVX512_BF16 kernels (compiled with -mavx512f/bw/vl/dq -mavx512vnni -mavx512bf16, see CMakeLists.txt) for BF16
// weights: activations rounded to bf16 pairs once per row block (prep_bf16, = tp::round_bf16), then a 12 x 32
// register tile of VDPBF16PS over two adjacent weight panels, k pairs in order. Each VDPBF16PS step is
// acc = (acc + x[k+1] w[k+1]) + x[k] w[k] with exact products, so the AVX2 and scalar emulations match bit for bit
// (except results below 2^-126, which VDPBF16PS flushes). Called only when the dispatcher chose Isa::AVX512_BF16.
// No standard-library templates here (see kernels/matmul_internal.h).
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
constexpr int NR = 2 * kPanel;
constexpr int KC = 256;
constexpr int NC = 512;

inline __mmask16 tail_mask(int64_t n) { return n <= 0 ? __mmask16(0) : n >= 16 ? __mmask16(0xFFFF) : __mmask16((1u << n) - 1u); }

// Subnormal inputs to +-0 first (tp::round_bf16 does; so the result never depends on how the conversion
// instruction treats them), then VCVTNE2PS2BF16 (round to nearest even, NaN to quiet NaN).
inline __m512 flush_subnormal(__m512 v) {
    const __mmask16 sub = _mm512_fpclass_ps_mask(v, 0x20);  // denormal
    return _mm512_mask_mov_ps(v, sub, _mm512_castsi512_ps(_mm512_and_si512(_mm512_castps_si512(v),
                                                                           _mm512_set1_epi32(int(0x80000000u)))));
}

// Row-major: row i's bf16 pairs at ap[i * KP + p] (k = 2p low half, 2p + 1 high half), zero past kc. The rows
// sit a fixed KP pairs (512 bytes) apart whatever kc is, so the micro-kernel addresses row i with a constant
// displacement and this is one conversion and one aligned store per 32 elements (no transpose).
constexpr int KP = KC / 2;

void prep_bf16(int rows, const float* x, int64_t ldx, int kc, void* out) {
    uint32_t* ap = static_cast<uint32_t*>(out);
    const int pairs = (kc + 1) / 2;
    for (int i = 0; i < rows; ++i) {
        const float* xr = x + i * ldx;
        uint32_t* ar = ap + i * KP;
        for (int k = 0; k < kc; k += 32) {
            const __m512 lo = flush_subnormal(_mm512_maskz_loadu_ps(tail_mask(kc - k), xr + k));
            const __m512 hi = flush_subnormal(_mm512_maskz_loadu_ps(tail_mask(kc - k - 16), xr + k + 16));
            _mm512_mask_storeu_epi32(ar + k / 2, tail_mask(pairs - k / 2), (__m512i)_mm512_cvtne2ps_pbh(hi, lo));
        }
    }
}

template <int R, bool TWO>
void ukernel_r(int kc, const uint32_t* ap, const uint8_t* bp, size_t panel_stride, float* c, int64_t ldc, int nv,
               bool accumulate, const float* bias) {
    __m512 c0[R], c1[R];
    const __mmask16 m0 = tail_mask(nv), m1 = tail_mask(nv - 16);
    const uint8_t* bp1 = bp + panel_stride;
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
    const int pairs = (kc + 1) / 2;
    for (int p = 0; p < pairs; ++p) {
        _mm_prefetch(reinterpret_cast<const char*>(bp + size_t(p) * 64) + kPrefetchBytes, _MM_HINT_T0);
        if (TWO) _mm_prefetch(reinterpret_cast<const char*>(bp1 + size_t(p) * 64) + kPrefetchBytes, _MM_HINT_T0);
        const __m512bh b0 = (__m512bh)_mm512_load_si512(bp + size_t(p) * 64);
        const __m512bh b1 = TWO ? (__m512bh)_mm512_load_si512(bp1 + size_t(p) * 64) : b0;
        const uint32_t* a = ap + p;
        #pragma GCC unroll 16
        for (int i = 0; i < R; ++i) {
            const __m512bh av = (__m512bh)_mm512_set1_epi32(int(a[i * KP]));
            c0[i] = _mm512_dpbf16_ps(c0[i], av, b0);
            if (TWO) c1[i] = _mm512_dpbf16_ps(c1[i], av, b1);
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

void ukernel(int rows, int kc, const void* a, const uint8_t* bp, size_t panel_stride, float* c, int64_t ldc, int nv,
             bool accumulate, const float* bias) {
    const uint32_t* ap = static_cast<const uint32_t*>(a);
    if (nv > kPanel) {
        switch (rows) {
#define TP_ROWS(r) \
    case r: ukernel_r<r, true>(kc, ap, bp, panel_stride, c, ldc, nv, accumulate, bias); break;
            TP_ROWS(1) TP_ROWS(2) TP_ROWS(3) TP_ROWS(4) TP_ROWS(5) TP_ROWS(6)
            TP_ROWS(7) TP_ROWS(8) TP_ROWS(9) TP_ROWS(10) TP_ROWS(11) TP_ROWS(12)
#undef TP_ROWS
            default: break;
        }
    } else {
        switch (rows) {
#define TP_ROWS(r) \
    case r: ukernel_r<r, false>(kc, ap, bp, panel_stride, c, ldc, nv, accumulate, bias); break;
            TP_ROWS(1) TP_ROWS(2) TP_ROWS(3) TP_ROWS(4) TP_ROWS(5) TP_ROWS(6)
            TP_ROWS(7) TP_ROWS(8) TP_ROWS(9) TP_ROWS(10) TP_ROWS(11) TP_ROWS(12)
#undef TP_ROWS
            default: break;
        }
    }
}

}  // namespace

extern const FormatKernels kAvx512Bf16 = {MR, NR, KC, NC, 64, &prep_bf16, &ukernel};
extern const IsaKernels kKernelsAvx512Bf16 = {
    "avx512bf16", {&kAvx512F32, &kAvx512Bf16, &kAvx512VnniQ8, &kAvx512VnniQ4}, &kAvx512F32Helpers};

}  // namespace kern
}  // namespace tp
