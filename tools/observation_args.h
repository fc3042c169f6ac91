// The single-observation arguments `run` and `overlay` share: --static, --gripper, --instruction, --proprio,
// --noise / --seed. One definition, so the two commands accept exactly the same observations.
#pragma once
#include <memory>
#include <string>
#include <vector>

#include <CLI/CLI.hpp>

#include "runtime/image.h"
#include "runtime/model.h"
#include "runtime/policy.h"

namespace tp_cli {

struct ObservationArgs {
    std::string static_path, gripper_path, instruction, proprio_text, noise_path;
    uint64_t seed = 0;
    std::vector<double> proprio;  // parse_proprio(proprio_text), filled by parse_observation_args
};

// Adds the options to app; required: --static, --gripper and --instruction must be given (`overlay` checks them
// itself, as its episode mode does without them).
void add_observation_options(CLI::App& app, ObservationArgs& args, bool required = true);

// The observation `bench` and `bench-selector` time unless told otherwise: the demo views (tests/data/demo), one
// instruction and one robot state. Sets those defaults and adds --static, --gripper, --instruction, --proprio.
void add_bench_observation_options(CLI::App& app, std::string& static_path, std::string& gripper_path,
                                   std::string& instruction, std::string& proprio_text);

// argv with "--proprio -0.5,0.1" rewritten to "--proprio=-0.5,0.1" (CLI11 would read "-0.5,0.1" as an option).
std::vector<std::string> join_proprio_argument(int argc, char** argv);

// "-0.5,0.1, 3" -> values; an unparsable item is a CLI::ValidationError naming its index.
std::vector<double> parse_proprio(const std::string& text);

// After app.parse: parses --proprio into args.proprio. On a bad value prints one line and returns false (the caller
// exits 2, as for any argument error).
bool parse_observation_args(const CLI::App& app, ObservationArgs& args);

// The decoded images, noise and the Observation pointing into them (keep this object alive while obs is used).
struct LoadedObservation {
    tp::RgbImage static_view, gripper_view;
    std::vector<float> noise;
    tp::Observation obs;
};
// Decodes the images and reads --noise (shape checked against the model: tp::Error naming the file).
std::unique_ptr<LoadedObservation> load_observation(const ObservationArgs& args, const tp::Model& m);

}  // namespace tp_cli
