#include "analysis/deviation.h"

#include <cmath>
#include <limits>

namespace tp {

namespace {
// max that keeps a NaN once seen (std::max(m, NaN) would drop it), so a non-finite output shows in the report
inline void keep_max(double& m, double x) {
    if (x != x || x > m) m = x;
}
}  // namespace

double ActionDeviation::add(const std::vector<float>& pre, const std::vector<float>& clamped,
                            const std::vector<float>& ref_pre, const std::vector<float>& ref_clamped, double tol) {
    double chunk_max = 0;
    for (size_t i = 0; i < clamped.size(); ++i) {
        const double dp = std::fabs(double(pre[i]) - double(ref_pre[i]));
        const double dc = std::fabs(double(clamped[i]) - double(ref_clamped[i]));
        keep_max(max_pre, dp);
        sum_pre += dp;
        keep_max(max_clamped, dc);
        sum_clamped += dc;
        keep_max(chunk_max, dc);
    }
    n_values += static_cast<long>(clamped.size());
    ++n_chunks;
    if (!(chunk_max <= tol)) ++n_chunks_over;  // a NaN counts as differing
    return chunk_max;
}

ArrayDifference array_difference(const float* x, const float* ref, size_t n) {
    ArrayDifference d;
    double ss_diff = 0, ss_ref = 0;
    for (size_t i = 0; i < n; ++i) {
        const double e = double(x[i]) - double(ref[i]);
        keep_max(d.max_abs, std::fabs(e));
        ss_diff += e * e;
        ss_ref += double(ref[i]) * ref[i];
    }
    if (!std::isfinite(ss_diff) || !std::isfinite(ss_ref)) d.rel_rms = std::numeric_limits<double>::quiet_NaN();
    else if (ss_ref > 0) d.rel_rms = std::sqrt(ss_diff / ss_ref);
    else d.rel_rms = ss_diff > 0 ? std::numeric_limits<double>::infinity() : 0.0;
    return d;
}

void add_difference(StageDeviation& s, const ArrayDifference& d) {
    ++s.n;
    keep_max(s.max_abs, d.max_abs);
    keep_max(s.max_rel_rms, d.rel_rms);
    s.sum_rel_rms += d.rel_rms;
}

}  // namespace tp
