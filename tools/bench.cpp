// `thinkproprio bench`: per-stage timings of the control step for each thread count (mean, median, min), with the
// machine's CPU flags, the kernel ISA in use, the stage work (tools/stage_work.h) and the process's peak RSS; with
// --reference, the project's PyTorch reference (tests/reference/time_reference.py) is timed in the same run on the
// same inputs, and the ratios are printed per stage. With --episode, the timed steps are the episodes' recorded
// observations (one run each), and --json lists every observation's actions and kept tokens (the accuracy part of
// `make bench-compare` compares formats with them).
#include <algorithm>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include <time.h>
#include <unistd.h>

#include <nlohmann/json.hpp>

#include "analysis/episode.h"
#include "analysis/image_file.h"
#include "analysis/results.h"
#include "base/error.h"
#include "kernels/kernels.h"
#include "runtime/image.h"
#include "runtime/model.h"
#include "runtime/policy.h"
#include "runtime/samplers/sampler.h"
#include "tools/command.h"
#include "tools/observation_args.h"
#include "tools/sampler_cli.h"
#include "tools/stage_work.h"

namespace {

const char* kStages[] = {"preprocess", "vision", "selector", "encoder", "action", "sampler", "total"};
constexpr int kNumStages = 7;

double stage(const tp::StageTimings& t, int i) {
    const double v[] = {t.preprocess, t.vision, t.selector, t.encoder, t.action, t.sampler, t.total};
    return v[i];
}

// CPU time of the whole process (all threads), in ms: unlike wall time it does not grow while other work on a
// shared machine keeps our threads waiting for a core (it still includes their cache and memory contention).
double process_cpu_ms() {
    timespec t{};
    clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &t);
    return double(t.tv_sec) * 1e3 + double(t.tv_nsec) * 1e-6;
}

std::string cpu_model() {
    std::ifstream f("/proc/cpuinfo");
    std::string line;
    while (std::getline(f, line))
        if (line.rfind("model name", 0) == 0) return line.substr(line.find(':') + 2);
    return "unknown CPU";
}

std::vector<int> parse_int_list(const std::string& text, const char* what) {
    std::vector<int> out;
    std::stringstream ss(text);
    std::string item;
    while (std::getline(ss, item, ',')) {
        char* end = nullptr;
        long v = std::strtol(item.c_str(), &end, 10);
        if (item.empty() || *end != '\0' || v < 1 || v > 256)
            throw CLI::ValidationError(what, "'" + item + "' is not a count between 1 and 256");
        out.push_back(static_cast<int>(v));
    }
    if (out.empty()) throw CLI::ValidationError(what, "empty list");
    return out;
}

double peak_rss_mib() {  // VmHWM: the process's peak resident set so far
    std::ifstream f("/proc/self/status");
    std::string line;
    while (std::getline(f, line))
        if (line.rfind("VmHWM:", 0) == 0) return std::strtod(line.c_str() + 6, nullptr) / 1024.0;
    return 0;
}

double median(std::vector<double> v) {
    std::sort(v.begin(), v.end());
    const size_t n = v.size();
    return n == 0 ? 0 : (n % 2 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]));
}

std::string shell_quote(const std::string& s) {
    std::string q = "'";
    for (char c : s) q += c == '\'' ? std::string("'\\''") : std::string(1, c);
    return q + "'";
}

int bench_main(int argc, char** argv) {
    CLI::App app("Time the control step per stage for each thread count; optionally the PyTorch reference too.",
                 "thinkproprio bench");
    std::string model_path, threads_text = "1,2", static_path, gripper_path, reference, python = "/usr/bin/python3";
    std::string instruction, proprio_text, sampler;
    int steps = 3, warmup = 1, image_size = 0;
    bool json = false;
    app.add_option("model", model_path, "model.gguf")->required()->check(CLI::ExistingFile);
    app.add_option("--threads", threads_text, "comma-separated thread counts (default 1,2)");
    app.add_option("--steps", steps, "timed steps per thread count (mean and min reported)")->check(CLI::Range(1, 1000));
    app.add_option("--warmup", warmup, "untimed steps first (page faults on the mapped weights)")->check(CLI::Range(0, 100));
    tp_cli::add_bench_observation_options(app, static_path, gripper_path, instruction, proprio_text);
    app.add_option("--image-size", image_size, "bring images to this size (default: the model's)")->check(CLI::Range(16, 4096));
    app.add_option("--sampler", sampler, std::string("flow sampler (default: euler with the model's "
                   "num_sampling_steps): ") + tp::sampler_spec_help());
    app.add_option("--reference", reference,
                   "the source checkpoint of MODEL: also time tests/reference/time_reference.py (PyTorch, float32) "
                   "on the same inputs, noise and thread counts, and print the ratios")
        ->check(CLI::ExistingFile);
    app.add_option("--python", python, "python with torch for --reference (default /usr/bin/python3)");
    std::vector<std::string> episode_dirs;
    int episode_stride = 1, max_observations = 0;
    app.add_option("--episode", episode_dirs,
                   "time the recorded observations of this episode folder instead (repeatable; docs/episodes.md): "
                   "one run per observation, noise from the step's documented seed")
        ->check(CLI::ExistingDirectory);
    app.add_option("--episode-stride", episode_stride, "use every K-th step of each episode (default 1)")
        ->check(CLI::Range(1, 100000));
    app.add_option("--max-observations", max_observations, "at most N observations over all episodes (0 = all)")
        ->check(CLI::Range(0, 1000000));
    app.add_flag("--json", json, "print one JSON object");
    tp_cli::parse_or_exit(app, argc, argv);
    if (!episode_dirs.empty() && !reference.empty()) {
        std::fprintf(stderr, "%s: --reference times one observation; drop --episode (see --help)\n", app.get_name().c_str());
        return 2;
    }
    std::vector<int> thread_counts;
    try {
        thread_counts = parse_int_list(threads_text, "--threads");
    } catch (const CLI::ValidationError& e) {
        std::fprintf(stderr, "%s: %s (see --help)\n", app.get_name().c_str(), e.what());
        return 2;
    }

    auto model = tp::Model::load(model_path);
    const tp::ModelConfig& c = model->config();
    std::vector<double> proprio;
    if (model->has_selector()) {
        std::stringstream ss(proprio_text);
        std::string item;
        while (std::getline(ss, item, ',')) proprio.push_back(std::strtod(item.c_str(), nullptr));
    }
    tp::RgbImage st = tp::load_image(static_path), gr = tp::load_image(gripper_path);
    // One initial z for both implementations (from the documented generator, seed 0), so their actions compare.
    std::vector<float> noise(static_cast<size_t>(c.act_window) * c.action_dim);
    tp::gaussian_noise(0, noise.data(), static_cast<int>(noise.size()));
    tp::Observation obs = tp::observation_from_images(st, gr);
    obs.instruction = instruction;
    obs.proprio = proprio;
    obs.noise = noise.data();
    tp::PolicyOptions opt;
    opt.image_size = image_size;
    opt.sampler = tp_cli::sampler_option(app, sampler);

    // The recorded observations (--episode): every episode read and checked before anything runs.
    struct Recorded {
        size_t episode;
        int step;
        tp::EpisodeFrame frame;
        tp::Observation obs;
    };
    std::vector<tp::Episode> episodes;
    std::vector<Recorded> recorded;
    for (const std::string& dir : episode_dirs) {
        episodes.push_back(tp::read_episode(dir));
        tp::check_episode_for_model(episodes.back(), *model);
        for (int step = 0; step < episodes.back().n_steps(); step += episode_stride)
            if (!max_observations || static_cast<int>(recorded.size()) < max_observations)
                recorded.push_back({episodes.size() - 1, step, tp::load_episode_frame(episodes.back(), step), {}});
    }
    for (Recorded& rec : recorded)  // the views point into rec.frame: set once the vector no longer moves
        rec.obs = tp::episode_observation(episodes[rec.episode], rec.step, rec.frame, *model);

    nlohmann::json out;
    out["machine"] = {{"cpu", cpu_model()}, {"cpu_flags", tp::cpu_features().describe()},
                      {"kernels", tp::isa_name(tp::active_isa())}};
    out["model"] = model_path;
    out["steps"] = steps;
    out["warmup"] = warmup;
    tp::PolicyResult r;
    const int image_px = image_size ? image_size : c.image_size;
    std::vector<float> first_actions;
    bool deterministic = true;
    nlohmann::json work_json;
    for (size_t ti = 0; ti < thread_counts.size(); ++ti) {
        const int threads = thread_counts[ti];
        tp::PolicyState state(*model, threads);
        const tp::Observation& first_obs = recorded.empty() ? obs : recorded[0].obs;
        for (int i = 0; i < warmup; ++i) tp::policy_predict(*model, state, first_obs, opt, r);
        std::vector<std::vector<double>> runs;
        std::vector<float> all_actions;
        const int n_runs = recorded.empty() ? steps : static_cast<int>(recorded.size());
        tp_cli::StepWork work_mean;
        double cpu_ms = 0;
        for (int i = 0; i < n_runs; ++i) {
            const double c0 = process_cpu_ms();
            tp::policy_predict(*model, state, recorded.empty() ? obs : recorded[i].obs, opt, r);
            cpu_ms += process_cpu_ms() - c0;
            std::vector<double> row;
            for (int s = 0; s < kNumStages; ++s) row.push_back(stage(r.timings, s));
            runs.push_back(row);
            all_actions.insert(all_actions.end(), r.actions.begin(), r.actions.end());
            if (ti == 0) {
                // The work of the runs' mean step: FLOPs averaged (token counts differ between observations),
                // the weight bytes the same for every run.
                const tp_cli::StepWork w = tp_cli::step_work(*model, r, image_px);
                const double flop_sum[] = {work_mean.vision.flop, work_mean.selector.flop, work_mean.encoder.flop,
                                           work_mean.action.flop};
                work_mean = w;
                work_mean.vision.flop = flop_sum[0] + w.vision.flop / n_runs;
                work_mean.selector.flop = flop_sum[1] + w.selector.flop / n_runs;
                work_mean.encoder.flop = flop_sum[2] + w.encoder.flop / n_runs;
                work_mean.action.flop = flop_sum[3] + w.action.flop / n_runs;
                if (!recorded.empty())
                    out["observations"].push_back({{"episode", episodes[recorded[i].episode].name},
                                                   {"step", recorded[i].step},
                                                   {"kept", r.kept},
                                                   {"kept_lang", r.kept_lang},
                                                   {"kept_prop", r.kept_prop},
                                                   {"n_encoder_tokens", r.n_encoder_tokens},
                                                   {"selector_fallback_rows", r.selector_fallback_rows},
                                                   {"actions", r.actions},
                                                   {"actions_preclamp", r.actions_preclamp}});
            }
        }
        if (ti == 0)
            work_json = tp_cli::to_json(work_mean);
        if (ti == 0)
            first_actions = all_actions;
        else if (all_actions != first_actions)
            deterministic = false;
        nlohmann::json mean, med, min;
        for (int s = 0; s < kNumStages; ++s) {
            double sum = 0, mn = 1e300;
            std::vector<double> col;
            for (auto& row : runs) {
                sum += row[s];
                mn = std::min(mn, row[s]);
                col.push_back(row[s]);
            }
            mean[kStages[s]] = sum / runs.size();
            med[kStages[s]] = median(col);
            min[kStages[s]] = mn;
        }
        out["thinkproprio"].push_back({{"threads", threads}, {"runs", runs.size()}, {"mean_ms", mean},
                                       {"median_ms", med}, {"min_ms", min}, {"cpu_ms_per_step", cpu_ms / n_runs}});
    }
    out["sampler"] = r.sampler;
    out["nfe"] = r.sampler_stats.nfe;
    out["sampler_stats"] = tp::sampler_stats_json(r.sampler_stats);
    out["work"] = work_json;
    out["actions_equal_over_thread_counts"] = deterministic;
    out["kept"] = r.kept.size();
    out["selector_fallback_rows"] = r.selector_fallback_rows;
    out["n_visual_tokens"] = r.n_visual_tokens;
    out["n_encoder_tokens"] = r.n_encoder_tokens;
    out["actions"] = r.actions;
    out["peak_rss_mib"] = peak_rss_mib();
    if (recorded.empty())  // the inputs, so a peer can run exactly this observation
        out["inputs"] = {{"static", static_path}, {"gripper", gripper_path}, {"instruction", instruction},
                         {"proprio", proprio_text}, {"token_ids", r.token_ids}, {"noise", noise}};

    if (!reference.empty()) {
        if (!(tp::resolve_sampler_spec(opt.sampler, c.num_sampling_steps) ==
              tp::resolve_sampler_spec(tp::SamplerSpec(), c.num_sampling_steps)))
            tp::fail("--reference: the PyTorch timing runs FLOWER's Euler loop (the model's default sampler); drop "
                     "--sampler");
        if (image_size && image_size != c.image_size)
            tp::fail("--reference: the PyTorch timing runs at the model's image_size; drop --image-size");
        const std::string script = std::string(THINKPROPRIO_SOURCE_DIR) + "/tests/reference/time_reference.py";
        const std::string tmp = std::filesystem::temp_directory_path() / ("thinkproprio-bench-" + std::to_string(::getpid()) + ".json");
        std::string ids, noise_list;
        for (size_t i = 0; i < r.token_ids.size(); ++i) ids += (i ? "," : "") + std::to_string(r.token_ids[i]);
        char buf[32];
        for (size_t i = 0; i < noise.size(); ++i) {
            std::snprintf(buf, sizeof buf, "%.9g", noise[i]);
            noise_list += (i ? "," : "") + std::string(buf);
        }
        std::string cmd = shell_quote(python) + " " + shell_quote(script) + " --ckpt " + shell_quote(reference) +
                          " --threads " + threads_text + " --steps " + std::to_string(steps) + " --warmup " +
                          std::to_string(warmup) + " --token-ids=" + ids + " --noise=" + noise_list +
                          " --static " + shell_quote(static_path) + " --gripper " + shell_quote(gripper_path) +
                          " --proprio=" + shell_quote(proprio_text) + " --instruction " + shell_quote(instruction) +
                          " --json " + shell_quote(tmp) + " > /dev/null 2>&1";
        if (!json) std::fprintf(stderr, "bench: timing the PyTorch reference (%s) ...\n", script.c_str());
        const int rc = std::system(cmd.c_str());
        std::ifstream f(tmp);
        if (rc != 0 || !f.good()) {
            std::remove(tmp.c_str());
            tp::fail("--reference: ", script, " failed (exit ", rc, "); run it by hand to see why: ", cmd);
        }
        nlohmann::json ref = nlohmann::json::parse(f);
        std::remove(tmp.c_str());
        out["reference"] = {{"torch", ref.value("torch", "")}, {"blas_libs", ref.value("blas_libs", nlohmann::json::array())},
                            {"results", ref["results"]}, {"kept", ref.value("kept", nlohmann::json())},
                            {"actions", ref.value("actions", nlohmann::json())}};
    }

    if (json) {
        std::printf("%s\n", out.dump().c_str());
        return 0;
    }
    std::printf("machine: %s, %u cores; CPU flags: %s; kernels: %s\n", cpu_model().c_str(),
                std::max(1u, std::thread::hardware_concurrency()), tp::cpu_features().describe().c_str(),
                tp::isa_name(tp::active_isa()));
    if (recorded.empty())
        std::printf("model: %s (%s mode), %d steps after %d warm-up, %zu of %d visual tokens kept\n", model_path.c_str(),
                    model->has_selector() ? "ThinkProprio" : "FLOWER", steps, warmup, r.kept.size(), r.n_visual_tokens);
    else
        std::printf("model: %s (%s mode), %zu recorded observations of %zu episode(s) after %d warm-up\n",
                    model_path.c_str(), model->has_selector() ? "ThinkProprio" : "FLOWER", recorded.size(),
                    episodes.size(), warmup);
    std::printf("sampler: %s, %ld velocity evaluations per step\n", r.sampler.c_str(), r.sampler_stats.nfe);
    const auto& wk = out["work"];
    for (const auto& row : out["thinkproprio"]) {
        const int threads = row["threads"];
        std::printf("\nthreads %d           mean ms  median ms     min ms  GFLOP/s", threads);
        const nlohmann::json* ref_mean = nullptr;
        if (out.contains("reference"))
            for (const auto& rr : out["reference"]["results"])
                if (rr["threads"] == threads && !rr.value("kv_cache", false)) ref_mean = &rr["mean_ms"];
        if (ref_mean) std::printf("   PyTorch ms   PyTorch / ours");
        std::printf("\n");
        for (const char* s : kStages) {
            const double m = row["mean_ms"][s], md = row["median_ms"][s], mn = row["min_ms"][s];
            std::printf("  %-12s %10.1f %10.1f %10.1f", s, m, md, mn);
            const std::string key = s;
            if (wk.contains(key) && md > 0)
                std::printf(" %8.1f", wk[key]["flop"].get<double>() / (md * 1e6));
            else
                std::printf("         ");
            if (ref_mean && ref_mean->contains(s)) {
                const double p = (*ref_mean)[s];
                std::printf(" %12.1f %16.2f", p, m > 0 ? p / m : 0.0);
            }
            std::printf("\n");
        }
        std::printf("  cpu time per step (all threads): %.1f ms\n", row["cpu_ms_per_step"].get<double>());
    }
    std::printf("\nwork per step (tools/stage_work.h): vision %.1f GFLOP, selector %.3f, encoder %.1f, action %.1f; "
                "action-head weights streamed per chunk %.0f MB (%.0f MB at f32); peak RSS %.0f MiB\n",
                wk["vision"]["flop"].get<double>() * 1e-9, wk["selector"]["flop"].get<double>() * 1e-9,
                wk["encoder"]["flop"].get<double>() * 1e-9, wk["action"]["flop"].get<double>() * 1e-9,
                wk["action_streamed_bytes"].get<double>() * 1e-6, wk["action_streamed_bytes_f32"].get<double>() * 1e-6,
                out["peak_rss_mib"].get<double>());
    if (out.contains("reference")) {
        const auto& ra = out["reference"]["actions"];
        double d = 0;
        for (size_t t = 0; t < ra.size(); ++t)
            for (size_t k = 0; k < ra[t].size(); ++k)
                d = std::max(d, std::abs(ra[t][k].get<double>() - r.actions[t * ra[t].size() + k]));
        std::printf("\nPyTorch %s, float32, BLAS: %s\nsame inputs and noise: max |actions - PyTorch actions| = %.3g\n",
                    out["reference"]["torch"].get<std::string>().c_str(), out["reference"]["blas_libs"].dump().c_str(), d);
    }
    return 0;
}

tp_cli::Command cmd("bench", "time the control step per stage and thread count (optionally against PyTorch)", &bench_main);

}  // namespace
