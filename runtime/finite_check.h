// Non-finite detection at stage boundaries: a NaN or an Inf must never reach the caller as an action. Corrupt
// weights or extreme inputs make one stage produce a non-finite value first and every later stage inherit it, so
// policy_predict checks each stage's output in order and reports the first stage that produced one.
#pragma once
#include <cstddef>
#include <string>

#include "base/error.h"

namespace tp {

// A stage produced NaN or Inf. The C API returns TP_ERR_NONFINITE for it; the CLI exits 1.
struct NonFiniteError : Error {
    explicit NonFiniteError(const std::string& what) : Error(what) {}
};

// Index of the first NaN / Inf in x[0..n), or n when all are finite.
size_t first_non_finite(const float* x, size_t n);

// Throws NonFiniteError naming the stage and the first bad element of x[0..n) as (row, column) of row_len-long rows,
// e.g. "non-finite value (nan) in the encoder output at token 12, element 5 ...".
[[noreturn]] void throw_non_finite(const std::string& stage, const float* x, size_t n, size_t row_len,
                                   const char* row_name);

// Throws (as above) when x[0..n) holds a NaN or an Inf; allocates nothing when all values are finite.
inline void check_stage_finite(const char* stage, const float* x, size_t n, size_t row_len, const char* row_name) {
    if (first_non_finite(x, n) != n) throw_non_finite(stage, x, n, row_len, row_name);
}

}  // namespace tp
