// Internal to runtime/samplers/: every velocity call of every sampler goes through CountedVelocity, which counts
// it (the NFE every prediction reports), rejects a non-finite velocity, and records it when asked (--dump, tests).
#pragma once
#include <cmath>
#include <vector>

#include "base/error.h"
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
        ++stats.nfe;
        if (record) record->emplace_back(v, v + dim);  // before the check: the failing velocity is kept for debugging
        for (int i = 0; i < dim; ++i)
            if (!std::isfinite(v[i]))
                fail("sampler ", sampler_spec_string(spec), ": the velocity at t = ", t, " is not finite (index ", i,
                     ")");
    }
};

}  // namespace tp
