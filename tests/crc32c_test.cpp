// CRC-32C (formats/crc32c.h): the published check value, the accelerated path against the portable one at every
// length and alignment, and chaining.
#include <cstdint>
#include <cstring>
#include <random>
#include <vector>

#include <gtest/gtest.h>

#include "formats/crc32c.h"

TEST(Crc32c, CheckValuesOfTheStandard) {
    EXPECT_EQ(tp::crc32c("123456789", 9), 0xE3069283u);  // the CRC catalogue's check value for CRC-32/ISCSI
    EXPECT_EQ(tp::crc32c_portable("123456789", 9), 0xE3069283u);
    EXPECT_EQ(tp::crc32c("", 0), 0u);
    const std::vector<uint8_t> zeros(32, 0), ones(32, 0xFF);
    EXPECT_EQ(tp::crc32c(zeros.data(), 32), 0x8A9136AAu);  // RFC 3720, B.4
    EXPECT_EQ(tp::crc32c(ones.data(), 32), 0x62A8AB43u);
}

TEST(Crc32c, AcceleratedEqualsPortableAtEveryLengthAndAlignment) {
    std::printf("  crc32c implementation: %s\n", tp::crc32c_implementation());
    std::mt19937 rng(7);
    std::vector<uint8_t> buf(600);
    for (uint8_t& b : buf) b = static_cast<uint8_t>(rng());
    for (size_t start = 0; start < 8; ++start)
        for (size_t n = 0; start + n <= buf.size(); n += (n < 80 ? 1 : 37))
            ASSERT_EQ(tp::crc32c(buf.data() + start, n), tp::crc32c_portable(buf.data() + start, n))
                << "start " << start << " n " << n;
    // chaining: the CRC of a + b from the CRC of a
    for (size_t cut : {size_t(0), size_t(1), size_t(7), size_t(8), size_t(300), buf.size()})
        EXPECT_EQ(tp::crc32c(buf.data() + cut, buf.size() - cut, tp::crc32c(buf.data(), cut)),
                  tp::crc32c(buf.data(), buf.size()));
}
