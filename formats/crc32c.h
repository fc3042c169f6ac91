// CRC-32C (Castagnoli polynomial 0x1EDC6F41, reflected 0x82F63B78; init and final xor 0xFFFFFFFF), as iSCSI,
// ext4 and Btrfs use it: crc32c("123456789") = 0xE3069283. The per-tensor checksums of GGUF files written by the
// converter (docs/gguf-layout.md). SSE4.2's crc32 instruction when the CPU has it (crc32c_sse42.cpp), else a
// portable slicing-by-8 table; both give the same values (tests/crc32c_test.cpp).
#pragma once
#include <cstddef>
#include <cstdint>

namespace tp {

// CRC of data[0..n). To checksum in pieces pass the previous result: crc32c(b, nb, crc32c(a, na)).
uint32_t crc32c(const void* data, size_t n, uint32_t crc = 0);

// The portable implementation, always available (the reference the accelerated one is tested against).
uint32_t crc32c_portable(const void* data, size_t n, uint32_t crc = 0);

// Which implementation crc32c uses on this CPU: "sse4.2" or "portable".
const char* crc32c_implementation();

}  // namespace tp
