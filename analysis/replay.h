// Running a model over an episode's steps: the loop behind `thinkproprio replay` and `selection-stats MODEL
// --episode`. Step k's noise comes from episode_step_seed(seed_base, k); everything else is `run`'s step.
#pragma once
#include <functional>
#include <string>
#include <vector>

#include "analysis/episode.h"
#include "analysis/results.h"
#include "runtime/model.h"
#include "runtime/policy.h"

namespace tp {

struct ReplayOptions {
    int threads = 1;
    uint64_t seed_base = 0;
    PolicyOptions policy;  // image_size (0: the model's), sampler (default: the model's)
};

// Runs the steps listed in `steps` (each in [0, n_steps)) in the order given and calls on_step after each.
// model_name is what the results lines record as "model" (the file name). Call check_episode_for_model first.
void replay_episode(const Model& m, const std::string& model_name, const Episode& ep, const ReplayOptions& opt,
                    const std::vector<int>& steps,
                    const std::function<void(const StepIdentity&, const PolicyResult&)>& on_step);

// The record the analysis tools need, straight from a step's result (what parse_results_line reads back).
StepRecord step_record(const StepIdentity& id, const PolicyResult& r);

}  // namespace tp
