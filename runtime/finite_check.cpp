#include "runtime/finite_check.h"

#include <cmath>
#include <cstdint>
#include <cstring>

namespace tp {

size_t first_non_finite(const float* x, size_t n) {
    // Blocks of 64 are tested branch-free on the exponent bits (the compiler vectorises this), so the check costs a
    // fraction of a percent of any stage; only a block that has a non-finite value is searched element by element.
    constexpr size_t kBlock = 64;
    size_t i = 0;
    for (; i + kBlock <= n; i += kBlock) {
        uint32_t bad = 0;
        for (size_t k = 0; k < kBlock; ++k) {
            uint32_t bits;
            std::memcpy(&bits, x + i + k, sizeof(bits));
            bad |= static_cast<uint32_t>((bits & 0x7f800000u) == 0x7f800000u);
        }
        if (bad) break;
    }
    for (; i < n; ++i)
        if (!std::isfinite(x[i])) return i;
    return n;
}

void throw_non_finite(const std::string& stage, const float* x, size_t n, size_t row_len, const char* row_name) {
    const size_t i = first_non_finite(x, n);
    if (i == n) throw Error("internal: throw_non_finite(" + stage + ") on finite values");
    std::string where;
    if (row_len > 0 && n > row_len)
        where = std::string(" at ") + row_name + " " + std::to_string(i / row_len) + ", element " +
                std::to_string(i % row_len);
    else
        where = " at element " + std::to_string(i);
    const char* what = std::isnan(x[i]) ? "nan" : (x[i] > 0 ? "inf" : "-inf");
    throw NonFiniteError("non-finite value (" + std::string(what) + ") in the " + stage + where +
                         "; no actions were produced (corrupt weights? check the model with thinkproprio inspect "
                         "--verify)");
}

}  // namespace tp
