// `thinkproprio bench`: per-stage timings of the control step for each thread count, with the machine's CPU flags
// and the kernel ISA in use; with --reference, the project's PyTorch reference (tests/reference/time_reference.py)
// is timed in the same run on the same inputs, and the ratios are printed per stage.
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

#include "analysis/results.h"
#include "base/error.h"
#include "kernels/kernels.h"
#include "analysis/image_file.h"
#include "runtime/image.h"
#include "runtime/model.h"
#include "runtime/policy.h"
#include "runtime/samplers/sampler.h"
#include "tools/command.h"
#include "tools/sampler_cli.h"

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

std::string shell_quote(const std::string& s) {
    std::string q = "'";
    for (char c : s) q += c == '\'' ? std::string("'\\''") : std::string(1, c);
    return q + "'";
}

int bench_main(int argc, char** argv) {
    CLI::App app("Time the control step per stage for each thread count; optionally the PyTorch reference too.",
                 "thinkproprio bench");
    std::string model_path, threads_text = "1,2", static_path, gripper_path, reference, python = "/usr/bin/python3";
    std::string sampler;
    std::string instruction = "push the red block to the left";
    std::string proprio_text = "0.02,-0.01,0.05,3.14,0.0,1.57,0.06,0.0,-0.48,0.0,-1.99,-0.02,1.5,0.79,1.0";
    int steps = 3, warmup = 1, image_size = 0;
    bool json = false;
    const std::string demo = std::string(THINKPROPRIO_SOURCE_DIR) + "/tests/data/demo/";
    static_path = demo + "static.png";
    gripper_path = demo + "gripper.png";
    app.add_option("model", model_path, "model.gguf")->required()->check(CLI::ExistingFile);
    app.add_option("--threads", threads_text, "comma-separated thread counts (default 1,2)");
    app.add_option("--steps", steps, "timed steps per thread count (mean and min reported)")->check(CLI::Range(1, 1000));
    app.add_option("--warmup", warmup, "untimed steps first (page faults on the mapped weights)")->check(CLI::Range(0, 100));
    app.add_option("--static", static_path, "static image (default: tests/data/demo/static.png)")->check(CLI::ExistingFile);
    app.add_option("--gripper", gripper_path, "gripper image")->check(CLI::ExistingFile);
    app.add_option("--instruction", instruction, "instruction");
    app.add_option("--proprio", proprio_text, "robot state, comma-separated (FLOWER-mode models ignore it)");
    app.add_option("--image-size", image_size, "bring images to this size (default: the model's)")->check(CLI::Range(16, 4096));
    app.add_option("--sampler", sampler, std::string("flow sampler (default: euler with the model's "
                   "num_sampling_steps): ") + tp::sampler_spec_help());
    app.add_option("--reference", reference,
                   "the source checkpoint of MODEL: also time tests/reference/time_reference.py (PyTorch, float32) "
                   "on the same inputs, noise and thread counts, and print the ratios")
        ->check(CLI::ExistingFile);
    app.add_option("--python", python, "python with torch for --reference (default /usr/bin/python3)");
    app.add_flag("--json", json, "print one JSON object");
    tp_cli::parse_or_exit(app, argc, argv);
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

    nlohmann::json out;
    out["machine"] = {{"cpu", cpu_model()}, {"cpu_flags", tp::cpu_features().describe()},
                      {"kernels", tp::isa_name(tp::active_isa())}};
    out["model"] = model_path;
    out["steps"] = steps;
    out["warmup"] = warmup;
    tp::PolicyResult r;
    for (int threads : thread_counts) {
        tp::PolicyState state(*model, threads);
        for (int i = 0; i < warmup; ++i) tp::policy_predict(*model, state, obs, opt, r);
        std::vector<std::vector<double>> runs;
        double cpu_ms = 0;
        for (int i = 0; i < steps; ++i) {
            const double c0 = process_cpu_ms();
            tp::policy_predict(*model, state, obs, opt, r);
            cpu_ms += process_cpu_ms() - c0;
            std::vector<double> row;
            for (int s = 0; s < kNumStages; ++s) row.push_back(stage(r.timings, s));
            runs.push_back(row);
        }
        nlohmann::json mean, min;
        for (int s = 0; s < kNumStages; ++s) {
            double sum = 0, mn = 1e300;
            for (auto& row : runs) {
                sum += row[s];
                mn = std::min(mn, row[s]);
            }
            mean[kStages[s]] = sum / runs.size();
            min[kStages[s]] = mn;
        }
        out["thinkproprio"].push_back(
            {{"threads", threads}, {"mean_ms", mean}, {"min_ms", min}, {"cpu_ms_per_step", cpu_ms / steps}});
    }
    out["sampler"] = r.sampler;
    out["nfe"] = r.sampler_stats.nfe;
    out["sampler_stats"] = tp::sampler_stats_json(r.sampler_stats);
    out["kept"] = r.kept.size();
    out["selector_fallback_rows"] = r.selector_fallback_rows;
    out["n_visual_tokens"] = r.n_visual_tokens;
    out["actions"] = r.actions;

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
    std::printf("model: %s (%s mode), %d steps after %d warm-up, %zu of %d visual tokens kept\n", model_path.c_str(),
                model->has_selector() ? "ThinkProprio" : "FLOWER", steps, warmup, r.kept.size(), r.n_visual_tokens);
    std::printf("sampler: %s, %ld velocity evaluations per step\n", r.sampler.c_str(), r.sampler_stats.nfe);
    for (const auto& row : out["thinkproprio"]) {
        const int threads = row["threads"];
        std::printf("\nthreads %d           mean ms     min ms", threads);
        const nlohmann::json* ref_mean = nullptr;
        if (out.contains("reference"))
            for (const auto& rr : out["reference"]["results"])
                if (rr["threads"] == threads && !rr.value("kv_cache", false)) ref_mean = &rr["mean_ms"];
        if (ref_mean) std::printf("   PyTorch ms   PyTorch / ours");
        std::printf("\n");
        for (const char* s : kStages) {
            const double m = row["mean_ms"][s], mn = row["min_ms"][s];
            std::printf("  %-12s %10.1f %10.1f", s, m, mn);
            if (ref_mean && ref_mean->contains(s)) {
                const double p = (*ref_mean)[s];
                std::printf(" %12.1f %16.2f", p, m > 0 ? p / m : 0.0);
            }
            std::printf("\n");
        }
        std::printf("  cpu time per step (all threads): %.1f ms\n", row["cpu_ms_per_step"].get<double>());
    }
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
