#include "runtime/proprio.h"

#include <cmath>

#include "base/error.h"

namespace tp {

void proprio_token_ids(const ModelConfig& c, const std::vector<double>& q, std::vector<int32_t>& ids,
                       std::vector<int>* bins) {
    if (static_cast<int>(q.size()) != c.d_q)
        fail("proprio: expected ", c.d_q, " values, got ", q.size());
    ids.resize(q.size());
    if (bins) bins->resize(q.size());
    for (size_t k = 0; k < q.size(); ++k) {
        if (!std::isfinite(q[k])) fail("proprio: value at index ", k, " is ", q[k], " (must be finite)");
        // Double precision, in exactly the written order (spec 9.10).
        double n = (q[k] - c.proprio_mean[k]) / c.proprio_std[k];
        double clipped = n < c.q_min ? c.q_min : (n > c.q_max ? c.q_max : n);
        int b = static_cast<int>(std::floor((clipped - c.q_min) / (c.q_max - c.q_min) * (c.n_bins - 1)));
        if (b < 0) b = 0;
        if (b > c.n_bins - 1) b = c.n_bins - 1;
        ids[k] = c.vocab_V - 1 - b;
        if (bins) (*bins)[k] = b;
    }
}

}  // namespace tp
