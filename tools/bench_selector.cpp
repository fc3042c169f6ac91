// `thinkproprio bench-selector`: the selector stage alone (runtime/selector.cpp's selector_select: both branches'
// certified votes, the union and the context token), repeated many times on one observation's real inputs. A whole
// chunk runs the selector once among seconds of matmuls, so its per-chunk timing on a shared machine is mostly noise;
// this runs policy_encode once (the bench's default inputs) and then times selector_select alone, back to back, and
// its votes alone (selector_votes), reporting median / min / mean. Between repetitions the context projection's
// weights stay cached, unlike in a chunk: the chunk timing (`thinkproprio bench`) is the one users see.
#include <algorithm>
#include <chrono>
#include <cstdio>
#include <sstream>
#include <string>
#include <vector>

#include "analysis/image_file.h"
#include "runtime/image.h"
#include "runtime/model.h"
#include "runtime/policy.h"
#include "runtime/selector.h"
#include "tools/command.h"
#include "tools/observation_args.h"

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
    s.mean /= v.size();
    return s;
}

template <class F>
Stats time_repeated(int repeat, F&& f) {
    std::vector<double> us;
    us.reserve(repeat);
    for (int i = 0; i < repeat; ++i) {
        const auto t0 = Clock::now();
        f();
        us.push_back(std::chrono::duration<double, std::micro>(Clock::now() - t0).count());
    }
    return stats_of(us);
}

int bench_selector_main(int argc, char** argv) {
    CLI::App app("Time the selector stage alone, repeated, on one observation's inputs (the bench's defaults).",
                 "thinkproprio bench-selector");
    std::string model_path, static_path, gripper_path, instruction, proprio_text;
    int threads = 2, repeat = 2000, warmup = 50;
    app.add_option("model", model_path, "model.gguf (a ThinkProprio-mode model)")->required()->check(CLI::ExistingFile);
    app.add_option("--threads", threads, "threads (default 2)")->check(CLI::Range(1, 256));
    app.add_option("--repeat", repeat, "timed repetitions of each measurement (default 2000)")->check(CLI::Range(1, 10000000));
    app.add_option("--warmup", warmup, "untimed repetitions first (default 50)")->check(CLI::Range(0, 1000000));
    tp_cli::add_bench_observation_options(app, static_path, gripper_path, instruction, proprio_text);
    tp_cli::parse_or_exit(app, argc, argv);

    auto model = tp::Model::load(model_path);
    if (!model->has_selector()) {
        std::fprintf(stderr, "%s: %s is a FLOWER-mode model (no selector)\n", app.get_name().c_str(), model_path.c_str());
        return 2;
    }
    std::vector<double> proprio;
    std::stringstream ss(proprio_text);
    for (std::string item; std::getline(ss, item, ',');) proprio.push_back(std::strtod(item.c_str(), nullptr));
    tp::RgbImage sv = tp::load_image(static_path), gv = tp::load_image(gripper_path);
    tp::Observation obs = tp::observation_from_images(sv, gv);
    obs.instruction = instruction;
    obs.proprio = proprio;
    tp::PolicyState st(*model, threads);
    tp::PolicyResult r;
    tp::policy_encode(*model, st, obs, tp::PolicyOptions(), r);  // fills st.visual, st.text_embd, st.prop_guide

    const int D = model->config().text_d, Nv = r.n_visual_tokens;
    const int L = static_cast<int>(r.token_ids.size()), n_prop = static_cast<int>(r.proprio_ids.size());
    tp::ThreadPool* pool = &st.pool();
    tp::SelectorResult sel;
    auto select = [&] { tp::selector_select(*model, st.visual.data(), Nv, st.text_embd.data(), L, st.prop_guide.data(),
                                            n_prop, sel, pool); };
    select();
    for (int i = 0; i < warmup; ++i) select();
    if (sel.kept != r.kept) {
        std::fprintf(stderr, "%s: the repeated selector kept a different set than the policy step\n", app.get_name().c_str());
        return 1;
    }
    const Stats all = time_repeated(repeat, select);

    // The votes alone (the fused certified pass), with the branches selector_select builds.
    const tp::SelectorWeights& w = model->selector;
    auto weight = [](const tp::Tensor& t) { return t.present() ? t.f32() : nullptr; };
    tp::SelectorBranch branches[2];
    branches[0] = {sel.lang_guide.data(), L, weight(w.lang_query_norm)};
    branches[1] = {st.prop_guide.data(), n_prop, weight(w.prop_query_norm)};
    tp::SelectorVotes votes;
    auto vote = [&] { tp::selector_votes(st.visual.data(), Nv, D, weight(w.visual_norm), branches, votes, pool); };
    for (int i = 0; i < warmup; ++i) vote();
    const Stats votes_only = time_repeated(repeat, vote);

    std::printf("model: %s, %d visual tokens (D = %d), %d + %d guide rows, %zu kept, %d fallback rows; kernels %s\n",
                model_path.c_str(), Nv, D, L, n_prop, sel.kept.size(), sel.fallback_rows,
                tp::isa_name(tp::active_isa()));
    std::printf("threads %d, %d repetitions after %d warm-up (us)   median      min     mean\n", threads, repeat, warmup);
    std::printf("  selector_select (votes, union, context token) %8.1f %8.1f %8.1f\n", all.median, all.min, all.mean);
    std::printf("  selector_votes (the certified votes alone)    %8.1f %8.1f %8.1f\n", votes_only.median, votes_only.min,
                votes_only.mean);
    return 0;
}

const tp_cli::Command kCommand("bench-selector", "time the selector stage alone, repeated (microbenchmark)",
                               bench_selector_main);

}  // namespace
