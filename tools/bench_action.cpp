// `thinkproprio bench-action`: the action head alone, repeated: the cross-attention keys / values of the context
// (action_context, once per chunk) and the sampler (policy_sample: every velocity evaluation of the model's Euler
// steps), back to back on one observation's real encoder output (policy_encode of the bench's default inputs). The
// action head is bandwidth bound (10 rows over every DiT matrix per Euler step), so it prints the weight bytes each
// part streams and the GB/s that achieves, and with --peak the machine's read bandwidth measured in the same run
// (kernels/peak.h) to compare against. The chunk timing (`thinkproprio bench`) is the one users see; this one is
// for A/B comparisons of kernel changes, whose few-ms differences drown in a whole chunk's variance.
#include <algorithm>
#include <chrono>
#include <ctime>
#include <cstdio>
#include <cstring>
#include <string>
#include <vector>

#include "analysis/image_file.h"
#include "kernels/peak.h"
#include "runtime/action_head.h"
#include "runtime/image.h"
#include "runtime/model.h"
#include "runtime/policy.h"
#include "tools/command.h"
#include "tools/observation_args.h"
#include "tools/stage_work.h"

namespace {

using Clock = std::chrono::steady_clock;

struct Stats {
    double median = 0, min = 0, mean = 0;
};

Stats stats_of(std::vector<double> v) {
    std::sort(v.begin(), v.end());
    Stats s;
    if (v.empty()) return s;
    s.median = v[v.size() / 2];
    s.min = v.front();
    for (double x : v) s.mean += x;
    s.mean /= static_cast<double>(v.size());
    return s;
}

double process_cpu_ms() {
    timespec ts{};
    clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &ts);
    return ts.tv_sec * 1e3 + ts.tv_nsec * 1e-6;
}

// Wall time, and the process's CPU time (all threads; on a loaded machine it excludes waiting for a core).
struct Timed {
    Stats wall, cpu;
};

template <class F>
Timed time_repeated(int repeat, F&& f) {
    std::vector<double> ms, cpu;
    ms.reserve(repeat);
    cpu.reserve(repeat);
    for (int i = 0; i < repeat; ++i) {
        const double c0 = process_cpu_ms();
        const auto t0 = Clock::now();
        f();
        ms.push_back(std::chrono::duration<double, std::milli>(Clock::now() - t0).count());
        cpu.push_back(process_cpu_ms() - c0);
    }
    return {stats_of(ms), stats_of(cpu)};
}

int bench_action_main(int argc, char** argv) {
    CLI::App app("Time the action head alone (cross-attention K / V and the sampler), repeated, on one observation's "
                 "encoder output (the bench's default inputs); weight bytes streamed and GB/s achieved.",
                 "thinkproprio bench-action");
    std::string model_path, static_path, gripper_path, instruction, proprio_text;
    int threads = 2, repeat = 20, warmup = 2;
    bool peak = false;
    app.add_option("model", model_path, "model.gguf")->required()->check(CLI::ExistingFile);
    app.add_option("--threads", threads, "threads (default 2)")->check(CLI::Range(1, 256));
    app.add_option("--repeat", repeat, "timed repetitions of each part (default 20)")->check(CLI::Range(1, 1000000));
    app.add_option("--warmup", warmup, "untimed repetitions first (default 2)")->check(CLI::Range(0, 1000000));
    app.add_flag("--peak", peak, "also measure the machine's read bandwidth (kernels/peak.h) and print the share of it");
    tp_cli::add_bench_observation_options(app, static_path, gripper_path, instruction, proprio_text);
    tp_cli::parse_or_exit(app, argc, argv);

    auto model = tp::Model::load(model_path);
    tp::RgbImage sv = tp::load_image(static_path), gv = tp::load_image(gripper_path);
    tp::Observation obs = tp::observation_from_images(sv, gv);
    obs.instruction = instruction;
    obs.proprio = tp_cli::parse_proprio(proprio_text);
    if (!model->has_selector()) obs.proprio.clear();
    tp::PolicyState st(*model, threads);
    tp::PolicyResult r;
    tp::policy_predict(*model, st, obs, tp::PolicyOptions(), r);  // st: the encoder output, K / V, the noise
    const std::vector<float> first_actions = r.actions;
    const int N = r.n_encoder_tokens;
    const std::vector<float> features = st.sequence;  // the encoder output action_context reads
    tp::ThreadPool* pool = &st.pool();

    auto context = [&] { tp::action_context(*model, features.data(), N, st.action_ctx, pool); };
    const tp::SamplerSpec spec;  // the model's default (euler:num_sampling_steps), as a chunk runs it
    auto sample = [&] { tp::policy_sample(*model, st, spec, false, r); };
    for (int i = 0; i < warmup; ++i) {
        context();
        sample();
    }
    const Timed ctx = time_repeated(repeat, context);
    const Timed smp = time_repeated(repeat, sample);
    if (std::memcmp(r.actions.data(), first_actions.data(), sizeof(float) * first_actions.size()) != 0) {
        std::fprintf(stderr, "%s: the repeated action head gave different actions than the policy step\n",
                     app.get_name().c_str());
        return 1;
    }

    const tp_cli::StepWork w = tp_cli::step_work(*model, r, model->config().image_size);
    const int steps = r.sampler_stats.nfe;
    const double once_mb = w.action_once_bytes * 1e-6, step_mb = w.action_per_step_bytes * 1e-6;
    std::printf("model: %s, %d context tokens, sampler %s (%d velocity evaluations); kernels %s, threads %d\n",
                model_path.c_str(), N, r.sampler.c_str(), steps, tp::isa_name(tp::active_isa()), threads);
    std::printf("weights streamed: %.1f MB once (context K / V), %.1f MB per velocity evaluation\n", once_mb, step_mb);
    double read_gbs = 0;
    if (peak) read_gbs = tp::peak_read_bandwidth(*pool).per_second * 1e-9;
    std::printf("%d repetitions after %d warm-up (ms)        median      min     mean   cpu (median)   GB/s (median)%s\n",
                repeat, warmup, read_gbs > 0 ? "  of read peak" : "");
    auto row = [&](const char* name, const Timed& t, double mb) {
        const Stats& s = t.wall;
        const double gbs = mb / s.median;  // MB per ms = GB/s
        std::printf("  %-38s %8.2f %8.2f %8.2f %10.2f %12.1f", name, s.median, s.min, s.mean, t.cpu.median, gbs);
        if (read_gbs > 0) std::printf("   %5.1f %%", 100.0 * gbs / read_gbs);
        std::printf("\n");
    };
    row("context K / V (action_context)", ctx, once_mb);
    row("sampler (all velocity evaluations)", smp, step_mb * steps);
    if (read_gbs > 0) std::printf("read peak (same run): %.1f GB/s\n", read_gbs);
    return 0;
}

const tp_cli::Command kCommand("bench-action", "time the action head alone, repeated (microbenchmark, GB/s)",
                               bench_action_main);

}  // namespace
