// AVX-512 peak loops: f32 FMA and streaming reads (see kernels/peak.h).
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"  // GCC bug 105593 in its own intrinsics headers
#pragma GCC diagnostic ignored "-Wuninitialized"
#include <immintrin.h>

#include "kernels/peak.h"

namespace tp {
namespace kern {

// 12 independent FMA chains (4-cycle latency x 2 pipes needs 8; 12 leaves slack), x = x * a + b stays bounded.
float peak_loop_f32_avx512(int64_t iters) {
    const __m512 a = _mm512_set1_ps(0.999999f), b = _mm512_set1_ps(1e-6f);
    __m512 x[12];
    for (int i = 0; i < 12; ++i) x[i] = _mm512_set1_ps(1.0f + 0.01f * i);
    for (int64_t it = 0; it < iters; ++it)
        for (int i = 0; i < 12; ++i) x[i] = _mm512_fmadd_ps(x[i], a, b);
    __m512 s = x[0];
    for (int i = 1; i < 12; ++i) s = _mm512_add_ps(s, x[i]);
    return _mm512_reduce_add_ps(s);
}

// 4 zmm loads per 256 bytes, folded into 4 accumulators with 64-bit integer adds (cheap, never the bottleneck); the
// result is the sum of the buffer's 64-bit words.
uint64_t peak_read_avx512(const uint8_t* p, size_t bytes) {
    __m512i acc[4];
    for (int i = 0; i < 4; ++i) acc[i] = _mm512_setzero_si512();
    size_t o = 0;
    for (; o + 256 <= bytes; o += 256)
        for (int i = 0; i < 4; ++i)
            acc[i] = _mm512_add_epi64(acc[i], _mm512_loadu_si512(reinterpret_cast<const void*>(p + o + 64 * i)));
    const __m512i s = _mm512_add_epi64(_mm512_add_epi64(acc[0], acc[1]), _mm512_add_epi64(acc[2], acc[3]));
    alignas(64) uint64_t lanes[8];  // summed as unsigned (wrapping is defined), not _mm512_reduce_add_epi64's signed adds
    _mm512_store_si512(lanes, s);
    uint64_t t = 0;
    for (int i = 0; i < 8; ++i) t += lanes[i];
    return t;
}

}  // namespace kern
}  // namespace tp
