// The acceptance test of the runtime: the C++ f32 path against the independent float64 PyTorch reference
// (tests/reference/thinkproprio_ref.py, goldens in tests/data/golden/<case>/ made by make_golden.py).
// For every case: prompt and proprio ids and the kept-token sets exactly, the selector's per-row votes exactly,
// every intermediate within the tolerance below, and the actions within 1e-4 absolute.
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <map>

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include "formats/npy.h"
#include "kernels/kernels.h"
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
    return json::parse(f);
}

std::string sha256_of(const std::string& path) {
    auto r = tp_test::run("sha256sum '" + path + "'");
    return r.out.substr(0, 64);
}

// Converts (once per process) the checkpoint a case names, at f32 so the comparison measures the runtime alone.
// Returns "" (and a reason) when the checkpoint cannot be had here.
std::string model_for(const json& meta, std::string& why) {
    static std::map<std::string, std::string> cache;
    const std::string key = meta["checkpoint"];
    if (cache.count(key)) return cache[key];
    const std::string dir = tp_test::temp_dir("golden-model");
    std::string ckpt;
    const std::string src = meta["checkpoint_path"];
    if (src.rfind("shared:", 0) == 0) {
        ckpt = tp_test::shared_dir() + "/" + src.substr(7);
        if (!fs::exists(ckpt)) {
            why = "shared checkpoint not present: " + ckpt;
            return "";
        }
    } else {
        ckpt = dir + "/synth.safetensors";
        std::string args;
        for (const auto& a : meta["synth_args"]) {
            std::string s = a;
            if (s == "synth") continue;
            args += " " + (s == "<path>" ? ckpt : s);
        }
        auto r = tp_test::run(tp_test::cli() + " synth" + args);
        if (r.exit_code != 0) {
            why = "synth failed: " + r.err;
            return "";
        }
    }
    const std::string want = meta["sha256"];
    const std::string got = sha256_of(ckpt);
    EXPECT_EQ(got, want) << ckpt << " is not the checkpoint the goldens were made from (synth output changed? "
                         << "regenerate with tests/reference/make_golden.py)";
    const std::string gguf = dir + "/model-f32.gguf";
    auto r = tp_test::run(tp_test::cli() + " convert '" + ckpt + "' --out '" + gguf + "' --type f32 --embed-type f32 --quiet" +
                          " --tokenizer '" + tp_test::source_dir() + "/tests/data/florence2/tokenizer.json'");
    EXPECT_EQ(r.exit_code, 0) << r.err;
    cache[key] = gguf;
    return gguf;
}

double max_abs_diff(const std::vector<float>& got, const std::vector<float>& want) {
    double m = 0;
    for (size_t i = 0; i < got.size(); ++i) m = std::max(m, std::fabs(double(got[i]) - double(want[i])));
    return m;
}

double max_abs(const std::vector<float>& v) {
    double m = 0;
    for (float x : v) m = std::max(m, std::fabs(double(x)));
    return m;
}

void expect_close(const std::string& dir, const std::string& name, const std::vector<float>& got, double tol) {
    std::vector<int64_t> shape;
    std::vector<float> want = tp::read_npy_f32(dir + "/" + name + ".npy", &shape);
    ASSERT_EQ(got.size(), want.size()) << name;
    const double d = max_abs_diff(got, want);
    EXPECT_LE(d, tol) << name << ": max abs diff " << d << " > " << tol;
    std::printf("  %-20s max abs diff %.2e (tolerance %.1e, max |golden| %.3g)\n", name.c_str(), d, tol, max_abs(want));
}

std::vector<int> read_i64_as_int(const std::string& path) {
    tp::NpyArray a = tp::read_npy(path);
    std::vector<int> out(a.numel());
    const int64_t* p = reinterpret_cast<const int64_t*>(a.bytes.data());
    for (int64_t i = 0; i < a.numel(); ++i) out[i] = static_cast<int>(p[i]);
    return out;
}

void check_case(const std::string& name) {
    const std::string dir = golden_root() + "/" + name;
    const json meta = read_json(dir + "/meta.json");
    std::string why;
    const std::string gguf = model_for(meta, why);
    if (gguf.empty()) GTEST_SKIP() << why;  // only the shared trained checkpoint can be absent
    auto model = tp::Model::load(gguf);
    ASSERT_EQ(model->has_selector(), !meta["flower_mode"].get<bool>());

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
    tp::PolicyResult r;
    tp::policy_predict(*model, state, obs, opt, r);

    EXPECT_EQ(r.token_ids, meta["token_ids"].get<std::vector<int32_t>>());
    EXPECT_EQ(r.n_visual_tokens, meta["n_visual_tokens"].get<int>());
    EXPECT_EQ(r.n_encoder_tokens, meta["n_encoder_tokens"].get<int>());
    if (model->has_selector()) {
        EXPECT_EQ(r.proprio_ids, meta["proprio_ids"].get<std::vector<int32_t>>());
        EXPECT_EQ(r.kept_lang, meta["kept"]["lang"].get<std::vector<int>>());
        EXPECT_EQ(r.kept_prop, meta["kept"]["prop"].get<std::vector<int>>());
        EXPECT_EQ(r.kept, meta["kept"]["union"].get<std::vector<int>>());
        EXPECT_EQ(r.selector_lang_argmax, read_i64_as_int(dir + "/selector_lang_argmax.npy"));
        EXPECT_EQ(r.selector_prop_argmax, read_i64_as_int(dir + "/selector_prop_argmax.npy"));
        EXPECT_EQ(r.lang_only, meta["counts"]["lang_only"].get<int>());
        EXPECT_EQ(r.prop_only, meta["counts"]["prop_only"].get<int>());
        EXPECT_EQ(r.both, meta["counts"]["both"].get<int>());
        expect_close(dir, "context_token", r.context_token, 1e-4);
    }
    std::printf("case %s (%s): %zu of %d visual tokens kept (%d of %d selector rows recomputed in double), "
                "%d encoder tokens\n", name.c_str(), tp::isa_name(tp::active_isa()), r.kept.size(), r.n_visual_tokens,
                r.selector_fallback_rows, model->has_selector() ? 2 * r.n_visual_tokens : 0, r.n_encoder_tokens);
    expect_close(dir, "pixel_static", r.pixel_static, 1e-6);
    {
        std::vector<int64_t> s;
        const double scale = max_abs(tp::read_npy_f32(dir + "/davit_static.npy", &s));
        expect_close(dir, "davit_static", r.davit_static, 1e-5 * (1.0 + scale));  // relative: values reach ~240
    }
    expect_close(dir, "visual_tokens", r.visual_tokens, 1e-4);
    expect_close(dir, "encoder_input", r.encoder_input, 1e-4);
    expect_close(dir, "encoder_output", r.encoder_output, 1e-4);
    expect_close(dir, "context", r.context, 1e-4);
    for (size_t k = 0; k < r.velocities.size(); ++k)
        expect_close(dir, "velocity_step" + std::to_string(k), r.velocities[k], 1e-4);
    expect_close(dir, "actions_preclamp", r.actions_preclamp, 1e-4);
    expect_close(dir, "actions", r.actions, 1e-4);
}

class PolicyGolden : public ::testing::TestWithParam<std::string> {};

TEST_P(PolicyGolden, MatchesReference) { check_case(GetParam()); }

// The portable and AVX2 kernels reach the same answers end to end (the dispatch picks AVX-512 on this machine).
TEST(PolicyGoldenIsa, EveryIsaTheCpuHasMatchesReference) {
    const tp::Isa best = tp::active_isa();
    for (tp::Isa isa : {tp::Isa::Scalar, tp::Isa::AVX2, tp::Isa::AVX512}) {
        if (!tp::isa_supported(isa)) continue;
        SCOPED_TRACE(tp::isa_name(isa));
        tp::set_active_isa(isa);
        check_case("synth-tiny-224-1");
        check_case("synth-flower-112-0");
    }
    tp::set_active_isa(best);
}

INSTANTIATE_TEST_SUITE_P(Cases, PolicyGolden, ::testing::ValuesIn(case_names()),
                         [](const ::testing::TestParamInfo<std::string>& i) {
                             std::string n = i.param;
                             for (char& ch : n) if (!isalnum(static_cast<unsigned char>(ch))) ch = '_';
                             return n;
                         });

TEST(PolicyGoldenSet, CoversTheRequiredCases) {
    auto names = case_names();
    int trained = 0, synth224 = 0, synth112 = 0, flower = 0;
    for (auto& n : names) {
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

}  // namespace
