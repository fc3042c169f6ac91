#include "formats/crc32c.h"

#include <cstring>

namespace tp {

uint32_t crc32c_sse42(const void* data, size_t n, uint32_t crc);  // crc32c_sse42.cpp

namespace {

struct Tables {
    uint32_t t[8][256];
    Tables() {
        for (uint32_t i = 0; i < 256; ++i) {
            uint32_t c = i;
            for (int k = 0; k < 8; ++k) c = (c >> 1) ^ (0x82F63B78u & (0u - (c & 1u)));
            t[0][i] = c;
        }
        for (uint32_t i = 0; i < 256; ++i)
            for (int s = 1; s < 8; ++s) t[s][i] = (t[s - 1][i] >> 8) ^ t[0][t[s - 1][i] & 0xFF];
    }
};
const Tables& tables() {
    static const Tables tb;
    return tb;
}

using CrcFn = uint32_t (*)(const void*, size_t, uint32_t);
CrcFn choose() {
    __builtin_cpu_init();  // may run before main (static initialisation)
    return __builtin_cpu_supports("sse4.2") ? crc32c_sse42 : crc32c_portable;
}
const CrcFn g_crc = choose();  // chosen once at start-up

}  // namespace

uint32_t crc32c_portable(const void* data, size_t n, uint32_t crc) {
    const Tables& tb = tables();
    const uint8_t* p = static_cast<const uint8_t*>(data);
    uint32_t c = ~crc;
    for (; n >= 8; n -= 8, p += 8) {  // slicing-by-8 (little-endian loads)
        uint32_t lo, hi;
        std::memcpy(&lo, p, 4);
        std::memcpy(&hi, p + 4, 4);
        lo ^= c;
        c = tb.t[7][lo & 0xFF] ^ tb.t[6][(lo >> 8) & 0xFF] ^ tb.t[5][(lo >> 16) & 0xFF] ^ tb.t[4][lo >> 24] ^
            tb.t[3][hi & 0xFF] ^ tb.t[2][(hi >> 8) & 0xFF] ^ tb.t[1][(hi >> 16) & 0xFF] ^ tb.t[0][hi >> 24];
    }
    for (; n > 0; --n, ++p) c = (c >> 8) ^ tb.t[0][(c ^ *p) & 0xFF];
    return ~c;
}

uint32_t crc32c(const void* data, size_t n, uint32_t crc) { return (g_crc ? g_crc : choose())(data, n, crc); }

const char* crc32c_implementation() { return (g_crc ? g_crc : choose()) == crc32c_sse42 ? "sse4.2" : "portable"; }

}  // namespace tp
