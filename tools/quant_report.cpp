// `thinkproprio quant-report BASE.gguf CANDIDATE.gguf --episode DIR [--episode DIR ...] [--json] [--csv]`: both
// models on every step of the episodes with the same noise per step, and how far the candidate's decisions, actions
// and stage outputs are from the base's (analysis/quant_report.h, docs/quant-report.md). Progress on stderr.
#include <cstdio>
#include <filesystem>
#include <string>
#include <vector>

#include "analysis/episode.h"
#include "analysis/quant_report.h"
#include "runtime/model.h"
#include "tools/command.h"
#include "tools/progress.h"
#include "tools/sampler_cli.h"

namespace {

int quant_report_main(int argc, char** argv) {
    CLI::App app("Compare a candidate model (e.g. a quantized conversion) with a base model (e.g. f32) on recorded "
                 "episodes: both run every step with the same noise (seed --seed + step). Reports the fraction of "
                 "steps whose kept visual tokens differ (per branch and union), the mean symmetric difference, the "
                 "selector votes that changed, max / mean action error before and after clamping, the steps whose "
                 "clamped chunk differs by more than 0.05, and each stage's output deviation (DaViT, visual tokens, "
                 "encoder input / output, velocities).",
                 "thinkproprio quant-report");
    std::string base_path, cand_path;
    std::vector<std::string> episode_dirs;
    tp::QuantReportOptions opt;
    bool json = false, csv = false, quiet = false;
    app.add_option("base", base_path, "the reference model (e.g. converted with --type f32 --embed-type f32)")
        ->required()
        ->check(CLI::ExistingFile);
    app.add_option("candidate", cand_path, "the model to measure (e.g. a quantized conversion of the same checkpoint)")
        ->required()
        ->check(CLI::ExistingFile);
    app.add_option("--episode", episode_dirs, "episode folder (docs/episodes.md); repeat for more")->required();
    app.add_option("--seed", opt.seed_base, "noise seed of step 0; step k uses seed + k (default 0)");
    app.add_option("--threads", opt.threads, "worker threads")->check(CLI::Range(1, 256));
    app.add_option("--image-size", opt.policy.image_size, "bring images to this size (default: the models')")
        ->check(CLI::Range(16, 4096));
    tp_cli::SamplerArgs sampler;
    tp_cli::add_sampler_options(app, sampler);
    app.add_flag("--json", json, "print one JSON object (summary, per episode, per step) instead of the tables");
    app.add_flag("--csv", csv, "print one CSV row per step instead of the tables");
    app.add_flag("--quiet", quiet, "no progress on stderr");
    tp_cli::parse_or_exit(app, argc, argv);
    if (json && csv) {
        std::fprintf(stderr, "%s: --json and --csv exclude each other (see --help)\n", app.get_name().c_str());
        return 2;
    }
    opt.policy.sampler = tp_cli::sampler_option(app, sampler);

    // Everything is read and checked before the first step runs.
    auto base = tp::Model::load(base_path);
    auto cand = tp::Model::load(cand_path);
    std::vector<tp::Episode> episodes;
    int total = 0;
    for (const std::string& d : episode_dirs) {
        episodes.push_back(tp::read_episode(d));
        tp::check_episode_for_model(episodes.back(), *base);
        tp::check_episode_for_model(episodes.back(), *cand);
        total += episodes.back().n_steps();
    }
    tp_cli::ProgressBar bar("quant-report", total, !quiet);
    bar.update(0);
    namespace fs = std::filesystem;
    const tp::QuantReport r =
        tp::quant_report(*base, fs::path(base_path).filename().string(), *cand, fs::path(cand_path).filename().string(),
                         episodes, opt, [&](int done, int) { bar.update(done); });
    if (json) std::printf("%s\n", tp::quant_report_json(r).dump().c_str());
    else if (csv) std::fputs(tp::quant_report_csv(r).c_str(), stdout);
    else std::fputs(tp::quant_report_text(r).c_str(), stdout);
    return 0;
}

tp_cli::Command cmd("quant-report",
                    "compare a quantized model with its base on episodes: flipped token selections, action and stage "
                    "errors",
                    &quant_report_main);

}  // namespace
