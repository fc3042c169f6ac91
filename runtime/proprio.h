// Proprioceptive tokens (spec 9.2): normalise, clip, bin, and map bin b to the vocabulary id V - 1 - b.
#pragma once
#include <cstdint>
#include <vector>

#include "runtime/config.h"

namespace tp {

// Throws tp::Error naming the index for NaN / Inf values and the expected length for a wrong-length vector.
// ids receives tau_k, bins (optional) b_k; both are resized, so a reused vector is not reallocated.
void proprio_token_ids(const ModelConfig& c, const std::vector<double>& q, std::vector<int32_t>& ids,
                       std::vector<int>* bins);

}  // namespace tp
