// `thinkproprio run`: one control step on two images, an instruction and a robot state.
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "base/error.h"
#include "formats/npy.h"
#include "runtime/image.h"
#include "runtime/model.h"
#include "runtime/policy.h"
#include "tools/command.h"

namespace {

// "-0.5,0.1, 3" -> values; an unparsable item is an argument error naming its index.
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

template <typename T>
std::vector<int64_t> to_i64(const std::vector<T>& v) { return std::vector<int64_t>(v.begin(), v.end()); }

void dump_intermediates(const std::string& dir, const tp::PolicyResult& r, const tp::ModelConfig& c) {
    namespace fs = std::filesystem;
    fs::create_directories(dir);
    const int64_t D = c.text_d, T = c.act_window, A = c.action_dim;
    auto p = [&](const char* name) { return (fs::path(dir) / name).string(); };
    tp::write_npy_f32(p("noise.npy"), {T, A}, r.noise.data());
    tp::write_npy_f32(p("pixel_static.npy"), {3, static_cast<int64_t>(std::lround(std::sqrt(r.pixel_static.size() / 3.0))),
                                              static_cast<int64_t>(std::lround(std::sqrt(r.pixel_static.size() / 3.0)))},
                      r.pixel_static.data());
    const int64_t g = r.davit_grid;
    tp::write_npy_f32(p("davit_static.npy"), {g * g, static_cast<int64_t>(r.davit_static.size()) / (g * g)}, r.davit_static.data());
    tp::write_npy_f32(p("visual_tokens.npy"), {r.n_visual_tokens, D}, r.visual_tokens.data());
    if (!r.selector_lang_argmax.empty()) {
        auto la = to_i64(r.selector_lang_argmax), pa = to_i64(r.selector_prop_argmax);
        tp::write_npy_i64(p("selector_lang_argmax.npy"), {static_cast<int64_t>(la.size())}, la.data());
        tp::write_npy_i64(p("selector_prop_argmax.npy"), {static_cast<int64_t>(pa.size())}, pa.data());
        tp::write_npy_f32(p("context_token.npy"), {D}, r.context_token.data());
    }
    tp::write_npy_f32(p("encoder_input.npy"), {r.n_encoder_tokens, D}, r.encoder_input.data());
    tp::write_npy_f32(p("encoder_output.npy"), {r.n_encoder_tokens, D}, r.encoder_output.data());
    tp::write_npy_f32(p("context.npy"), {r.n_encoder_tokens, c.dit_dim}, r.context.data());
    for (size_t k = 0; k < r.velocities.size(); ++k)
        tp::write_npy_f32(p(("velocity_step" + std::to_string(k) + ".npy").c_str()), {T, A}, r.velocities[k].data());
    tp::write_npy_f32(p("actions_preclamp.npy"), {T, A}, r.actions_preclamp.data());
    tp::write_npy_f32(p("actions.npy"), {T, A}, r.actions.data());
    auto ids = to_i64(r.token_ids), pids = to_i64(r.proprio_ids);
    tp::write_npy_i64(p("token_ids.npy"), {static_cast<int64_t>(ids.size())}, ids.data());
    tp::write_npy_i64(p("proprio_ids.npy"), {static_cast<int64_t>(pids.size())}, pids.data());
}

nlohmann::json chunk_json(const std::vector<float>& a, int T, int A) {
    nlohmann::json rows = nlohmann::json::array();
    for (int t = 0; t < T; ++t) {
        nlohmann::json row = nlohmann::json::array();
        for (int k = 0; k < A; ++k) row.push_back(a[static_cast<size_t>(t) * A + k]);
        rows.push_back(row);
    }
    return rows;
}

std::string join(const std::vector<int>& v) {
    std::string s;
    for (size_t i = 0; i < v.size(); ++i) s += (i ? " " : "") + std::to_string(v[i]);
    return s;
}

int run_main(int argc, char** argv) {
    // Let "--proprio -0.5,0.1" through: CLI11 would read "-0.5,0.1" as an option.
    std::vector<std::string> args(argv, argv + argc);
    for (size_t i = 1; i + 1 < args.size(); ++i)
        if (args[i] == "--proprio") {
            args[i] = "--proprio=" + args[i + 1];
            args.erase(args.begin() + static_cast<long>(i) + 1);
        }
    std::vector<char*> cargs;
    for (auto& a : args) cargs.push_back(a.data());

    CLI::App app("Run the policy on one observation: two camera images, an instruction and a robot state.",
                 "thinkproprio run");
    std::string model_path, static_path, gripper_path, instruction, proprio_text, noise_path, dump_dir;
    uint64_t seed = 0;
    int threads = 1, image_size = 0, steps = 0, repeat = 1;
    bool json = false;
    app.add_option("model", model_path, "model.gguf (from thinkproprio convert)")->required()->check(CLI::ExistingFile);
    app.add_option("--static", static_path, "static camera image (PNG / JPEG)")->required()->check(CLI::ExistingFile);
    app.add_option("--gripper", gripper_path, "gripper camera image (PNG / JPEG)")->required()->check(CLI::ExistingFile);
    app.add_option("--instruction", instruction, "task instruction (may be empty)")->required();
    app.add_option("--proprio", proprio_text, "robot state, comma-separated (d_q values; negatives allowed)");
    auto* noise_opt = app.add_option("--noise", noise_path, "float32 .npy (act_window x action_dim): initial z at t = 1")
                          ->check(CLI::ExistingFile);
    app.add_option("--seed", seed, "draw the initial z from the documented generator (SplitMix64 + Box-Muller)")
        ->excludes(noise_opt);
    app.add_option("--threads", threads, "worker threads")->check(CLI::Range(1, 256));
    app.add_option("--image-size", image_size, "bring images to this size (default: the model's image_size)")
        ->check(CLI::Range(16, 4096));
    app.add_option("--steps", steps, "Euler steps (default: the model's num_sampling_steps)")->check(CLI::Range(1, 1000));
    app.add_option("--repeat", repeat, "run the step N times on the same state (the first run pays for page faults "
                   "on the mapped weights); timings are those of the last run")->check(CLI::Range(1, 10000));
    app.add_flag("--json", json, "print one JSON object");
    app.add_option("--dump", dump_dir, "write .npy files of the intermediates into this folder");
    tp_cli::parse_or_exit(app, static_cast<int>(cargs.size()), cargs.data());

    std::vector<double> proprio;
    try {
        proprio = parse_proprio(proprio_text);
    } catch (const CLI::ValidationError& e) {
        std::fprintf(stderr, "%s: %s (see --help)\n", app.get_name().c_str(), e.what());
        return 2;
    }

    auto model = tp::Model::load(model_path);
    const tp::ModelConfig& c = model->config();
    tp::RgbImage st = tp::load_image(static_path), gr = tp::load_image(gripper_path);
    std::vector<float> noise;
    tp::Observation obs = tp::observation_from_images(st, gr);
    obs.instruction = instruction;
    obs.proprio = proprio;
    obs.seed = seed;
    if (!noise_path.empty()) {
        std::vector<int64_t> shape;
        noise = tp::read_npy_f32(noise_path, &shape);
        if (shape != std::vector<int64_t>{c.act_window, c.action_dim})
            tp::fail(noise_path, ": noise must have shape (", c.act_window, ", ", c.action_dim, ")");
        obs.noise = noise.data();
    }
    tp::PolicyOptions opt;
    opt.image_size = image_size;
    opt.n_steps = steps;
    opt.keep_intermediates = !dump_dir.empty();
    tp::PolicyState state(*model, threads);
    tp::PolicyResult r;
    double first_ms = 0, sum_ms = 0;
    for (int i = 0; i < repeat; ++i) {
        tp::policy_predict(*model, state, obs, opt, r);
        if (i == 0) first_ms = r.timings.total;
        sum_ms += r.timings.total;
    }
    if (!dump_dir.empty()) dump_intermediates(dump_dir, r, c);

    const int T = c.act_window, A = c.action_dim;
    if (json) {
        nlohmann::json j;
        j["actions"] = chunk_json(r.actions, T, A);
        j["actions_preclamp"] = chunk_json(r.actions_preclamp, T, A);
        j["kept"] = {{"lang", r.kept_lang}, {"prop", r.kept_prop}, {"union", r.kept}};
        j["token_ids"] = r.token_ids;
        j["proprio_ids"] = r.proprio_ids;
        j["n_encoder_tokens"] = r.n_encoder_tokens;
        j["timings_ms"] = {{"preprocess", r.timings.preprocess}, {"vision", r.timings.vision},
                           {"selector", r.timings.selector},     {"encoder", r.timings.encoder},
                           {"action", r.timings.action},         {"total", r.timings.total}};
        std::printf("%s\n", j.dump().c_str());
        return 0;
    }
    std::printf("action chunk (%d x %d, clamped to [-1, 1]):\n  step", T, A);
    for (int k = 0; k < A; ++k) std::printf("   a%-5d", k);
    std::printf("\n");
    for (int t = 0; t < T; ++t) {
        std::printf("  %4d", t);
        for (int k = 0; k < A; ++k) std::printf(" %+8.4f", r.actions[static_cast<size_t>(t) * A + k]);
        std::printf("\n");
    }
    if (model->has_selector()) {
        std::printf("kept visual tokens: %zu of %d (instruction only %d, proprio only %d, both %d)\n", r.kept.size(),
                    r.n_visual_tokens, r.lang_only, r.prop_only, r.both);
        std::printf("  kept: %s\n", join(r.kept).c_str());
    } else {
        std::printf("FLOWER mode: all %d visual tokens used\n", r.n_visual_tokens);
    }
    std::printf("encoder tokens: %d (prompt %zu ids, proprio %zu ids)\n", r.n_encoder_tokens, r.token_ids.size(),
                r.proprio_ids.size());
    std::printf("timings (ms, %d thread%s): preprocess %.1f  vision %.1f  selector %.2f  encoder %.1f  action %.1f  "
                "total %.1f\n",
                threads, threads == 1 ? "" : "s", r.timings.preprocess, r.timings.vision, r.timings.selector,
                r.timings.encoder, r.timings.action, r.timings.total);
    if (repeat > 1)
        std::printf("repeat %d: first step %.1f ms, mean of the other %d steps %.1f ms\n", repeat, first_ms, repeat - 1,
                    (sum_ms - first_ms) / (repeat - 1));
    return 0;
}

tp_cli::Command cmd("run", "run the policy on one observation (images, instruction, proprio)", &run_main);

}  // namespace
