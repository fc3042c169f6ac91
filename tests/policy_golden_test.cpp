// The acceptance test of the runtime: the C++ f32 path against the independent float64 PyTorch reference
// (tests/reference/thinkproprio_ref.py, goldens in tests/data/golden/<case>/ made by make_golden.py).
// For every case: prompt and proprio ids, the selector's per-row votes and the kept-token sets exactly; every float
// intermediate within the tolerance the reference recorded for it in meta.json (`tolerances.<name>.max_abs`: 10x the
// reference's own float32-vs-float64 error); the number of Euler steps as the golden files have them. Every float
// check fails on NaN / Inf (tp_test::max_abs_diff, tp_test::within), and a test below proves it by poisoning a weight.
// Every checkpoint is in the repository or made by `synth`: nothing here can skip.
#include <cmath>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <map>
#include <set>

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include "base/error.h"
#include "formats/gguf.h"
#include "formats/npy.h"
#include "kernels/kernels.h"
#include "analysis/image_file.h"
#include "runtime/image.h"
#include "runtime/model.h"
#include "runtime/policy.h"
#include "tests/test_util.h"

namespace fs = std::filesystem;
using nlohmann::json;

namespace {

std::string golden_root() { return tp_test::source_dir() + "/tests/data/golden"; }

std::vector<std::string> case_names() {
    std::vector<std::string> names;
    if (!fs::exists(golden_root())) return names;
    for (auto& e : fs::directory_iterator(golden_root()))
        if (fs::exists(e.path() / "meta.json") && e.path().filename() != "resize") names.push_back(e.path().filename().string());
    std::sort(names.begin(), names.end());
    return names;
}

json read_json(const std::string& path) {
    std::ifstream f(path);
    if (!f) throw std::runtime_error("cannot open " + path);
    return json::parse(f);
}

json case_meta(const std::string& name) { return read_json(golden_root() + "/" + name + "/meta.json"); }

std::string sha256_of(const std::string& path) {
    auto r = tp_test::run("sha256sum '" + path + "'");
    return r.out.substr(0, 64);
}

// The checkpoint a case was made from: `repo:` paths are committed files, `synth:` ones are regenerated.
std::string checkpoint_for(const json& meta, const std::string& dir) {
    const std::string src = meta["checkpoint_path"];
    if (src.rfind("repo:", 0) == 0) return tp_test::source_dir() + "/" + src.substr(5);
    if (src.rfind("synth:", 0) != 0) throw std::runtime_error("unknown checkpoint_path " + src);
    const std::string ckpt = dir + "/synth.safetensors";
    std::string args;
    for (const auto& a : meta["synth_args"]) {
        std::string s = a;
        if (s == "synth") continue;
        args += " " + (s == "<path>" ? ckpt : s);
    }
    auto r = tp_test::run(tp_test::cli() + " synth" + args);
    if (r.exit_code != 0) throw std::runtime_error("synth" + args + " failed: " + r.err);
    return ckpt;
}

// Converts (once per process and type) the checkpoint a case names. f32 measures the runtime alone.
std::string model_for(const json& meta, const std::string& type = "f32") {
    static std::map<std::string, std::string> ckpts, models;
    const std::string key = meta["checkpoint"];
    if (!ckpts.count(key)) {
        const std::string ckpt = checkpoint_for(meta, tp_test::temp_dir("golden-ckpt"));
        EXPECT_TRUE(tp_test::file_exists(ckpt)) << ckpt;
        EXPECT_EQ(sha256_of(ckpt), meta["sha256"].get<std::string>())
            << ckpt << " is not the checkpoint the goldens were made from (synth output changed? "
            << "regenerate with tests/reference/make_golden.py)";
        ckpts[key] = ckpt;
    }
    const std::string mkey = key + "/" + type;
    if (models.count(mkey)) return models[mkey];
    const std::string gguf = tp_test::temp_dir("golden-model") + "/model-" + type + ".gguf";
    auto r = tp_test::run(tp_test::cli() + " convert '" + ckpts[key] + "' --out '" + gguf + "' --type " + type +
                          " --embed-type " + type + " --embed-f32-rows 0 --quiet --tokenizer '" + tp_test::source_dir() +
                          "/tests/data/florence2/tokenizer.json'");
    if (r.exit_code != 0) throw std::runtime_error("convert failed: " + r.err);
    models[mkey] = gguf;
    return gguf;
}

// What one case produced against its golden: the failures (empty = pass) and the measured differences.
struct Report {
    std::vector<std::string> failures;
    std::map<std::string, double> diff;  // float array -> max abs difference (NaN if any value was not finite)
    tp::PolicyResult result;
    void fail(const std::string& s) { failures.push_back(s); }
};

template <typename A, typename B>
void same(Report& rep, const std::string& what, const A& got, const B& want) {
    if (!(got == want)) rep.fail(what + " differs from the reference");
}

void close(Report& rep, const std::string& dir, const json& meta, const std::string& name,
           const std::vector<float>& got) {
    std::vector<int64_t> shape;
    const std::vector<float> want = tp::read_npy_f32(dir + "/" + name + ".npy", &shape);
    const json& t = meta["tolerances"];
    if (!t.contains(name) || !t[name].contains("max_abs")) {
        rep.fail(name + ": meta.json records no tolerance");
        return;
    }
    const double tol = t[name]["max_abs"];
    if (got.size() != want.size()) {
        rep.fail(name + ": " + std::to_string(got.size()) + " values, the reference has " + std::to_string(want.size()));
        return;
    }
    const double d = tp_test::max_abs_diff(got, want);
    rep.diff[name] = d;
    if (!tp_test::within(d, tol)) rep.fail(name + ": max abs diff " + std::to_string(d) + " > " + std::to_string(tol));
    std::printf("  %-20s max abs diff %.2e (tolerance %.1e = %.1fx of it, max |golden| %.3g)\n", name.c_str(), d, tol,
                tol / std::max(d, 1e-30), tp_test::max_abs(want));
}

std::vector<int> read_i64_as_int(const std::string& path) {
    tp::NpyArray a = tp::read_npy(path);
    std::vector<int> out(a.numel());
    const int64_t* p = reinterpret_cast<const int64_t*>(a.bytes.data());
    for (int64_t i = 0; i < a.numel(); ++i) out[i] = static_cast<int>(p[i]);
    return out;
}

// The reference's number of Euler steps: its velocity_step<k>.npy files, which must agree with meta.json.
int reference_steps(const std::string& dir, const json& meta, Report& rep) {
    int k = 0;
    while (tp_test::file_exists(dir + "/velocity_step" + std::to_string(k) + ".npy")) ++k;
    if (k != meta.value("num_sampling_steps", -1))
        rep.fail("velocity_step files: " + std::to_string(k) + ", meta.json num_sampling_steps: " +
                 std::to_string(meta.value("num_sampling_steps", -1)));
    return k;
}

// Runs one case on a model (default: the case's checkpoint at f32) and compares everything the golden holds.
Report run_case(const std::string& name, const std::string& gguf_override = "", bool compare_floats = true) {
    const std::string dir = golden_root() + "/" + name;
    const json meta = case_meta(name);
    Report rep;
    const std::string gguf = gguf_override.empty() ? model_for(meta) : gguf_override;
    auto model = tp::Model::load(gguf);
    same(rep, "mode (selector present)", model->has_selector(), !meta["flower_mode"].get<bool>());

    tp::RgbImage st = tp::load_image(dir + "/static.png"), gr = tp::load_image(dir + "/gripper.png");
    std::vector<int64_t> nshape;
    std::vector<float> noise = tp::read_npy_f32(dir + "/noise.npy", &nshape);
    tp::Observation obs = tp::observation_from_images(st, gr);
    obs.instruction = meta["instruction"];
    obs.proprio = meta["proprio"].get<std::vector<double>>();
    obs.noise = noise.data();
    tp::PolicyOptions opt;
    opt.image_size = meta["image_size"];
    opt.keep_intermediates = true;
    tp::PolicyState state(*model, 2);
    tp::PolicyResult& r = rep.result;
    try {
        tp::policy_predict(*model, state, obs, opt, r);
    } catch (const tp::Error& e) {  // e.g. the sampler refusing a non-finite velocity; the stages before it still
        rep.fail(std::string("predict: ") + e.what());  // left their intermediates in r, compared below
    }

    same(rep, "token_ids", r.token_ids, meta["token_ids"].get<std::vector<int32_t>>());
    same(rep, "n_visual_tokens", r.n_visual_tokens, meta["n_visual_tokens"].get<int>());
    same(rep, "n_encoder_tokens", r.n_encoder_tokens, meta["n_encoder_tokens"].get<int>());
    if (model->has_selector()) {
        same(rep, "proprio_ids", r.proprio_ids, meta["proprio_ids"].get<std::vector<int32_t>>());
        same(rep, "kept.lang", r.kept_lang, meta["kept"]["lang"].get<std::vector<int>>());
        same(rep, "kept.prop", r.kept_prop, meta["kept"]["prop"].get<std::vector<int>>());
        same(rep, "kept.union", r.kept, meta["kept"]["union"].get<std::vector<int>>());
        same(rep, "selector_lang_argmax", r.selector_lang_argmax, read_i64_as_int(dir + "/selector_lang_argmax.npy"));
        same(rep, "selector_prop_argmax", r.selector_prop_argmax, read_i64_as_int(dir + "/selector_prop_argmax.npy"));
        same(rep, "counts.lang_only", r.lang_only, meta["counts"]["lang_only"].get<int>());
        same(rep, "counts.prop_only", r.prop_only, meta["counts"]["prop_only"].get<int>());
        same(rep, "counts.both", r.both, meta["counts"]["both"].get<int>());
    }
    std::printf("case %s (%s): %zu of %d visual tokens kept, %d encoder tokens, %d selector rows recomputed in double\n",
                name.c_str(), tp::isa_name(tp::active_isa()), r.kept.size(), r.n_visual_tokens, r.n_encoder_tokens,
                r.selector_fallback_rows);
    const int steps = reference_steps(dir, meta, rep);
    same(rep, "number of Euler steps (velocities)", static_cast<int>(r.velocities.size()), steps);
    if (!compare_floats) {
        const std::vector<float> want = tp::read_npy_f32(dir + "/actions.npy", &nshape);
        rep.diff["actions"] = tp_test::max_abs_diff(r.actions, want);
        double sum = 0;  // NaN propagates
        for (size_t i = 0; i < want.size() && i < r.actions.size(); ++i) sum += std::fabs(double(r.actions[i]) - want[i]);
        rep.diff["actions_mean"] = r.actions.size() == want.size() ? sum / want.size() : NAN;
        return rep;
    }
    if (model->has_selector()) close(rep, dir, meta, "context_token", r.context_token);
    if (meta.value("has_pixel_static", true)) close(rep, dir, meta, "pixel_static", r.pixel_static);
    for (const char* n : {"davit_static", "visual_tokens", "encoder_input", "encoder_output", "context"}) {
        const std::vector<float>* got = nullptr;
        if (!std::strcmp(n, "davit_static")) got = &r.davit_static;
        if (!std::strcmp(n, "visual_tokens")) got = &r.visual_tokens;
        if (!std::strcmp(n, "encoder_input")) got = &r.encoder_input;
        if (!std::strcmp(n, "encoder_output")) got = &r.encoder_output;
        if (!std::strcmp(n, "context")) got = &r.context;
        close(rep, dir, meta, n, *got);
    }
    for (int k = 0; k < steps; ++k)  // a velocity the run did not produce fails as 0 values
        close(rep, dir, meta, "velocity_step" + std::to_string(k),
              k < static_cast<int>(r.velocities.size()) ? r.velocities[k] : std::vector<float>());
    close(rep, dir, meta, "actions_preclamp", r.actions_preclamp);
    close(rep, dir, meta, "actions", r.actions);
    return rep;
}

void expect_pass(const Report& rep) {
    for (const auto& f : rep.failures) ADD_FAILURE() << f;
}

class PolicyGolden : public ::testing::TestWithParam<std::string> {};

TEST_P(PolicyGolden, MatchesReference) { expect_pass(run_case(GetParam())); }

// Every kernel level the CPU has (scalar, AVX2, AVX-512, with VNNI, with BF16) reaches the same answers end to end.
TEST(PolicyGoldenIsa, EveryIsaTheCpuHasMatchesReference) {
    const tp::Isa best = tp::active_isa();
    for (int i = 0; i < tp::kIsaCount; ++i) {
        const tp::Isa isa = tp::Isa(i);
        if (!tp::isa_supported(isa)) {
            std::printf("ISA %s: not supported by this CPU, not run\n", tp::isa_name(isa));
            continue;
        }
        SCOPED_TRACE(tp::isa_name(isa));
        tp::set_active_isa(isa);
        expect_pass(run_case("synth-tiny-224-1"));
        expect_pass(run_case("synth-flower-112-0"));
    }
    tp::set_active_isa(best);
}

INSTANTIATE_TEST_SUITE_P(Cases, PolicyGolden, ::testing::ValuesIn(case_names()),
                         [](const ::testing::TestParamInfo<std::string>& i) {
                             std::string n = i.param;
                             for (char& ch : n) if (!isalnum(static_cast<unsigned char>(ch))) ch = '_';
                             return n;
                         });

// The required cases exist and every one can run here: its checkpoint is committed or made by synth, and it has the
// files and tolerances the comparison reads (a case that cannot run fails its own test; none can skip).
TEST(PolicyGoldenSet, CoversTheRequiredCases) {
    int trained = 0, synth224 = 0, synth112 = 0, flower = 0;
    for (const auto& n : case_names()) {
        const json meta = case_meta(n);
        const std::string src = meta["checkpoint_path"];
        if (src.rfind("repo:", 0) == 0)
            EXPECT_TRUE(tp_test::file_exists(tp_test::source_dir() + "/" + src.substr(5))) << n << ": " << src;
        else
            EXPECT_EQ(src.rfind("synth:", 0), 0u) << n << ": checkpoint_path " << src << " is neither repo: nor synth:";
        EXPECT_GE(meta.value("num_sampling_steps", 0), 1) << n;
        for (const char* t : {"davit_static", "visual_tokens", "encoder_output", "actions"})
            EXPECT_TRUE(meta["tolerances"].contains(t)) << n << " has no tolerance for " << t;
        trained += n.rfind("trained-tiny", 0) == 0;
        synth224 += n.rfind("synth-tiny-224", 0) == 0;
        synth112 += n.rfind("synth-tiny-112", 0) == 0;
        flower += n.rfind("synth-flower", 0) == 0;
    }
    EXPECT_GE(trained, 3);
    EXPECT_GE(synth224, 2);
    EXPECT_GE(synth112, 2);
    EXPECT_GE(flower, 2);
}

// The checks above cannot pass on NaN: a NaN written into one weight of the text encoder (after the vision tower and
// the selector) makes every comparison downstream of it fail, while those upstream still pass. policy_predict checks
// each stage's output (runtime/finite_check.h): the encoder output is kept for the comparison and then refused, so
// the prediction is an error naming that stage, and the action head's arrays fail as not produced.
TEST(PolicyGoldenChecks, ANaNInOneStageFailsEveryCheckDownstream) {
    // (the helpers themselves: tests/test_util_test.cpp)
    const std::string name = "trained-tiny-224-0";
    const std::string good = model_for(case_meta(name));
    const std::string bad = tp_test::temp_dir("golden-nan") + "/nan.gguf";
    fs::copy_file(good, bad);
    {
        tp::GGUFReader g(good);
        const tp::GGUFTensorInfo& t = g.tensor("t.blk.0.ffn_up.weight");
        ASSERT_EQ(t.type, tp::GGMLType::F32);
        std::fstream f(bad, std::ios::in | std::ios::out | std::ios::binary);
        const float nan = std::numeric_limits<float>::quiet_NaN();
        f.seekp(static_cast<std::streamoff>(g.data_offset() + t.offset));
        f.write(reinterpret_cast<const char*>(&nan), sizeof nan);
    }
    const Report rep = run_case(name, bad);
    std::set<std::string> failed;
    for (const auto& f : rep.failures) failed.insert(f.substr(0, f.find(':')));
    for (const char* upstream : {"pixel_static", "davit_static", "visual_tokens", "encoder_input", "context_token"})
        EXPECT_FALSE(failed.count(upstream)) << upstream << " is upstream of the poisoned weight";
    for (const char* downstream : {"encoder_output"}) {
        EXPECT_TRUE(failed.count(downstream)) << downstream << " passed with a NaN upstream";
        EXPECT_TRUE(rep.diff.count(downstream) && std::isnan(rep.diff.at(downstream))) << downstream;
    }
    for (const char* not_produced :
         {"context", "velocity_step0", "velocity_step1", "velocity_step3", "actions_preclamp", "actions"})
        EXPECT_TRUE(failed.count(not_produced)) << not_produced << " passed with a NaN upstream";
    ASSERT_TRUE(failed.count("predict"));
    bool named = false;
    for (const auto& f : rep.failures) named = named || f.find("non-finite value (nan) in the encoder output") != std::string::npos;
    EXPECT_TRUE(named) << "the error names the first stage with a non-finite value";
}

// Quantized models end to end against the float64 reference on the trained checkpoint's three cases (weights and
// word embeddings both of the type): the kept set may change a little (one flipped vote changes the encoder's
// sequence, which moves the actions far more than the weights' rounding does) and the actions move by the
// quantization error. Bounds are about twice the worst case measured (README "Quantized models end to end"); q4_0's
// largest single action error (1.49 of a possible 2) is not bounded, its mean error is. q8_0 / q4_0 quantise the
// activations per 32-block too (kernels/kernels.h, compute formats), in two passes in the layers nearest the votes
// (runtime/tensor_table.h, uses_residual_activations), so q8_0 keeps the kept-set agreement it had with f32
// activations (0.94; measured 0.971, one token of 34 / 35 on two cases; one int8 pass everywhere lost up to 3 of
// 36, README "Int8 activations and the kept set").
TEST(PolicyGoldenQuantized, F16Q8Q4StayWithinMeasuredBounds) {
    struct Bound {
        const char* type;
        double max_action_err;   // over the cases, max |action - reference|
        double mean_action_err;  // over the cases, the largest mean |action - reference|
        double min_overlap;      // over the cases, min |kept ∩ ref| / |kept ∪ ref|
    };
    for (const Bound b : {Bound{"f16", 3e-3, 5e-4, 1.0}, Bound{"q8_0", 0.5, 0.07, 0.94},
                          Bound{"q4_0", 2.0, 0.35, 0.7}}) {
        double worst_err = 0, worst_mean = 0, worst_overlap = 1;
        for (const std::string name : {"trained-tiny-224-0", "trained-tiny-224-1", "trained-tiny-224-2"}) {
            const json meta = case_meta(name);
            const Report rep = run_case(name, model_for(meta, b.type), /*compare_floats=*/false);
            const std::vector<int> ref = meta["kept"]["union"].get<std::vector<int>>();
            const std::set<int> a(rep.result.kept.begin(), rep.result.kept.end()), c(ref.begin(), ref.end());
            std::set<int> both, any = a;
            for (int i : c) (a.count(i) ? both : any).insert(i);
            const double overlap = double(both.size()) / double(any.size());
            const double err = rep.diff.at("actions"), mean = rep.diff.at("actions_mean");
            std::printf("%s %s: action error max %.3g mean %.3g, kept overlap %.3f (%zu of %zu)\n", b.type, name.c_str(),
                        err, mean, overlap, both.size(), any.size());
            worst_err = tp_test::max_nan(worst_err, err);
            worst_mean = tp_test::max_nan(worst_mean, mean);
            worst_overlap = std::min(worst_overlap, overlap);
            EXPECT_EQ(rep.result.token_ids, meta["token_ids"].get<std::vector<int32_t>>()) << b.type << " " << name;
        }
        EXPECT_TRUE(tp_test::within(worst_err, b.max_action_err)) << b.type << ": action error " << worst_err;
        EXPECT_TRUE(tp_test::within(worst_mean, b.mean_action_err)) << b.type << ": mean action error " << worst_mean;
        EXPECT_GE(worst_overlap, b.min_overlap) << b.type;
    }
}

// The README's claim "actions differ from the float64 reference by at most 1.2e-5 over the cases" holds.
TEST(PolicyGoldenSet, ActionErrorWithinTheReadmeClaim) {
    double worst = 0;
    for (const auto& n : case_names()) {
        const double d = run_case(n, "", false).diff.at("actions");
        worst = tp_test::max_nan(worst, d);
    }
    std::printf("largest action difference over %zu cases: %.3g\n", case_names().size(), worst);
    EXPECT_TRUE(tp_test::within(worst, 1.2e-5)) << worst;
}

}  // namespace
