// The shield's verdict as JSON (the `shield` object of `run --json` and the output of `check-path --json`) and as
// one line of text. Schema: docs/shield.md.
#pragma once
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "shield/shield.h"

namespace tp::shield {

// `executed` is the chunk after the policy (apply_policy), n_steps x action_dim.
nlohmann::json verdict_json(const Scene& scene, const ShieldParams& p, const ChunkVerdict& v,
                            const std::vector<float>& executed, int action_dim);

// "shield (report, 3 obstacles): UNSAFE from step 4: step 4 collides with 'wall' (depth 0.0040 m, swept only); ..."
std::string verdict_line(const Scene& scene, const ShieldParams& p, const ChunkVerdict& v);

}  // namespace tp::shield
