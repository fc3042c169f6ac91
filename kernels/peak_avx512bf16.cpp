// AVX512_BF16 peak loop: vdpbf16ps (32 bf16 products summed in pairs into 16 f32 lanes per instruction).
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"  // GCC bug 105593 in its own intrinsics headers
#pragma GCC diagnostic ignored "-Wuninitialized"
#include <immintrin.h>

#include "kernels/peak.h"

namespace tp {
namespace kern {

float peak_loop_bf16_avx512bf16(int64_t iters) {
    // a = b = bf16(2^-10): each instruction adds 2 * 2^-20 per lane, so the sums stay far from overflow.
    const __m512bh a = (__m512bh)_mm512_set1_epi16(0x3A80);
    __m512 x[12];
    for (int i = 0; i < 12; ++i) x[i] = _mm512_set1_ps(1.0f + 0.01f * i);
    for (int64_t it = 0; it < iters; ++it)
        for (int i = 0; i < 12; ++i) x[i] = _mm512_dpbf16_ps(x[i], a, a);
    __m512 s = x[0];
    for (int i = 1; i < 12; ++i) s = _mm512_add_ps(s, x[i]);
    return _mm512_reduce_add_ps(s);
}

}  // namespace kern
}  // namespace tp
