// Samplers on the real velocity field of the tiny models: the default is FLOWER's Euler loop bit for bit, a fine
// RK4 agrees with the tight BDF reference, NFE counts, one encode serves many samplers, and the sampler reaches
// users through the run CLI and the C API.
#include <cmath>
#include <cstring>
#include <stdexcept>

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include "base/error.h"
#include "formats/npy.h"
#include "runtime/action_head.h"
#include "runtime/model.h"
#include "runtime/policy.h"
#include "tests/test_util.h"
#include "tests/tiny_fixture.h"
#include "thinkproprio.h"

namespace {

using tp_test::make_inputs;

const char* kReference = "cvode-bdf:1e-10:1e-12";

using tp_test::max_abs_diff;  // NaN-aware: a non-finite action fails every bound below

struct TestModel {
    std::string name, path;
};

// The synthetic tiny model and the trained tiny checkpoint (committed under tests/data/trained-tiny).
std::vector<TestModel> test_models() {
    static std::string trained = [] {
        const std::string ckpt = tp_test::source_dir() + "/tests/data/trained-tiny/thinkproprio-tiny-toy.ckpt";
        const std::string out = tp_test::temp_dir("trained-tiny") + "/trained.gguf";
        auto r = tp_test::run(tp_test::cli() + " convert '" + ckpt + "' --out '" + out +
                              "' --type f32 --embed-type f32 --quiet --tokenizer '" + tp_test::source_dir() +
                              "/tests/data/florence2/tokenizer.json'");
        if (r.exit_code != 0) throw std::runtime_error("converting the trained tiny checkpoint failed: " + r.err);
        return out;
    }();
    return {{"synthetic tiny", tp_test::tiny_models().gguf}, {"trained tiny", trained}};
}

TEST(PolicySampler, DefaultIsFlowersEulerLoopBitForBit) {
    auto model = tp::Model::load(tp_test::tiny_models().gguf);
    const tp::ModelConfig& c = model->config();
    tp_test::Inputs in = make_inputs(224, 21);
    tp::PolicyState st(*model, 2);
    tp::PolicyResult def, e4;
    tp::PolicyOptions opt;
    tp::policy_predict(*model, st, in.obs, opt, def);
    opt.sampler = tp::parse_sampler_spec("euler:4");
    tp::policy_predict(*model, st, in.obs, opt, e4);
    EXPECT_EQ(def.actions_preclamp, e4.actions_preclamp);
    EXPECT_EQ(def.sampler, "euler:4");
    EXPECT_EQ(def.sampler_stats.nfe, 4);

    // FLOWER's loop written out here from the stage functions: t = i/4, z <- z - 0.25 v(z, t), float throughout.
    std::vector<float> z = st.noise, v(z.size());
    tp::TimeConditioning tc;
    tp::ActionScratch scratch;
    for (int i = 4; i >= 1; --i) {
        const float t = static_cast<float>(i) / 4.0f;
        tp::time_conditioning(*model, t, tc, &st.pool());
        tp::flow_velocity(*model, st.action_ctx, tc, z.data(), v.data(), scratch, &st.pool());
        for (size_t k = 0; k < z.size(); ++k) z[k] -= 0.25f * v[k];
    }
    EXPECT_EQ(0, std::memcmp(z.data(), def.actions_preclamp.data(), sizeof(float) * z.size()))
        << "max diff " << max_abs_diff(z, def.actions_preclamp);
    EXPECT_EQ(c.num_sampling_steps, 4);
}

// The velocity depends on t through FLOWER's sinusoidal time embedding, whose frequencies reach 1000 rad per unit
// of t (a period of 0.0063): RK4 reaches its asymptotic order only with a few hundred steps or more. Measured
// against cvode-bdf:1e-10:1e-12 (the samplers tool's default reference): trained tiny, rk4:256 5.1e-5,
// rk4:512 5.4e-7, rk4:1024 6.0e-8, rk4:2048 2.8e-9; synthetic tiny (random weights, more sensitive to t),
// rk4:1024 4.8e-6, rk4:2048 1.2e-7. So rk4:2048 is the fixed-step run that agrees to 1e-6 on both.
TEST(PolicySampler, FineRk4AgreesWithTheBdfReferenceOnEveryTinyModel) {
    for (const TestModel& tm : test_models()) {
        auto model = tp::Model::load(tm.path);
        tp_test::Inputs in = make_inputs(model->config().image_size, 22);
        tp::PolicyState st(*model, 1);
        tp::PolicyOptions opt;
        tp::PolicyResult enc, ref, rk4, e4;
        tp::policy_encode(*model, st, in.obs, opt, enc);
        // The default reference costs ~40 k velocity evaluations on the trained model and ~76 k on the random
        // synthetic one; the synthetic model is checked against cvode-bdf:1e-8 (~11 k), which agrees with the
        // tight one to 2.4e-7 there.
        const char* ref_spec = tm.name == "trained tiny" ? kReference : "cvode-bdf:1e-8:1e-10";
        tp::policy_sample(*model, st, tp::parse_sampler_spec(ref_spec), false, ref);
        tp::policy_sample(*model, st, tp::parse_sampler_spec("rk4:2048"), false, rk4);
        tp::policy_sample(*model, st, tp::parse_sampler_spec("euler:4"), false, e4);
        const double d = max_abs_diff(rk4.actions_preclamp, ref.actions_preclamp);
        std::printf("  %s: |rk4:2048 - %s| = %.3g (reference nfe %ld, steps %ld, failed %ld, %ld Jacobians); "
                    "|euler:4 - reference| = %.3g\n",
                    tm.name.c_str(), ref_spec, d, ref.sampler_stats.nfe, ref.sampler_stats.steps,
                    ref.sampler_stats.failed_steps, ref.sampler_stats.jacobian_evals,
                    max_abs_diff(e4.actions_preclamp, ref.actions_preclamp));
        EXPECT_LT(d, 1e-6) << tm.name;
        EXPECT_EQ(rk4.sampler_stats.nfe, 4 * 2048) << tm.name;
        EXPECT_EQ(ref.sampler_stats.nfe, ref.sampler_stats.solver_nfe + ref.sampler_stats.jacobian_evals * 70);
        EXPECT_GT(max_abs_diff(e4.actions_preclamp, ref.actions_preclamp), 100 * d)
            << tm.name << ": euler:4 should be visibly coarser than rk4:2048";
    }
}

TEST(PolicySampler, NfeIsWhatTheMethodImpliesAndOneEncodeServesEverySampler) {
    auto model = tp::Model::load(tp_test::tiny_models().gguf);
    tp_test::Inputs in = make_inputs(224, 23);
    tp::PolicyState st(*model, 1);
    tp::PolicyOptions opt;
    tp::PolicyResult enc;
    tp::policy_encode(*model, st, in.obs, opt, enc);
    const std::vector<float> keys0 = st.action_ctx.keys[0];
    struct Case {
        const char* spec;
        long nfe;
    };
    for (const Case& c : {Case{"euler:1", 1}, Case{"euler:7", 7}, Case{"heun:3", 6}, Case{"midpoint:5", 10},
                          Case{"rk4:2", 8}, Case{"cvode-adams:1e-4", -1}, Case{"arkode-fixed:ZONNEVELD_5_3_4:2", -1}}) {
        tp::PolicyResult sampled, full;
        tp::policy_sample(*model, st, tp::parse_sampler_spec(c.spec), true, sampled);
        if (c.nfe > 0) {
            EXPECT_EQ(sampled.sampler_stats.nfe, c.nfe) << c.spec;
        }
        EXPECT_EQ(static_cast<long>(sampled.velocities.size()), sampled.sampler_stats.nfe) << c.spec;
        EXPECT_EQ(sampled.sampler, tp::sampler_spec_string(tp::parse_sampler_spec(c.spec)));
        // the same as a whole predict with that sampler: the encoded state is not changed by sampling
        opt.sampler = tp::parse_sampler_spec(c.spec);
        tp::PolicyState fresh(*model, 1);
        tp::policy_predict(*model, fresh, in.obs, opt, full);
        EXPECT_EQ(sampled.actions_preclamp, full.actions_preclamp) << c.spec;
        EXPECT_GE(sampled.timings.sampler, 0.0);
    }
    EXPECT_EQ(st.action_ctx.keys[0], keys0) << "sampling must not touch the cross-attention keys";
}

TEST(PolicySampler, RunCliTakesSamplerAndStepsAndReportsNfe) {
    const auto& f = tp_test::tiny_models();
    auto a = tp_test::pattern_image(224, 24), b = tp_test::pattern_image(224, 25);
    auto ppm = [](const std::string& p, const std::vector<uint8_t>& img, int n) {
        std::string s = "P6\n" + std::to_string(n) + " " + std::to_string(n) + "\n255\n";
        s.append(reinterpret_cast<const char*>(img.data()), img.size());
        tp_test::write_file(p, s);
    };
    const std::string dir = tp_test::temp_dir("sampler-cli");
    ppm(dir + "/s.ppm", a, 224);
    ppm(dir + "/g.ppm", b, 224);
    const std::string base = tp_test::cli() + " run '" + f.gguf + "' --static '" + dir + "/s.ppm' --gripper '" + dir +
                             "/g.ppm' --instruction 'stack the blocks' --proprio=0,0,0,0,0,0,0,0,0,0,0,0,0,0,0.5 " +
                             "--seed 5 --json ";
    auto rk = tp_test::run(base + "--sampler rk4:3");
    ASSERT_EQ(rk.exit_code, 0) << rk.err;
    auto j = nlohmann::json::parse(rk.out);
    EXPECT_EQ(j["sampler"], "rk4:3");
    EXPECT_EQ(j["nfe"], 12);
    EXPECT_TRUE(j["timings_ms"].contains("sampler"));
    EXPECT_EQ(j["sampler_stats"]["steps"], 3);
    auto steps = tp_test::run(base + "--steps 6"), euler = tp_test::run(base + "--sampler euler:6");
    ASSERT_EQ(steps.exit_code, 0) << steps.err;
    auto js = nlohmann::json::parse(steps.out), je = nlohmann::json::parse(euler.out);
    EXPECT_EQ(js["sampler"], "euler:6");
    EXPECT_EQ(js["actions_preclamp"], je["actions_preclamp"]) << "--steps N is euler:N";
    auto dflt = nlohmann::json::parse(tp_test::run(base).out);
    EXPECT_EQ(dflt["sampler"], "euler:4");
    EXPECT_EQ(dflt["nfe"], 4);
    // a bad spec is an argument error naming it and what is allowed; never silently the default
    for (const char* bad : {"rk5:4", "euler:0", "cvode-bdf:-1", "euler:abc"}) {
        auto r = tp_test::run(base + "--sampler " + bad);
        EXPECT_EQ(r.exit_code, 2) << bad;
        EXPECT_NE(r.err.find(std::string("'") + bad + "'"), std::string::npos) << r.err;
        EXPECT_NE(r.err.find("allowed"), std::string::npos) << r.err;
        EXPECT_TRUE(r.out.empty()) << r.out;
    }
    auto both = tp_test::run(base + "--sampler rk4:2 --steps 3");
    EXPECT_EQ(both.exit_code, 2);
    EXPECT_NE(both.err.find("excludes"), std::string::npos) << both.err;
}

// bench --sampler: the timed steps run that sampler, and --json reports it with its NFE and the sampler's stage.
TEST(PolicySampler, BenchCliTakesSampler) {
    const std::string base = tp_test::cli() + " bench '" + tp_test::tiny_models().gguf + "' --threads 1 --steps 1 "
                             "--warmup 0 --json ";
    auto r = tp_test::run(base + "--sampler heun:3");
    ASSERT_EQ(r.exit_code, 0) << r.err;
    auto j = nlohmann::json::parse(r.out);
    EXPECT_EQ(j["sampler"], "heun:3");
    EXPECT_EQ(j["nfe"], 6);
    EXPECT_EQ(j["sampler_stats"]["steps"], 3);
    EXPECT_TRUE(j["thinkproprio"][0]["mean_ms"].contains("sampler"));
    auto d = nlohmann::json::parse(tp_test::run(base).out);
    EXPECT_EQ(d["sampler"], "euler:4");
    r = tp_test::run(base + "--sampler rk5:4");
    EXPECT_EQ(r.exit_code, 2);
    EXPECT_NE(r.err.find("'rk5:4'"), std::string::npos) << r.err;
}

TEST(PolicySampler, CApiSamplerFieldAndStats) {
    tp_model* model = nullptr;
    ASSERT_EQ(tp_model_load(tp_test::tiny_models().gguf.c_str(), tp_model_default_params(), &model), TP_OK);
    tp_context_params cp = tp_context_default_params();
    EXPECT_EQ(cp.sampler, nullptr);
    tp_context* ctx = nullptr;
    cp.sampler = "rk5:4";
    EXPECT_EQ(tp_context_new(model, cp, &ctx), TP_ERR_INVALID_ARGUMENT);
    EXPECT_EQ(ctx, nullptr);
    EXPECT_NE(std::string(tp_last_error(nullptr)).find("'rk5:4'"), std::string::npos) << tp_last_error(nullptr);
    cp.sampler = "heun:2";
    cp.n_steps = 3;
    EXPECT_EQ(tp_context_new(model, cp, &ctx), TP_ERR_INVALID_ARGUMENT);
    EXPECT_NE(std::string(tp_last_error(nullptr)).find("not both"), std::string::npos) << tp_last_error(nullptr);
    cp.n_steps = 0;
    std::string spec = "heun:2";
    cp.sampler = spec.c_str();
    ASSERT_EQ(tp_context_new(model, cp, &ctx), TP_OK) << tp_last_error(nullptr);
    spec = "garbage";  // the context keeps its own copy
    tp_sampler_stats stats{};
    EXPECT_EQ(tp_last_sampler_stats(ctx, &stats), TP_ERR_INVALID_ARGUMENT);

    tp_test::Inputs in = make_inputs(224, 26);
    tp_observation o = tp_test::c_observation(in);
    float actions[70];
    ASSERT_EQ(tp_predict(ctx, &o, actions, 70), TP_OK) << tp_last_error(ctx);
    ASSERT_EQ(tp_last_sampler_stats(ctx, &stats), TP_OK);
    EXPECT_STREQ(stats.sampler, "heun:2");
    EXPECT_EQ(stats.nfe, 4);
    EXPECT_EQ(stats.steps, 2);
    EXPECT_EQ(stats.failed_steps, 0);
    EXPECT_GT(stats.wall_ms, 0.0);
    // same actions as the C++ API with that sampler
    auto m = tp::Model::load(tp_test::tiny_models().gguf);
    tp::PolicyState st(*m, 1);
    tp::PolicyOptions opt;
    opt.sampler = tp::parse_sampler_spec("heun:2");
    tp::PolicyResult r;
    tp::policy_predict(*m, st, in.obs, opt, r);
    EXPECT_EQ(0, std::memcmp(actions, r.actions.data(), sizeof(actions)));
    tp_context_free(ctx);

    // n_steps alone is euler:N; a SUNDIALS spec reports the solver's steps
    cp.sampler = nullptr;
    cp.n_steps = 8;
    ASSERT_EQ(tp_context_new(model, cp, &ctx), TP_OK);
    ASSERT_EQ(tp_predict(ctx, &o, actions, 70), TP_OK);
    ASSERT_EQ(tp_last_sampler_stats(ctx, &stats), TP_OK);
    EXPECT_STREQ(stats.sampler, "euler:8");
    EXPECT_EQ(stats.nfe, 8);
    tp_context_free(ctx);
    cp.n_steps = 0;
    cp.sampler = "cvode-adams:1e-5";
    ASSERT_EQ(tp_context_new(model, cp, &ctx), TP_OK);
    ASSERT_EQ(tp_predict(ctx, &o, actions, 70), TP_OK);
    ASSERT_EQ(tp_last_sampler_stats(ctx, &stats), TP_OK);
    EXPECT_STREQ(stats.sampler, "cvode-adams:1e-5:1e-7");
    EXPECT_GT(stats.steps, 0);
    EXPECT_GT(stats.nfe, stats.steps);
    tp_context_free(ctx);
    tp_model_free(model);
}

}  // namespace
