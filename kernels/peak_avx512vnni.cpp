// AVX512_VNNI peak loop: vpdpbusd (64 u8 x s8 products summed in fours into 16 i32 lanes per instruction).
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"  // GCC bug 105593 in its own intrinsics headers
#pragma GCC diagnostic ignored "-Wuninitialized"
#include <immintrin.h>

#include "kernels/peak.h"

namespace tp {
namespace kern {

int32_t peak_loop_int8_avx512vnni(int64_t iters) {
    const __m512i a = _mm512_set1_epi8(3), b = _mm512_set1_epi8(-2);
    __m512i x[12];
    for (int i = 0; i < 12; ++i) x[i] = _mm512_set1_epi32(i);
    for (int64_t it = 0; it < iters; ++it)
        for (int i = 0; i < 12; ++i) x[i] = _mm512_dpbusd_epi32(x[i], a, b);
    __m512i s = x[0];
    for (int i = 1; i < 12; ++i) s = _mm512_add_epi32(s, x[i]);
    return _mm512_reduce_add_epi32(s);
}

}  // namespace kern
}  // namespace tp
