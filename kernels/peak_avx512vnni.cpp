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
    // Summed as unsigned: the lanes wrap by design, and a signed overflow (as in _mm512_reduce_add_epi32's generic
    // code) is undefined behaviour (UBSan reported it under make test-sanitize).
    alignas(64) uint32_t lanes[16];
    _mm512_store_si512(lanes, s);
    uint32_t t = 0;
    for (int i = 0; i < 16; ++i) t += lanes[i];
    return static_cast<int32_t>(t);
}

}  // namespace kern
}  // namespace tp
