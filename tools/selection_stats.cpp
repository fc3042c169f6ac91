// `thinkproprio selection-stats`: the paper's token-source and consistency tables over replayed episodes
// (docs/selection-stats.md), from results files or by replaying episode folders with a model.
#include <cstdio>
#include <filesystem>
#include <string>
#include <vector>

#include "analysis/episode.h"
#include "analysis/replay.h"
#include "analysis/results.h"
#include "analysis/selection_stats.h"
#include "base/error.h"
#include "runtime/model.h"
#include "tools/command.h"
#include "tools/progress.h"

namespace {

namespace fs = std::filesystem;

int selection_stats_main(int argc, char** argv) {
    CLI::App app("Kept visual tokens per branch and source, and the consistency of the kept sets (temporal and "
                 "cross-scene IoU against the exact IoU of random sets of the same sizes), over one or more "
                 "episodes.\n"
                 "  selection-stats --results A.jsonl [B.jsonl ...]\n"
                 "  selection-stats MODEL.gguf --episode DIR [--episode DIR ...]",
                 "thinkproprio selection-stats");
    std::string model_path;
    std::vector<std::string> results, episodes;
    tp::ReplayOptions opt;
    bool json = false, csv = false, quiet = false;
    app.add_option("model", model_path, "model.gguf: replay the --episode folders (instead of --results)")
        ->check(CLI::ExistingFile);
    app.add_option("--results", results, "results files of replays (thinkproprio replay --out), one per episode")
        ->check(CLI::ExistingFile);
    app.add_option("--episode", episodes, "episode folders to replay with MODEL (repeat for several)");
    app.add_option("--seed", opt.seed_base, "replay: noise seed of step 0; step k uses seed + k (default 0)");
    app.add_option("--threads", opt.threads, "replay: worker threads")->check(CLI::Range(1, 256));
    app.add_option("--image-size", opt.policy.image_size, "replay: bring images to this size")->check(CLI::Range(16, 4096));
    auto* json_opt = app.add_flag("--json", json, "print one JSON object");
    app.add_flag("--csv", csv, "print CSV rows table,episode,row,set,n,mean,std,min,max,random_iou")->excludes(json_opt);
    app.add_flag("--quiet", quiet, "no progress bar");
    tp_cli::parse_or_exit(app, argc, argv);
    if (results.empty() == model_path.empty()) {
        std::fprintf(stderr, "%s: give --results FILES, or MODEL.gguf with --episode DIRS (see --help)\n",
                     app.get_name().c_str());
        return 2;
    }
    if (!model_path.empty() && episodes.empty()) {
        std::fprintf(stderr, "%s: MODEL.gguf needs at least one --episode (see --help)\n", app.get_name().c_str());
        return 2;
    }
    if (!results.empty() && !episodes.empty()) {
        std::fprintf(stderr, "%s: --episode goes with MODEL.gguf, not with --results (see --help)\n",
                     app.get_name().c_str());
        return 2;
    }

    std::vector<std::vector<tp::StepRecord>> eps;
    if (!results.empty()) {
        for (const auto& path : results) eps.push_back(tp::complete_episode(tp::read_results(path)));
    } else {
        auto model = tp::Model::load(model_path);
        if (!model->has_selector()) tp::fail(model_path, ": a FLOWER-mode model keeps every visual token; no selection");
        std::vector<tp::Episode> folders;
        for (const auto& dir : episodes) {  // all checked before the first step runs
            folders.push_back(tp::read_episode(dir));
            tp::check_episode_for_model(folders.back(), *model);
        }
        const std::string model_name = fs::path(model_path).filename().string();
        for (const auto& ep : folders) {
            std::vector<int> all;
            for (int k = 0; k < ep.n_steps(); ++k) all.push_back(k);
            tp_cli::ProgressBar bar("replay " + ep.name, ep.n_steps(), !quiet);
            std::vector<tp::StepRecord> recs;
            bar.update(0);
            tp::replay_episode(*model, model_name, ep, opt, all, [&](const tp::StepIdentity& id, const tp::PolicyResult& r) {
                recs.push_back(tp::step_record(id, r));
                bar.update(static_cast<int>(recs.size()));
            });
            eps.push_back(std::move(recs));
        }
    }
    const tp::SelectionStats st = tp::selection_stats(eps);
    if (json) std::printf("%s\n", tp::selection_stats_json(st).dump(2).c_str());
    else if (csv) std::fputs(tp::selection_stats_csv(st).c_str(), stdout);
    else std::fputs(tp::selection_stats_text(st).c_str(), stdout);
    return 0;
}

tp_cli::Command cmd("selection-stats", "kept tokens per branch and source, temporal / cross-scene IoU vs random",
                    &selection_stats_main);

}  // namespace
