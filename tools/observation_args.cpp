#include "tools/observation_args.h"

#include <cstdio>
#include <cstdlib>

#include "analysis/image_file.h"
#include "base/error.h"
#include "formats/npy.h"

namespace tp_cli {

void add_observation_options(CLI::App& app, ObservationArgs& args, bool required) {
    app.add_option("--static", args.static_path, "static camera image (PNG / JPEG)")->required(required)->check(CLI::ExistingFile);
    app.add_option("--gripper", args.gripper_path, "gripper camera image (PNG / JPEG)")->required(required)->check(CLI::ExistingFile);
    app.add_option("--instruction", args.instruction, "task instruction (may be empty)")->required(required);
    app.add_option("--proprio", args.proprio_text, "robot state, comma-separated (d_q values; negatives allowed)");
    auto* noise_opt = app.add_option("--noise", args.noise_path, "float32 .npy (act_window x action_dim): initial z at t = 1")
                          ->check(CLI::ExistingFile);
    app.add_option("--seed", args.seed, "draw the initial z from the documented generator (SplitMix64 + Box-Muller)")
        ->excludes(noise_opt);
}

void add_bench_observation_options(CLI::App& app, std::string& static_path, std::string& gripper_path,
                                   std::string& instruction, std::string& proprio_text) {
    const std::string demo = std::string(THINKPROPRIO_SOURCE_DIR) + "/tests/data/demo/";
    static_path = demo + "static.png";
    gripper_path = demo + "gripper.png";
    instruction = "push the red block to the left";
    proprio_text = "0.02,-0.01,0.05,3.14,0.0,1.57,0.06,0.0,-0.48,0.0,-1.99,-0.02,1.5,0.79,1.0";
    app.add_option("--static", static_path, "static image (default: tests/data/demo/static.png)")->check(CLI::ExistingFile);
    app.add_option("--gripper", gripper_path, "gripper image")->check(CLI::ExistingFile);
    app.add_option("--instruction", instruction, "instruction");
    app.add_option("--proprio", proprio_text, "robot state, comma-separated (FLOWER-mode models ignore it)");
}

std::vector<std::string> join_proprio_argument(int argc, char** argv) {
    std::vector<std::string> args(argv, argv + argc);
    for (size_t i = 1; i + 1 < args.size(); ++i)
        if (args[i] == "--proprio") {
            args[i] = "--proprio=" + args[i + 1];
            args.erase(args.begin() + static_cast<long>(i) + 1);
        }
    return args;
}

std::vector<double> parse_proprio(const std::string& text) {
    std::vector<double> out;
    if (text.empty()) return out;
    size_t pos = 0;
    int index = 0;
    while (true) {
        size_t comma = text.find(',', pos);
        std::string item = text.substr(pos, comma == std::string::npos ? std::string::npos : comma - pos);
        size_t b = item.find_first_not_of(" \t"), e = item.find_last_not_of(" \t");
        item = b == std::string::npos ? "" : item.substr(b, e - b + 1);
        char* end = nullptr;
        double v = std::strtod(item.c_str(), &end);
        if (item.empty() || *end != '\0')
            throw CLI::ValidationError("--proprio", "value at index " + std::to_string(index) + " ('" + item + "') is not a number");
        out.push_back(v);
        if (comma == std::string::npos) break;
        pos = comma + 1;
        ++index;
    }
    return out;
}

bool parse_observation_args(const CLI::App& app, ObservationArgs& args) {
    try {
        args.proprio = parse_proprio(args.proprio_text);
    } catch (const CLI::ValidationError& e) {
        std::fprintf(stderr, "%s: %s (see --help)\n", app.get_name().c_str(), e.what());
        return false;
    }
    return true;
}

std::unique_ptr<LoadedObservation> load_observation(const ObservationArgs& args, const tp::Model& m) {
    const tp::ModelConfig& c = m.config();
    auto lo = std::make_unique<LoadedObservation>();
    lo->static_view = tp::load_image(args.static_path);
    lo->gripper_view = tp::load_image(args.gripper_path);
    lo->obs = tp::observation_from_images(lo->static_view, lo->gripper_view);
    lo->obs.instruction = args.instruction;
    lo->obs.proprio = args.proprio;
    lo->obs.seed = args.seed;
    if (!args.noise_path.empty()) {
        std::vector<int64_t> shape;
        lo->noise = tp::read_npy_f32(args.noise_path, &shape);
        if (shape != std::vector<int64_t>{c.act_window, c.action_dim})
            tp::fail(args.noise_path, ": noise must have shape (", c.act_window, ", ", c.action_dim, ")");
        lo->obs.noise = lo->noise.data();
    }
    return lo;
}

}  // namespace tp_cli
