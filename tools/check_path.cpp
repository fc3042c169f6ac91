// `thinkproprio check-path`: the safety shield on one action chunk, without running a model.
#include <cstdio>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "base/error.h"
#include "formats/gguf.h"
#include "formats/npy.h"
#include "formats/text_file.h"
#include "shield/geometry.h"
#include "shield/scene.h"
#include "tools/command.h"
#include "tools/observation_args.h"
#include "tools/shield_cli.h"

namespace {

// CHUNK.npy (float32 / float64, n_steps x action_dim), or CHUNK.json: the `actions` array as `run --json` prints
// it, or the whole `run --json` object.
std::vector<float> load_chunk(const std::string& path, int* n_steps, int* action_dim) {
    if (path.size() >= 4 && path.compare(path.size() - 4, 4, ".npy") == 0) {
        std::vector<int64_t> shape;
        std::vector<float> a = tp::read_npy_f32(path, &shape);
        if (shape.size() != 2 || shape[0] < 1 || shape[1] < 6)
            tp::fail(path, ": actions must have shape (n_steps, action_dim >= 6), got ", tp::shape_string(shape));
        *n_steps = static_cast<int>(shape[0]);
        *action_dim = static_cast<int>(shape[1]);
        return a;
    }
    nlohmann::json j;
    try {
        j = nlohmann::json::parse(tp::shield::mark_nonfinite(tp::read_text_file(path, "actions")));
    } catch (const nlohmann::json::exception& e) {
        tp::fail(path, ": bad JSON: ", e.what());
    }
    if (j.is_object() && j.contains("actions")) j = j["actions"];
    if (!j.is_array() || j.empty()) tp::fail(path, ": expected a non-empty list of action rows (or an object with 'actions')");
    std::vector<float> a;
    for (size_t t = 0; t < j.size(); ++t) {
        const auto& row = j[t];
        if (!row.is_array() || row.size() < 6) tp::fail(path, ": actions[", t, "] must be a list of >= 6 numbers");
        if (t > 0 && row.size() != j[0].size())
            tp::fail(path, ": actions[", t, "] has ", row.size(), " values, actions[0] has ", j[0].size());
        for (size_t k = 0; k < row.size(); ++k) {
            if (const std::string nf = tp::shield::nonfinite_token(row[k]); !nf.empty())
                tp::fail(path, ": actions[", t, "][", k, "] is ", nf, " (must be a finite number)");
            if (!row[k].is_number()) tp::fail(path, ": actions[", t, "][", k, "] is not a number");
            a.push_back(row[k].get<float>());
        }
    }
    *n_steps = static_cast<int>(j.size());
    *action_dim = static_cast<int>(j[0].size());
    return a;
}

void print_vec(const tp::shield::Vec3& v) { std::printf("%+8.4f %+8.4f %+8.4f", v.x, v.y, v.z); }

int check_path_main(int argc, char** argv) {
    std::vector<std::string> args = tp_cli::join_proprio_argument(argc, argv);
    std::vector<char*> cargs;
    for (auto& a : args) cargs.push_back(a.data());

    CLI::App app("Check one action chunk with the safety shield: integrate it from the robot state into tool poses "
                 "and collision-check every pose and the volume swept between them (docs/shield.md).",
                 "thinkproprio check-path");
    std::string actions_path, model_path;
    tp_cli::ObservationArgs state;  // only --proprio: parsed as run parses it
    bool json = false;
    tp_cli::ShieldCli shield;
    app.add_option("--proprio", state.proprio_text, "robot state, comma-separated (negatives allowed)")->required();
    app.add_option("--actions", actions_path, "the chunk: CHUNK.json (the actions array of run --json, or its whole "
                   "output) or CHUNK.npy (n_steps x action_dim)")->required()->check(CLI::ExistingFile);
    app.add_option("--model", model_path, "read the motion model from this GGUF's metadata (thinkproprio.motion.*)")
        ->check(CLI::ExistingFile);
    app.add_flag("--json", json, "print one JSON object (the shield object of run --json)");
    shield.add_options(app, "--policy", true);
    tp_cli::parse_or_exit(app, static_cast<int>(cargs.size()), cargs.data());
    if (!tp_cli::parse_observation_args(app, state)) return 2;
    const std::vector<double>& proprio = state.proprio;

    std::unique_ptr<tp::GGUFReader> model;
    if (!model_path.empty()) model = std::make_unique<tp::GGUFReader>(model_path);
    shield.load(model.get());
    int n_steps = 0, action_dim = 0;
    const std::vector<float> actions = load_chunk(actions_path, &n_steps, &action_dim);
    const tp_cli::ShieldCli::Outcome o = shield.check(proprio, actions, n_steps, action_dim);

    if (json) {
        std::printf("%s\n", o.json.dump().c_str());
        return 0;
    }
    const auto& v = o.verdict;
    std::printf("start: position ");
    print_vec(v.start.position);
    std::printf(" m, orientation ");
    print_vec(tp::shield::euler_from_rotation(v.start.rotation));
    std::printf(" rad\n  step   x        y        z       verdict\n");
    for (size_t t = 0; t < v.steps.size(); ++t) {
        const auto& s = v.steps[t];
        std::printf("  %4zu ", t);
        print_vec(s.pose.position);
        std::string what;
        if (s.collision) {
            char buf[200];
            std::snprintf(buf, sizeof buf, "collides with '%s', depth %.4f m%s", shield.scene.obstacles[s.obstacle].name.c_str(),
                          s.contact.depth, s.swept_only ? " (swept volume only)" : "");
            what = buf;
        }
        if (s.outside_workspace) {
            char buf[100];
            std::snprintf(buf, sizeof buf, "%sleaves the workspace by %.4f m", what.empty() ? "" : "; ", s.workspace_excess);
            what += buf;
        }
        std::printf("  %s\n", what.empty() ? "ok" : what.c_str());
    }
    std::printf("%s\n", o.line.c_str());
    if (o.executed != actions) {
        std::printf("chunk to execute (%s):\n", shield.policy.c_str());
        for (int t = 0; t < n_steps; ++t) {
            std::printf("  %4d", t);
            for (int k = 0; k < action_dim; ++k) std::printf(" %+8.4f", o.executed[static_cast<size_t>(t) * action_dim + k]);
            std::printf("\n");
        }
    }
    return 0;
}

tp_cli::Command cmd("check-path", "safety shield: collision-check an action chunk against a scene (libccd)",
                    &check_path_main);

}  // namespace
