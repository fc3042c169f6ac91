// `thinkproprio overlay`: PNGs of the kept visual tokens tinted by branch (docs/overlay.md). Either one observation
// (run's arguments, the model is run) or a finished replay (--results + --episode: per-step PNGs and a contact sheet).
#include <cstdio>
#include <filesystem>
#include <string>
#include <vector>

#include "analysis/episode.h"
#include "analysis/overlay.h"
#include "analysis/results.h"
#include "base/error.h"
#include "runtime/model.h"
#include "runtime/policy.h"
#include "tools/command.h"
#include "tools/sampler_cli.h"
#include "tools/observation_args.h"
#include "tools/progress.h"

namespace {

namespace fs = std::filesystem;

int usage_error(const CLI::App& app, const std::string& what) {
    std::fprintf(stderr, "%s: %s (see --help)\n", app.get_name().c_str(), what.c_str());
    return 2;
}

bool ends_with_png(const std::string& p) {
    std::string ext = fs::path(p).extension().string();
    for (auto& ch : ext) ch = static_cast<char>(std::tolower(static_cast<unsigned char>(ch)));
    return ext == ".png";
}

std::string step_png(int step) {
    char buf[32];
    std::snprintf(buf, sizeof buf, "step_%06d.png", step);
    return buf;
}

int overlay_main(int argc, char** argv) {
    std::vector<std::string> args = tp_cli::join_proprio_argument(argc, argv);
    std::vector<char*> cargs;
    for (auto& a : args) cargs.push_back(a.data());

    CLI::App app("Draw the kept visual tokens on both camera views, tinted by branch (instruction only, proprio only, "
                 "both), with the token grid, a legend and the instruction.\n"
                 "  one observation:  overlay MODEL.gguf --static A --gripper B --instruction ... --proprio ... --out X.png\n"
                 "  a replay:         overlay --results R.jsonl --episode DIR --out DIR [--every K] [--sheet N]",
                 "thinkproprio overlay");
    std::string model_path, out, results_path, episode_dir;
    tp_cli::ObservationArgs obs_args;
    int threads = 1, image_size = 0, steps = 0, every = 1, sheet = 6, view_px = 448;
    app.add_option("model", model_path, "model.gguf (single-observation mode)")->check(CLI::ExistingFile);
    tp_cli::add_observation_options(app, obs_args, /*required=*/false);
    app.add_option("--threads", threads, "worker threads")->check(CLI::Range(1, 256));
    app.add_option("--image-size", image_size, "bring images to this size (default: the model's image_size)")
        ->check(CLI::Range(16, 4096));
    app.add_option("--steps", steps, "Euler steps (default: the model's num_sampling_steps)")->check(CLI::Range(1, 1000));
    app.add_option("--results", results_path, "results file of a replay (thinkproprio replay --out)")
        ->check(CLI::ExistingFile);
    app.add_option("--episode", episode_dir, "the replayed episode folder (its frames are drawn)");
    app.add_option("--every", every, "episode mode: a PNG for every k-th step (0: none, only the contact sheet)")
        ->check(CLI::Range(0, 1000000));
    app.add_option("--sheet", sheet, "episode mode: contact sheet of n evenly spaced steps (0: none; default 6)")
        ->check(CLI::Range(0, 1000));
    app.add_option("--view-size", view_px, "pixels per view in the per-step PNGs (default 448; the sheet uses half)")
        ->check(CLI::Range(64, 2048));
    app.add_option("--out", out, "output: X.png (one observation) or a folder (episode mode)")->required();
    tp_cli::parse_or_exit(app, static_cast<int>(cargs.size()), cargs.data());
    tp::OverlayStyle style;
    style.view_px = view_px;

    if (results_path.empty()) {  // ---- one observation
        if (model_path.empty()) return usage_error(app, "give MODEL.gguf and the observation, or --results and --episode");
        if (!episode_dir.empty()) return usage_error(app, "--episode goes with --results (episode mode)");
        if (obs_args.static_path.empty() || obs_args.gripper_path.empty())
            return usage_error(app, "--static and --gripper are required with a model");
        if (app.count("--instruction") == 0) return usage_error(app, "--instruction is required with a model");
        if (!ends_with_png(out)) return usage_error(app, "--out must be a .png file in single-observation mode");
        if (!tp_cli::parse_observation_args(app, obs_args)) return 2;
        auto model = tp::Model::load(model_path);
        if (!model->has_selector()) tp::fail(model_path, ": a FLOWER-mode model keeps every visual token; nothing to overlay");
        auto loaded = tp_cli::load_observation(obs_args, *model);
        tp::PolicyOptions opt;
        opt.image_size = image_size;
        opt.sampler = tp_cli::sampler_option(app, std::string(), steps);
        tp::PolicyState state(*model, threads);
        tp::PolicyResult r;
        tp::policy_predict(*model, state, loaded->obs, opt, r);
        tp::OverlayFrame f;
        f.static_view = &loaded->static_view;
        f.gripper_view = &loaded->gripper_view;
        f.n_visual_tokens = r.n_visual_tokens;
        f.kept_lang = r.kept_lang;
        f.kept_prop = r.kept_prop;
        f.instruction = obs_args.instruction;
        tp::write_png(out, tp::render_overlay(f, style));
        std::printf("wrote %s: kept %zu of %d visual tokens (instruction only %d, proprio only %d, both %d)\n",
                    out.c_str(), r.kept.size(), r.n_visual_tokens, r.lang_only, r.prop_only, r.both);
        return 0;
    }

    // ---- a replay: everything is read and checked before the first PNG is written
    if (!model_path.empty() || !obs_args.static_path.empty() || !obs_args.gripper_path.empty())
        return usage_error(app, "--results takes no model or observation (they are in the results file and the episode)");
    if (episode_dir.empty()) return usage_error(app, "--results needs --episode (the frames to draw on)");
    if (every == 0 && sheet == 0) return usage_error(app, "--every 0 and --sheet 0: nothing to draw");
    tp::Episode ep = tp::read_episode(episode_dir);
    std::vector<tp::StepRecord> recs = tp::complete_episode(tp::read_results(results_path));
    const tp::StepIdentity& id0 = recs[0].id;
    if (id0.episode != ep.name || id0.n_steps != ep.n_steps())
        tp::fail(results_path, ": a replay of episode ", id0.episode, " (", id0.n_steps, " steps), but ", episode_dir,
                 " is ", ep.name, " (", ep.n_steps(), " steps)");
    for (const auto& r : recs)
        if (r.id.instruction != ep.instructions[static_cast<size_t>(r.id.step)])
            tp::fail(results_path, ": step ", r.id.step, " was replayed with instruction '", r.id.instruction, "', ",
                     episode_dir, " has '", ep.instructions[static_cast<size_t>(r.id.step)], "'");
    tp::visual_grid_from_count(id0.n_visual_tokens, results_path);

    std::vector<int> step_pngs, sheet_steps = tp::evenly_spaced_steps(ep.n_steps(), sheet);
    if (every > 0)
        for (int k = 0; k < ep.n_steps(); k += every) step_pngs.push_back(k);
    fs::create_directories(out);
    auto frame_of = [&](int k, const tp::EpisodeFrame& images) {
        tp::OverlayFrame f;
        f.static_view = &images.static_view;
        f.gripper_view = &images.gripper_view;
        f.n_visual_tokens = recs[static_cast<size_t>(k)].id.n_visual_tokens;
        f.kept_lang = recs[static_cast<size_t>(k)].kept_lang;
        f.kept_prop = recs[static_cast<size_t>(k)].kept_prop;
        f.instruction = recs[static_cast<size_t>(k)].id.instruction;
        f.step = k;
        f.n_steps = ep.n_steps();
        return f;
    };
    tp_cli::ProgressBar bar("overlay " + ep.name, static_cast<int>(step_pngs.size()), step_pngs.size() > 1);
    int n_done = 0;
    for (int k : step_pngs) {
        const tp::EpisodeFrame images = tp::load_episode_frame(ep, k);
        tp::write_png((fs::path(out) / step_png(k)).string(), tp::render_overlay(frame_of(k, images), style));
        bar.update(++n_done);
    }
    if (!sheet_steps.empty()) {
        std::vector<tp::EpisodeFrame> images;
        images.reserve(sheet_steps.size());
        for (int k : sheet_steps) images.push_back(tp::load_episode_frame(ep, k));
        std::vector<tp::OverlayFrame> frames;
        for (size_t i = 0; i < sheet_steps.size(); ++i) frames.push_back(frame_of(sheet_steps[i], images[i]));
        tp::write_png((fs::path(out) / "contact_sheet.png").string(), tp::render_contact_sheet(frames, style));
    }
    std::printf("wrote %zu step PNGs%s to %s\n", step_pngs.size(),
                sheet_steps.empty() ? "" : (" and contact_sheet.png (" + std::to_string(sheet_steps.size()) + " steps)").c_str(),
                out.c_str());
    return 0;
}

tp_cli::Command cmd("overlay", "PNGs of the kept visual tokens tinted by branch (one observation or a replay)",
                    &overlay_main);

}  // namespace
