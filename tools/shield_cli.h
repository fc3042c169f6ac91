// The safety-shield options `check-path` and `run --scene` share: the scene, the policy, the tool shape and the
// motion-model overrides; and the check itself, with its JSON object and text line.
#pragma once
#include <string>
#include <vector>

#include <CLI/CLI.hpp>
#include <nlohmann/json.hpp>

#include "shield/shield.h"

namespace tp {
class GGUFReader;
}

namespace tp_cli {

struct ShieldCli {
    std::string scene_path, policy = "report";
    std::string tool, tool_offset;
    std::string position_index, orientation_index, gripper_action_index, gripper_state_index, frame;
    double translation_scale = 0, rotation_scale = 0, clearance = 0;
    bool no_swept = false;

    // Registers the options in a "Safety shield" group; the policy option is called policy_flag ("--policy" for
    // check-path, "--shield-policy" for run). Malformed values are argument errors (exit 2).
    void add_options(CLI::App& app, const std::string& policy_flag, bool scene_required);
    bool enabled() const { return !scene_path.empty(); }

    // Loads the scene and builds the parameters: the motion model from `model`'s metadata when given (else
    // CALVIN's defaults), then the command-line overrides. A bad scene is a tp::Error (exit 1). Call it before
    // any work, so nothing runs on a bad scene.
    void load(const tp::GGUFReader* model);

    struct Outcome {
        tp::shield::ChunkVerdict verdict;
        std::vector<float> executed;  // the chunk after the policy
        nlohmann::json json;          // the `shield` object
        std::string line;             // one line for the text output
    };
    Outcome check(const std::vector<double>& proprio, const std::vector<float>& actions, int n_steps,
                  int action_dim) const;

    tp::shield::Scene scene;
    tp::shield::ShieldParams params;
};

}  // namespace tp_cli
