// Deviations between two runs of the policy, accumulated over observations: of the action chunks (max / mean
// absolute difference before and after clamping, chunks whose clamped values differ by more than a tolerance; used
// by `thinkproprio samplers` and `quant-report`) and of one stage's output (max absolute and relative RMS
// difference; `quant-report`).
#pragma once
#include <cstddef>
#include <vector>

namespace tp {

struct ActionDeviation {
    double max_pre = 0, sum_pre = 0, max_clamped = 0, sum_clamped = 0;
    long n_values = 0;
    int n_chunks = 0;
    int n_chunks_over = 0;  // chunks whose clamped values differ from the reference's by more than `tol` somewhere
    // Adds one chunk against its reference (all four vectors of the same length); returns the chunk's largest
    // clamped difference.
    double add(const std::vector<float>& pre, const std::vector<float>& clamped, const std::vector<float>& ref_pre,
               const std::vector<float>& ref_clamped, double tol);
    double mean_pre() const { return n_values ? sum_pre / n_values : 0.0; }
    double mean_clamped() const { return n_values ? sum_clamped / n_values : 0.0; }
};

// One stage's output against the reference's, over the observations where both have the same shape.
struct StageDeviation {
    int n = 0;                  // observations compared
    double max_abs = 0;         // largest |x - ref| of any element
    double max_rel_rms = 0;     // largest RMS(x - ref) / RMS(ref) of one observation
    double sum_rel_rms = 0;
    double mean_rel_rms() const { return n ? sum_rel_rms / n : 0.0; }
};

struct ArrayDifference {
    double max_abs = 0, rel_rms = 0;  // rel_rms: RMS(x - ref) / RMS(ref); 0 / 0 is 0, x / 0 is +inf
};
ArrayDifference array_difference(const float* x, const float* ref, size_t n);
// Adds one observation's difference (x and ref of equal size, checked by the caller).
void add_difference(StageDeviation& s, const ArrayDifference& d);

}  // namespace tp
