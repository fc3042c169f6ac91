// CRC-32C with SSE4.2's crc32 instruction (compiled with -msse4.2 by its file name; used only when the CPU has it).
#include <nmmintrin.h>

#include <cstdint>
#include <cstring>

namespace tp {

uint32_t crc32c_sse42(const void* data, size_t n, uint32_t crc) {
    const uint8_t* p = static_cast<const uint8_t*>(data);
    uint64_t c = ~crc;
    for (; n >= 8; n -= 8, p += 8) {
        uint64_t v;
        std::memcpy(&v, p, 8);
        c = _mm_crc32_u64(c, v);
    }
    uint32_t c32 = static_cast<uint32_t>(c);
    for (; n > 0; --n, ++p) c32 = _mm_crc32_u8(c32, *p);
    return ~c32;
}

}  // namespace tp
