// `thinkproprio samplers`: how far is each sampler from the exact flow, and what does each extra step cost?
// For every observation the policy is encoded once (images to the action head's K/V, the initial noise), then
// the reference and every sweep spec integrate the same flow from the same noise; each row reports NFE, wall time
// and the deviation of its actions from the reference's, before and after clamping.
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <map>
#include <memory>
#include <sstream>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "formats/atomic_file.h"
#include "formats/text_file.h"
#include "analysis/deviation.h"
#include "analysis/episode.h"
#include "base/error.h"
#include "runtime/model.h"
#include "runtime/policy.h"
#include "tools/command.h"
#include "tools/loglog_plot.h"
#include "tools/observation_args.h"
#include "tools/sampler_cli.h"

namespace {

const char* kDefaultReference = "cvode-bdf:1e-10:1e-12";
// A clamped chunk that differs from the reference's by more than this somewhere counts as a different action.
constexpr double kActionTolerance = 1e-3;

std::string default_sweep() {
    std::string s;
    for (const char* m : {"euler", "heun", "rk4"})
        for (int n : {1, 2, 4, 8, 16, 32}) s += std::string(s.empty() ? "" : ",") + m + ":" + std::to_string(n);
    for (const char* m : {"cvode-adams", "cvode-bdf", "arkode-erk"})
        for (const char* tol : {"1e-2", "1e-3", "1e-4", "1e-5", "1e-6", "1e-7", "1e-8"})
            s += std::string(",") + m + ":" + tol;
    return s;
}

struct Row {
    tp::SamplerSpec spec;
    std::string name;
    // sums over observations
    double nfe = 0, ms = 0, steps = 0, failed = 0;
    tp::ActionDeviation dev;  // n_chunks_over: observations whose clamped chunk is off by > kActionTolerance
};

void accumulate(Row& row, const tp::PolicyResult& r, const tp::PolicyResult& ref) {
    row.nfe += r.sampler_stats.nfe;
    row.ms += r.sampler_stats.wall_ms;
    row.steps += r.sampler_stats.steps;
    row.failed += r.sampler_stats.failed_steps;
    row.dev.add(r.actions_preclamp, r.actions, ref.actions_preclamp, ref.actions, kActionTolerance);
}

// The method part of a spec ("rk4", "cvode-bdf", "arkode-fixed:ZONNEVELD_5_3_4"): one plot line each.
std::string family(const std::string& spec_text) {
    const size_t c = spec_text.find(':');
    const std::string method = spec_text.substr(0, c);
    if (method == "arkode-fixed") return spec_text.substr(0, spec_text.rfind(':'));
    return method;
}

int samplers_main(int argc, char** argv) {
    std::vector<std::string> args = tp_cli::join_proprio_argument(argc, argv);
    std::vector<char*> cargs;
    for (auto& a : args) cargs.push_back(a.data());

    CLI::App app("Compare flow samplers on one observation or an episode: NFE, time and the deviation of the actions "
                 "from a tight reference solution.",
                 "thinkproprio samplers");
    std::string model_path, reference_text = kDefaultReference, sweep_text = default_sweep(), csv_path, plot_path;
    std::string episode_dir;
    tp_cli::ObservationArgs in;
    int threads = 1, image_size = 0;
    bool json = false;
    app.add_option("model", model_path, "model.gguf (from thinkproprio convert)")->required()->check(CLI::ExistingFile);
    tp_cli::add_observation_options(app, in, false);
    app.add_option("--episode", episode_dir, "an episode folder (docs/episodes.md): every step is an observation, "
                   "its noise drawn with seed --seed + step")
        ->check(CLI::ExistingDirectory);
    app.add_option("--reference", reference_text, std::string("the exact-flow stand-in (default ") +
                   kDefaultReference + ")");
    app.add_option("--sweep", sweep_text, "comma-separated sampler specs (default: euler, heun, rk4 at 1, 2, 4, 8, 16, "
                   "32 steps; cvode-adams, cvode-bdf, arkode-erk at rtol 1e-2 .. 1e-8). Each: " +
                   std::string(tp::sampler_spec_help()));
    app.add_option("--csv", csv_path, "write the table as CSV");
    app.add_option("--plot", plot_path, "draw error against NFE (log-log) into this PNG (1200 x 800)");
    app.add_option("--threads", threads, "worker threads")->check(CLI::Range(1, 256));
    app.add_option("--image-size", image_size, "bring images to this size (default: the model's image_size)")
        ->check(CLI::Range(16, 4096));
    app.add_flag("--json", json, "print one JSON object instead of the table");
    tp_cli::parse_or_exit(app, static_cast<int>(cargs.size()), cargs.data());

    auto usage_error = [&](const std::string& msg) {
        std::fprintf(stderr, "%s: %s (see --help)\n", app.get_name().c_str(), msg.c_str());
        std::exit(2);
    };
    const bool episode = !episode_dir.empty();
    if (episode && (!in.static_path.empty() || !in.gripper_path.empty() || !in.instruction.empty() ||
                    !in.proprio_text.empty() || !in.noise_path.empty()))
        usage_error("--episode takes its images, instruction and proprio from the folder: drop --static, --gripper, "
                    "--instruction, --proprio and --noise (--seed sets the noise seed of step 0)");
    if (!episode && (in.static_path.empty() || in.gripper_path.empty()))
        usage_error("give --static, --gripper and --instruction (one observation) or --episode DIR");
    if (!tp_cli::parse_observation_args(app, in)) return 2;
    const tp::SamplerSpec reference = tp_cli::parse_spec_or_exit(app, "--reference", reference_text);
    std::vector<Row> rows;
    {
        std::stringstream ss(sweep_text);
        std::string item;
        while (std::getline(ss, item, ',')) {
            Row r;
            r.spec = tp_cli::parse_spec_or_exit(app, "--sweep", item);
            r.name = tp::sampler_spec_string(r.spec);
            rows.push_back(r);
        }
        if (rows.empty()) usage_error("--sweep: empty list");
    }

    auto model = tp::Model::load(model_path);
    const tp::ModelConfig& c = model->config();
    std::unique_ptr<tp_cli::LoadedObservation> single;
    tp::Episode ep;
    if (episode) {
        ep = tp::read_episode(episode_dir);
        tp::check_episode_for_model(ep, *model);
    } else {
        single = tp_cli::load_observation(in, *model);
    }
    const int n_samples = episode ? ep.n_steps() : 1;

    tp::PolicyState state(*model, threads);
    tp::PolicyOptions opt;
    opt.image_size = image_size;
    Row ref_row;
    ref_row.spec = reference;
    ref_row.name = tp::sampler_spec_string(reference);
    tp::PolicyResult encoded, ref, r;
    const auto t_start = std::chrono::steady_clock::now();
    auto last_progress = t_start;
    for (int o = 0; o < n_samples; ++o) {
        tp::EpisodeFrame frame;
        if (episode) {
            frame = tp::load_episode_frame(ep, o);
            tp::policy_encode(*model, state, tp::episode_observation(ep, o, frame, *model, in.seed), opt, encoded);
        } else {
            tp::policy_encode(*model, state, single->obs, opt, encoded);
        }
        tp::policy_sample(*model, state, reference, false, ref);
        accumulate(ref_row, ref, ref);
        for (size_t k = 0; k < rows.size(); ++k) {
            tp::policy_sample(*model, state, rows[k].spec, false, r);
            accumulate(rows[k], r, ref);
            // progress on stderr once the run has taken a second, at most once a second
            const auto now = std::chrono::steady_clock::now();
            if (now - last_progress > std::chrono::seconds(1) && (o + 1 < n_samples || k + 1 < rows.size())) {
                std::fprintf(stderr, "samplers: observation %d of %d, sampler %zu of %zu (%s), %.0f s\n", o + 1,
                             n_samples, k + 1, rows.size(), rows[k].name.c_str(),
                             std::chrono::duration<double>(now - t_start).count());
                last_progress = now;
            }
        }
    }
    const double n_obs = n_samples;
    const std::string model_name = std::filesystem::path(model_path).filename().string();

    auto row_json = [&](const Row& row) {
        return nlohmann::json{{"sampler", row.name},
                              {"nfe", row.nfe / n_obs},
                              {"ms", row.ms / n_obs},
                              {"ms_per_nfe", row.nfe > 0 ? row.ms / row.nfe : 0.0},
                              {"steps", row.steps / n_obs},
                              {"failed_steps", row.failed / n_obs},
                              {"max_abs_preclamp", row.dev.max_pre},
                              {"mean_abs_preclamp", row.dev.mean_pre()},
                              {"max_abs_clamped", row.dev.max_clamped},
                              {"mean_abs_clamped", row.dev.mean_clamped()},
                              {"differs_1e-3", row.dev.n_chunks_over}};
    };

    if (!csv_path.empty()) {
        std::string csv = "sampler,nfe,ms,ms_per_nfe,steps,failed_steps,max_abs_preclamp,mean_abs_preclamp,"
                          "max_abs_clamped,mean_abs_clamped,differs_1e-3,observations\n";
        char buf[512];
        for (const Row* row : [&] {
                 std::vector<const Row*> v{&ref_row};
                 for (const Row& x : rows) v.push_back(&x);
                 return v;
             }()) {
            std::snprintf(buf, sizeof buf, ",%.6g,%.6g,%.6g,%.6g,%.6g,%.6e,%.6e,%.6e,%.6e,%d,%d\n", row->nfe / n_obs,
                          row->ms / n_obs, row->nfe > 0 ? row->ms / row->nfe : 0.0, row->steps / n_obs,
                          row->failed / n_obs, row->dev.max_pre, row->dev.mean_pre(),
                          row->dev.max_clamped, row->dev.mean_clamped(), row->dev.n_chunks_over,
                          n_samples);
            csv += tp::csv_field(row->name) + buf;
        }
        tp::AtomicFile f(csv_path);
        f.write(csv.data(), csv.size());
        f.commit();
    }

    if (!plot_path.empty()) {
        tp_cli::LogLogPlot plot;
        plot.title = model_name + ": deviation from " + ref_row.name + ", " + std::to_string(n_samples) +
                     (n_samples == 1 ? " observation" : " observations");
        plot.x_label = "velocity evaluations per chunk (NFE)";
        plot.y_label = "max |a - a_ref| over the chunk, before clamping";
        std::map<std::string, size_t> index;
        for (const Row& row : rows) {
            const std::string fam = family(row.name);
            if (!index.count(fam)) {
                index[fam] = plot.series.size();
                plot.series.push_back({fam, {}, {}});
            }
            plot.series[index[fam]].x.push_back(row.nfe / n_obs);
            plot.series[index[fam]].y.push_back(row.dev.max_pre);
            if (row.name == "euler:" + std::to_string(c.num_sampling_steps))
                plot.highlights.push_back({row.nfe / n_obs, row.dev.max_pre, "FLOWER default " + row.name});
        }
        tp_cli::write_loglog_png(plot, plot_path);
    }

    if (json) {
        nlohmann::json j;
        j["model"] = model_path;
        j["observations"] = n_samples;
        if (episode) j["episode"] = episode_dir;
        j["reference"] = row_json(ref_row);
        j["rows"] = nlohmann::json::array();
        for (const Row& row : rows) j["rows"].push_back(row_json(row));
        j["threads"] = threads;
        std::printf("%s\n", j.dump().c_str());
        return 0;
    }
    std::printf("model %s, %d observation%s%s, %d thread%s; reference %s: %.0f NFE, %.1f ms per chunk\n",
                model_name.c_str(), n_samples, n_samples == 1 ? "" : "s",
                episode ? (" (episode " + ep.name + ")").c_str() : "", threads, threads == 1 ? "" : "s",
                ref_row.name.c_str(), ref_row.nfe / n_obs, ref_row.ms / n_obs);
    std::printf("deviation of the actions from the reference (max and mean absolute, before and after clamping); "
                "'differs': clamped chunk off by > %g somewhere\n", kActionTolerance);
    std::printf("%-32s %8s %10s %8s %11s %11s %11s %11s %8s\n", "sampler", "NFE", "ms/chunk", "ms/NFE", "max pre",
                "mean pre", "max clamp", "mean clamp", "differs");
    for (const Row& row : rows) {
        const std::string differs = n_samples == 1 ? (row.dev.n_chunks_over ? "yes" : "no")
                                                   : std::to_string(row.dev.n_chunks_over) + "/" + std::to_string(n_samples);
        std::printf("%-32s %8.1f %10.2f %8.3f %11.3e %11.3e %11.3e %11.3e %8s\n", row.name.c_str(), row.nfe / n_obs,
                    row.ms / n_obs, row.nfe > 0 ? row.ms / row.nfe : 0.0, row.dev.max_pre,
                    row.dev.mean_pre(), row.dev.max_clamped,
                    row.dev.mean_clamped(), differs.c_str());
    }
    if (!csv_path.empty()) std::printf("wrote %s\n", csv_path.c_str());
    if (!plot_path.empty()) std::printf("wrote %s\n", plot_path.c_str());
    return 0;
}

tp_cli::Command cmd("samplers", "compare flow samplers: NFE, time and deviation from a reference solution",
                    &samplers_main);

}  // namespace
