// `thinkproprio replay`: run the policy on every step of an episode folder and write one JSON line per step
// (docs/episodes.md, "Results files").
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <set>
#include <string>
#include <vector>

#include "analysis/episode.h"
#include "analysis/replay.h"
#include "analysis/results.h"
#include "base/error.h"
#include "formats/text_file.h"
#include "runtime/model.h"
#include "tools/command.h"
#include "tools/sampler_cli.h"
#include "tools/progress.h"

namespace {

namespace fs = std::filesystem;

// The steps an earlier replay into `out` finished, after checking that each line is this replay's (same episode,
// model, seed, instruction, image size, and sampler: the canonical spec that ran). A partial last line (an
// interrupted write) is cut off the file.
std::set<int> finished_steps(const std::string& out, const tp::Episode& ep, const std::string& model_name,
                             const tp::ReplayOptions& opt, int image_size, const std::string& sampler) {
    std::set<int> done;
    tp::ResultsFile f = tp::read_results(out, /*allow_partial_last=*/true);
    for (size_t i = 0; i < f.steps.size(); ++i) {
        const tp::StepIdentity& id = f.steps[i].id;
        const std::string where = out + ":" + std::to_string(i + 1);
        auto differs = [&](const char* what, const std::string& was, const std::string& now) {
            tp::fail("--resume: ", where, ": ", what, " is ", was, ", this replay's is ", now,
                     " (a results file holds one replay; write to another file)");
        };
        if (id.episode != ep.name) differs("episode", id.episode, ep.name);
        if (id.n_steps != ep.n_steps()) differs("n_steps", std::to_string(id.n_steps), std::to_string(ep.n_steps()));
        if (id.model != model_name) differs("model", id.model, model_name);
        if (id.image_size != image_size) differs("image_size", std::to_string(id.image_size), std::to_string(image_size));
        const uint64_t seed = tp::episode_step_seed(opt.seed_base, id.step);
        if (id.seed != seed) differs("seed", std::to_string(id.seed), std::to_string(seed) + " (--seed)");
        if (id.instruction != ep.instructions[static_cast<size_t>(id.step)])
            differs("instruction", "'" + id.instruction + "'", "'" + ep.instructions[static_cast<size_t>(id.step)] + "'");
        const std::string& was = f.steps[i].sampler;
        if (was != sampler)
            differs("sampler", was.empty() ? "not recorded (written before samplers existed)" : was, sampler);
        if (!done.insert(id.step).second) tp::fail("--resume: ", where, ": step ", id.step, " appears twice");
    }
    if (f.truncated_last_line) {
        const std::string text = tp::read_text_file(out, "results file");
        const size_t keep = text.rfind('\n') == std::string::npos ? 0 : text.rfind('\n') + 1;
        fs::resize_file(out, keep);
        std::fprintf(stderr, "thinkproprio replay: %s: dropped an incomplete last line (interrupted write)\n", out.c_str());
    }
    return done;
}

int replay_main(int argc, char** argv) {
    CLI::App app("Run the policy on every step of an episode folder (docs/episodes.md) and write one JSON line per "
                 "step: run --json's fields (the sampler that ran among them) plus episode, step, n_steps, seed, instruction, "
                 "model, image_size, n_visual_tokens. Step k draws its noise from seed S + k.",
                 "thinkproprio replay");
    std::string model_path, episode_dir, out_path;
    tp::ReplayOptions opt;
    bool resume = false, quiet = false;
    app.add_option("model", model_path, "model.gguf (from thinkproprio convert)")->required()->check(CLI::ExistingFile);
    app.add_option("--episode", episode_dir, "episode folder (instruction.txt, proprio.txt, static/, gripper/)")
        ->required();
    app.add_option("--out", out_path, "results file (JSON Lines); default: standard output");
    app.add_flag("--resume", resume, "keep the steps already in --out (checked to be this replay's: episode, model, "
                 "seed, image size, sampler) and run the rest");
    app.add_option("--seed", opt.seed_base, "noise seed of step 0; step k uses seed + k (default 0)");
    app.add_option("--threads", opt.threads, "worker threads")->check(CLI::Range(1, 256));
    app.add_option("--image-size", opt.policy.image_size, "bring images to this size (default: the model's)")
        ->check(CLI::Range(16, 4096));
    tp_cli::SamplerArgs sampler;
    tp_cli::add_sampler_options(app, sampler);
    app.add_flag("--quiet", quiet, "no progress bar");
    tp_cli::parse_or_exit(app, argc, argv);
    opt.policy.sampler = tp_cli::sampler_option(app, sampler);
    if (resume && out_path.empty()) {
        std::fprintf(stderr, "%s: --resume needs --out (see --help)\n", app.get_name().c_str());
        return 2;
    }

    // Everything is checked before the first byte is written.
    auto model = tp::Model::load(model_path);
    tp::Episode ep = tp::read_episode(episode_dir);
    tp::check_episode_for_model(ep, *model);
    const std::string model_name = fs::path(model_path).filename().string();
    const int image_size = opt.policy.image_size > 0 ? opt.policy.image_size : model->config().image_size;

    std::set<int> done;
    const std::string sampler_text =
        tp::sampler_spec_string(tp::resolve_sampler_spec(opt.policy.sampler, model->config().num_sampling_steps));
    if (resume && fs::exists(out_path))
        done = finished_steps(out_path, ep, model_name, opt, image_size, sampler_text);
    std::vector<int> todo;
    for (int k = 0; k < ep.n_steps(); ++k)
        if (!done.count(k)) todo.push_back(k);
    if (resume && !quiet)
        std::fprintf(stderr, "thinkproprio replay: %s: %zu of %d steps already done, %zu to run\n",
                     out_path.c_str(), done.size(), ep.n_steps(), todo.size());

    std::ofstream file;
    auto write_line = [&](const std::string& line) {
        if (out_path.empty()) {
            std::fwrite(line.data(), 1, line.size(), stdout);
            std::fputc('\n', stdout);
            std::fflush(stdout);
            return;
        }
        if (!file.is_open()) {  // opened at the first result, so a failing first step leaves an old file untouched
            file.open(out_path, resume ? std::ios::binary | std::ios::app : std::ios::binary | std::ios::trunc);
            if (!file) tp::fail(out_path, ": cannot open for writing");
        }
        file << line << '\n';
        file.flush();  // a line per step on disk, so an interrupted replay resumes from the last full line
        if (!file) tp::fail(out_path, ": write failed");
    };

    tp_cli::ProgressBar bar("replay " + ep.name, static_cast<int>(todo.size()), !quiet);
    int n_done = 0;
    bar.update(0);
    tp::replay_episode(*model, model_name, ep, opt, todo, [&](const tp::StepIdentity& id, const tp::PolicyResult& r) {
        write_line(tp::results_line(id, r, model->config()));
        bar.update(++n_done);
    });
    return 0;
}

tp_cli::Command cmd("replay", "run the policy over every step of an episode folder, one JSON line per step",
                    &replay_main);

}  // namespace
