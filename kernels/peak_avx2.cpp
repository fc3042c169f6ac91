// AVX2 peak loops: f32 FMA (ymm), int8 dot products as vpmaddubsw + vpmaddwd + vpaddd (the pre-VNNI idiom), reads.
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"  // GCC bug 105593 in its own intrinsics headers
#pragma GCC diagnostic ignored "-Wuninitialized"
#include <immintrin.h>

#include "kernels/peak.h"

namespace tp {
namespace kern {

float peak_loop_f32_avx2(int64_t iters) {
    const __m256 a = _mm256_set1_ps(0.999999f), b = _mm256_set1_ps(1e-6f);
    __m256 x[12];
    for (int i = 0; i < 12; ++i) x[i] = _mm256_set1_ps(1.0f + 0.01f * i);
    for (int64_t it = 0; it < iters; ++it)
        for (int i = 0; i < 12; ++i) x[i] = _mm256_fmadd_ps(x[i], a, b);
    __m256 s = x[0];
    for (int i = 1; i < 12; ++i) s = _mm256_add_ps(s, x[i]);
    __m128 h = _mm_add_ps(_mm256_castps256_ps128(s), _mm256_extractf128_ps(s, 1));
    h = _mm_add_ps(h, _mm_movehl_ps(h, h));               // lanes 0+2, 1+3
    return _mm_cvtss_f32(_mm_add_ss(h, _mm_movehdup_ps(h)));  // + lane 1
}

// 32 u8 x s8 products per (maddubs, madd, add) triple; the products read the accumulator (so nothing can be hoisted
// out of the loop) and 12 independent chains cover the triple's ~11-cycle latency.
int32_t peak_loop_int8_avx2(int64_t iters) {
    const __m256i b = _mm256_set1_epi8(-2), ones = _mm256_set1_epi16(1);
    __m256i x[12];
    for (int i = 0; i < 12; ++i) x[i] = _mm256_set1_epi32(i);
    for (int64_t it = 0; it < iters; ++it)
        for (int i = 0; i < 12; ++i)
            x[i] = _mm256_add_epi32(x[i], _mm256_madd_epi16(_mm256_maddubs_epi16(x[i], b), ones));
    __m256i s = x[0];
    for (int i = 1; i < 12; ++i) s = _mm256_add_epi32(s, x[i]);
    const __m128i h = _mm_add_epi32(_mm256_castsi256_si128(s), _mm256_extracti128_si256(s, 1));
    // summed as unsigned: the lanes wrap by design, and a signed int overflow is undefined behaviour
    return static_cast<int32_t>(uint32_t(_mm_cvtsi128_si32(h)) + uint32_t(_mm_extract_epi32(h, 1)) +
                                uint32_t(_mm_extract_epi32(h, 2)) + uint32_t(_mm_extract_epi32(h, 3)));
}

uint64_t peak_read_avx2(const uint8_t* p, size_t bytes) {
    __m256i acc[8];
    for (int i = 0; i < 8; ++i) acc[i] = _mm256_setzero_si256();
    size_t o = 0;
    for (; o + 256 <= bytes; o += 256)
        for (int i = 0; i < 8; ++i)
            acc[i] = _mm256_add_epi64(acc[i], _mm256_loadu_si256(reinterpret_cast<const __m256i*>(p + o + 32 * i)));
    __m256i s = acc[0];
    for (int i = 1; i < 8; ++i) s = _mm256_add_epi64(s, acc[i]);
    const __m128i h = _mm_add_epi64(_mm256_castsi256_si128(s), _mm256_extracti128_si256(s, 1));
    return uint64_t(_mm_cvtsi128_si64(h)) + uint64_t(_mm_extract_epi64(h, 1));  // unsigned: wrapping is defined
}

}  // namespace kern
}  // namespace tp
