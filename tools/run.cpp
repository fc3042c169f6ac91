// `thinkproprio run`: one control step on two images, an instruction and a robot state.
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "analysis/results.h"
#include "base/error.h"
#include "formats/npy.h"
#include "analysis/image_file.h"
#include "runtime/image.h"
#include "runtime/model.h"
#include "runtime/policy.h"
#include "tools/command.h"
#include "tools/observation_args.h"
#include "tools/sampler_cli.h"
#include "tools/shield_cli.h"

namespace {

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

std::string join(const std::vector<int>& v) {
    std::string s;
    for (size_t i = 0; i < v.size(); ++i) s += (i ? " " : "") + std::to_string(v[i]);
    return s;
}

int run_main(int argc, char** argv) {
    std::vector<std::string> args = tp_cli::join_proprio_argument(argc, argv);
    std::vector<char*> cargs;
    for (auto& a : args) cargs.push_back(a.data());

    CLI::App app("Run the policy on one observation: two camera images, an instruction and a robot state.",
                 "thinkproprio run");
    std::string model_path, dump_dir;
    tp_cli::ObservationArgs obs_args;
    int threads = 1, image_size = 0, repeat = 1;
    bool json = false;
    tp::ModelLoadOptions load_opt;
    app.add_option("model", model_path, "model.gguf (from thinkproprio convert)")->required()->check(CLI::ExistingFile);
    tp_cli::add_observation_options(app, obs_args);
    app.add_option("--threads", threads, "worker threads")->check(CLI::Range(1, 256));
    app.add_option("--image-size", image_size, "bring images to this size (default: the model's image_size)")
        ->check(CLI::Range(16, 4096));
    tp_cli::SamplerArgs sampler;
    tp_cli::add_sampler_options(app, sampler);
    app.add_option("--repeat", repeat, "run the step N times on the same state (the first run pays for page faults "
                   "on the mapped weights); timings are those of the last run")->check(CLI::Range(1, 10000));
    app.add_flag("--json", json, "print one JSON object");
    app.add_flag("--verify", load_opt.verify_checksums,
                 "check every tensor's CRC-32C before running (a changed byte is an error naming the tensor)");
    app.add_option("--dump", dump_dir, "write .npy files of the intermediates into this folder");
    tp_cli::ShieldCli shield;  // --scene S.json [--shield-policy P]: check the chunk (docs/shield.md)
    shield.add_options(app, "--shield-policy", false);
    tp_cli::parse_or_exit(app, static_cast<int>(cargs.size()), cargs.data());
    if (!tp_cli::parse_observation_args(app, obs_args)) return 2;
    const tp::SamplerSpec spec = tp_cli::sampler_option(app, sampler);

    auto model = tp::Model::load(model_path, load_opt);
    const tp::ModelConfig& c = model->config();
    if (shield.enabled()) {
        if (!model->has_selector())
            tp::fail("--scene: the shield starts from the robot state in --proprio, which a FLOWER-mode model does "
                     "not take; check the chunk with thinkproprio check-path instead");
        shield.load(&model->gguf());
    }
    auto loaded = tp_cli::load_observation(obs_args, *model);
    const tp::Observation& obs = loaded->obs;
    tp::PolicyOptions opt;
    opt.image_size = image_size;
    opt.sampler = spec;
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
    tp_cli::ShieldCli::Outcome guard;
    if (shield.enabled()) guard = shield.check(obs_args.proprio, r.actions, T, A);
    if (json) {
        nlohmann::json j = tp::policy_result_json(r, c);
        if (shield.enabled()) j["shield"] = guard.json;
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
    std::printf("sampler %s: %ld velocity evaluations, %.1f ms\n", r.sampler.c_str(), r.sampler_stats.nfe,
                r.sampler_stats.wall_ms);
    std::printf("timings (ms, %d thread%s): preprocess %.1f  vision %.1f  selector %.2f  encoder %.1f  action %.1f  "
                "total %.1f\n",
                threads, threads == 1 ? "" : "s", r.timings.preprocess, r.timings.vision, r.timings.selector,
                r.timings.encoder, r.timings.action, r.timings.total);
    if (repeat > 1)
        std::printf("repeat %d: first step %.1f ms, mean of the other %d steps %.1f ms\n", repeat, first_ms, repeat - 1,
                    (sum_ms - first_ms) / (repeat - 1));
    if (shield.enabled()) std::printf("%s\n", guard.line.c_str());
    return 0;
}

tp_cli::Command cmd("run", "run the policy on one observation (images, instruction, proprio)", &run_main);

}  // namespace
