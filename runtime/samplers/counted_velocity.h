// Internal to runtime/samplers/: every velocity call of every sampler goes through CountedVelocity, which counts
// it (the NFE every prediction reports), rejects a non-finite velocity (a NonFiniteError naming the sampler, t and
// the evaluation), and records it when asked (--dump, tests).
#pragma once
#include <sstream>
#include <vector>

#include "base/error.h"
#include "runtime/finite_check.h"
#include "runtime/samplers/sampler.h"

namespace tp {

struct CountedVelocity {
    VelocityRef velocity;
    int dim;
    const SamplerSpec& spec;
    SamplerStats& stats;
    std::vector<std::vector<float>>* record;

    void operator()(const float* z, double t, float* v) {
        velocity(z, t, v);
        const int64_t evaluation = stats.nfe++;
        if (record) record->emplace_back(v, v + dim);  // before the check: the failing velocity is kept for debugging
        if (first_non_finite(v, static_cast<size_t>(dim)) != static_cast<size_t>(dim)) {
            std::ostringstream stage;
            stage << "velocity at t = " << t << " (sampler " << sampler_spec_string(spec) << ", evaluation "
                  << evaluation << ")";
            throw_non_finite(stage.str(), v, static_cast<size_t>(dim), 0, "");
        }
    }
};

}  // namespace tp
