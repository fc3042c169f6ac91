// Runtime behaviour beyond the goldens: determinism, batch = singles, input validation, the run CLI, the C API.
#include <cmath>
#include <cstring>
#include <limits>
#include <string>
#include <thread>
#include <utility>
#include <vector>

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include "base/error.h"
#include "formats/npy.h"
#include "runtime/action_head.h"
#include "runtime/image.h"
#include "runtime/model.h"
#include "runtime/policy.h"
#include "tests/test_util.h"
#include "tests/tiny_fixture.h"
#include "thinkproprio.h"

namespace {

using tp_test::Inputs;
using tp_test::make_inputs;
using tp_test::pattern_image;
const tp_test::TinyModels& fixture() { return tp_test::tiny_models(); }

TEST(Policy, BitwiseDeterministicForOneAndTwoThreads) {
    auto model = tp::Model::load(fixture().gguf);
    Inputs in = make_inputs(224, 1);
    tp::PolicyOptions opt;
    std::vector<std::vector<float>> results;
    for (int threads : {1, 1, 2, 2}) {
        tp::PolicyState st(*model, threads);
        tp::PolicyResult r;
        tp::policy_predict(*model, st, in.obs, opt, r);
        tp::policy_predict(*model, st, in.obs, opt, r);  // a reused state gives the same result too
        results.push_back(r.actions_preclamp);
    }
    EXPECT_EQ(results[0], results[1]) << "1 thread, two runs";
    EXPECT_EQ(results[2], results[3]) << "2 threads, two runs";
    // Kernels split work so that no element's arithmetic depends on the split: 1 and 2 threads agree as well.
    EXPECT_EQ(results[0], results[2]) << "1 vs 2 threads";
    const double maxabs = tp_test::max_abs(results[0]);  // NaN if any action is not finite
    EXPECT_GT(maxabs, 0.0);
    EXPECT_LE(maxabs, 10.0);
}

TEST(Policy, BatchEqualsSingleCalls) {
    auto model = tp::Model::load(fixture().gguf);
    std::vector<Inputs> ins;
    ins.push_back(make_inputs(224, 2));
    ins.push_back(make_inputs(224, 3, "open the drawer"));
    ins.push_back(make_inputs(224, 4, ""));
    std::vector<tp::Observation> obs;
    for (auto& i : ins) obs.push_back(i.obs);
    tp::PolicyOptions opt;
    tp::PolicyState st(*model, 2);
    std::vector<tp::PolicyResult> batch;
    tp::policy_predict_batch(*model, st, obs, opt, batch);
    ASSERT_EQ(batch.size(), 3u);
    for (size_t i = 0; i < obs.size(); ++i) {
        tp::PolicyState single_state(*model, 2);
        tp::PolicyResult single;
        tp::policy_predict(*model, single_state, obs[i], opt, single);
        EXPECT_EQ(batch[i].actions_preclamp, single.actions_preclamp) << "observation " << i;
        EXPECT_EQ(batch[i].kept, single.kept) << "observation " << i;
    }
    EXPECT_NE(batch[0].actions_preclamp, batch[1].actions_preclamp);
}

TEST(Policy, OneModelServesContextsOnSeveralThreads) {
    auto model = tp::Model::load(fixture().gguf);
    Inputs a = make_inputs(224, 12), b = make_inputs(224, 13, "open the drawer");
    tp::PolicyOptions opt;
    tp::PolicyResult serial_a, serial_b;
    {
        tp::PolicyState st(*model, 1);
        tp::policy_predict(*model, st, a.obs, opt, serial_a);
        tp::policy_predict(*model, st, b.obs, opt, serial_b);
    }
    tp::PolicyResult par_a, par_b;
    std::thread ta([&] {
        tp::PolicyState st(*model, 1);
        for (int i = 0; i < 3; ++i) tp::policy_predict(*model, st, a.obs, opt, par_a);
    });
    std::thread tb([&] {
        tp::PolicyState st(*model, 1);
        for (int i = 0; i < 3; ++i) tp::policy_predict(*model, st, b.obs, opt, par_b);
    });
    ta.join();
    tb.join();
    EXPECT_EQ(par_a.actions_preclamp, serial_a.actions_preclamp);
    EXPECT_EQ(par_b.actions_preclamp, serial_b.actions_preclamp);
}

TEST(Policy, PrecomputedTimeTablesEqualRuntimeComputation) {
    auto model = tp::Model::load(fixture().gguf);
    ASSERT_EQ(model->action.t_grid.size(), 4u);
    tp::ThreadPool pool(2);
    std::vector<float> freq(model->config().dit_dim);
    tp::frequency_condition(*model, freq.data(), &pool);
    EXPECT_EQ(0, std::memcmp(freq.data(), model->action.pre_freq_cond.f32(), sizeof(float) * freq.size()));
    for (float t : model->action.t_grid) {
        tp::TimeConditioning table, computed;
        tp::time_conditioning(*model, t, table, &pool);
        tp::compute_time_conditioning(*model, t, freq.data(), computed, &pool);
        EXPECT_EQ(table.cond, computed.cond) << "t = " << t;
        EXPECT_EQ(table.mods, computed.mods) << "t = " << t;
    }
    // off-grid t is computed, and differs from its neighbours
    tp::TimeConditioning off, on;
    tp::time_conditioning(*model, 0.6f, off, &pool);
    tp::time_conditioning(*model, 0.5f, on, &pool);
    EXPECT_NE(off.cond, on.cond);
}

TEST(Policy, FlowerModeUsesAllVisualTokens) {
    auto model = tp::Model::load(fixture().flower_gguf);
    ASSERT_FALSE(model->has_selector());
    Inputs in = make_inputs(112, 5);
    in.obs.proprio.clear();  // FLOWER has no proprio tokens
    tp::PolicyOptions opt;
    opt.image_size = 112;
    tp::PolicyState st(*model, 1);
    tp::PolicyResult r;
    tp::policy_predict(*model, st, in.obs, opt, r);
    EXPECT_EQ(r.n_visual_tokens, 34);
    EXPECT_EQ(r.kept.size(), 34u);
    EXPECT_EQ(r.n_encoder_tokens, 34 + 1 + static_cast<int>(r.token_ids.size()));
    EXPECT_TRUE(r.proprio_ids.empty());
}

TEST(Policy, RejectsBadInputsWithClearMessages) {
    auto model = tp::Model::load(fixture().gguf);
    tp::PolicyOptions opt;
    tp::PolicyState st(*model, 1);
    tp::PolicyResult r;
    auto expect_error = [&](tp::Observation o, const std::string& needle) {
        try {
            tp::policy_predict(*model, st, o, opt, r);
            ADD_FAILURE() << "accepted; expected an error containing '" << needle << "'";
        } catch (const tp::Error& e) {
            EXPECT_NE(std::string(e.what()).find(needle), std::string::npos) << e.what();
        }
    };
    Inputs in = make_inputs(224, 6);
    tp::Observation o = in.obs;
    o.proprio.pop_back();
    expect_error(o, "expected 15 values, got 14");
    o = in.obs;
    o.proprio[7] = std::numeric_limits<double>::quiet_NaN();
    expect_error(o, "index 7");
    o = in.obs;
    o.proprio[2] = -std::numeric_limits<double>::infinity();
    expect_error(o, "index 2");
    o = in.obs;
    o.static_width = 200;  // 200 x 224: not square
    expect_error(o, "static image");
    // an empty instruction is allowed; a square image of another size is resized
    Inputs small = make_inputs(100, 7, "");
    EXPECT_NO_THROW(tp::policy_predict(*model, st, small.obs, opt, r));
    EXPECT_EQ(r.n_visual_tokens, 100);
}

TEST(RunCli, JsonOutputHasTheDocumentedFields) {
    const auto& f = fixture();
    auto a = pattern_image(224, 8), b = pattern_image(224, 9);
    // write PNGs through OpenCV's encoder via the npy -> png path is not available; use the PPM-free route:
    const std::string sp = f.dir + "/s.png", gp = f.dir + "/g.png";
    tp_test::write_file(f.dir + "/noise.txt", "");
    {
        // write images as binary PPM, which OpenCV decodes
        auto ppm = [](const std::string& p, const std::vector<uint8_t>& img, int n) {
            std::string s = "P6\n" + std::to_string(n) + " " + std::to_string(n) + "\n255\n";
            s.append(reinterpret_cast<const char*>(img.data()), img.size());
            tp_test::write_file(p, s);
        };
        ppm(sp, a, 224);
        ppm(gp, b, 224);
    }
    std::vector<float> noise(70);
    for (int i = 0; i < 70; ++i) noise[i] = 0.01f * i - 0.3f;
    tp::write_npy_f32(f.dir + "/noise.npy", {10, 7}, noise.data());
    const std::string base = tp_test::cli() + " run '" + f.gguf + "' --static '" + sp + "' --gripper '" + gp +
                             "' --instruction 'lift the blue block' ";
    auto r = tp_test::run(base + "--proprio -0.5,0.1,0,0,0,0,0,0,0,0,0,0,0,0,2 --noise '" + f.dir + "/noise.npy' --json --dump '" + f.dir + "/dump'");
    ASSERT_EQ(r.exit_code, 0) << r.err;
    auto j = nlohmann::json::parse(r.out);
    for (const char* k : {"actions", "actions_preclamp", "kept", "token_ids", "proprio_ids", "n_encoder_tokens", "timings_ms"})
        EXPECT_TRUE(j.contains(k)) << k;
    EXPECT_EQ(j["actions"].size(), 10u);
    EXPECT_EQ(j["actions"][0].size(), 7u);
    for (const char* k : {"lang", "prop", "union"}) EXPECT_TRUE(j["kept"].contains(k)) << k;
    for (const char* k : {"preprocess", "vision", "selector", "encoder", "action", "total"})
        EXPECT_TRUE(j["timings_ms"].contains(k)) << k;
    EXPECT_EQ(j["proprio_ids"].size(), 15u);
    for (const char* n : {"visual_tokens", "encoder_output", "velocity_step3", "selector_lang_argmax", "actions"})
        EXPECT_TRUE(tp_test::file_exists(f.dir + "/dump/" + std::string(n) + ".npy")) << n;
    // --proprio=... spelling and --seed give the same ids; a different seed gives different actions
    auto r1 = tp_test::run(base + "--proprio=-0.5,0.1,0,0,0,0,0,0,0,0,0,0,0,0,2 --seed 3 --json");
    auto r2 = tp_test::run(base + "--proprio=-0.5,0.1,0,0,0,0,0,0,0,0,0,0,0,0,2 --seed 4 --json");
    ASSERT_EQ(r1.exit_code, 0) << r1.err;
    auto j1 = nlohmann::json::parse(r1.out), j2 = nlohmann::json::parse(r2.out);
    EXPECT_EQ(j1["proprio_ids"], j["proprio_ids"]);
    EXPECT_NE(j1["actions_preclamp"], j2["actions_preclamp"]);
    // errors: wrong proprio length -> exit 1 naming it; unparsable -> exit 2; NaN -> exit 1 naming the index
    auto e1 = tp_test::run(base + "--proprio 1,2,3 --seed 1");
    EXPECT_EQ(e1.exit_code, 1);
    EXPECT_NE(e1.err.find("expected 15 values, got 3"), std::string::npos) << e1.err;
    auto e2 = tp_test::run(base + "--proprio 1,abc,3 --seed 1");
    EXPECT_EQ(e2.exit_code, 2);
    EXPECT_NE(e2.err.find("index 1"), std::string::npos) << e2.err;
    auto e3 = tp_test::run(base + "--proprio 0,0,0,0,nan,0,0,0,0,0,0,0,0,0,0 --seed 1");
    EXPECT_EQ(e3.exit_code, 1);
    EXPECT_NE(e3.err.find("index 4"), std::string::npos) << e3.err;
    auto e4 = tp_test::run(tp_test::cli() + " run --bogus");
    EXPECT_EQ(e4.exit_code, 2);
    auto table = tp_test::run(base + "--proprio=-0.5,0.1,0,0,0,0,0,0,0,0,0,0,0,0,2 --seed 3");
    EXPECT_EQ(table.exit_code, 0);
    EXPECT_NE(table.out.find("kept visual tokens:"), std::string::npos) << table.out;
}

TEST(BenchCli, ReportsStagesPerThreadCount) {
    auto r = tp_test::run(tp_test::cli() + " bench '" + fixture().gguf + "' --threads 1,2 --steps 2 --warmup 0 --json");
    ASSERT_EQ(r.exit_code, 0) << r.err;
    auto j = nlohmann::json::parse(r.out);
    ASSERT_EQ(j["thinkproprio"].size(), 2u);
    EXPECT_EQ(j["thinkproprio"][1]["threads"], 2);
    for (const char* s : {"preprocess", "vision", "selector", "encoder", "action", "total"}) {
        EXPECT_GT(j["thinkproprio"][0]["mean_ms"][s].get<double>(), 0.0) << s;
        EXPECT_LE(j["thinkproprio"][0]["min_ms"][s].get<double>(), j["thinkproprio"][0]["mean_ms"][s].get<double>());
    }
    EXPECT_NE(j["machine"]["cpu_flags"].get<std::string>().find("sse4.2"), std::string::npos);
    auto bad = tp_test::run(tp_test::cli() + " bench '" + fixture().gguf + "' --threads 0");
    EXPECT_EQ(bad.exit_code, 2);
    EXPECT_NE(bad.err.find("--threads"), std::string::npos) << bad.err;
}

TEST(BenchCli, BenchSelectorTimesTheStageAlone) {
    auto r = tp_test::run(tp_test::cli() + " bench-selector '" + fixture().gguf + "' --threads 2 --repeat 5 --warmup 1");
    ASSERT_EQ(r.exit_code, 0) << r.err;
    for (const char* s : {"visual tokens", "fallback rows", "selector_select", "selector_votes", "5 repetitions"})
        EXPECT_NE(r.out.find(s), std::string::npos) << s << "\n" << r.out;
    auto flower = tp_test::run(tp_test::cli() + " bench-selector '" + fixture().flower_gguf + "'");
    EXPECT_EQ(flower.exit_code, 2);
    EXPECT_NE(flower.err.find("FLOWER-mode"), std::string::npos) << flower.err;
    auto bad = tp_test::run(tp_test::cli() + " bench-selector '" + fixture().gguf + "' --repeat 0");
    EXPECT_EQ(bad.exit_code, 2);
    EXPECT_NE(bad.err.find("--repeat"), std::string::npos) << bad.err;
}

TEST(BenchCli, BenchActionTimesTheActionHeadAlone) {
    auto r = tp_test::run(tp_test::cli() + " bench-action '" + fixture().gguf + "' --threads 2 --repeat 3 --warmup 1");
    ASSERT_EQ(r.exit_code, 0) << r.err;
    for (const char* s : {"context tokens", "velocity evaluations", "MB per velocity evaluation", "action_context",
                          "sampler (all velocity evaluations)", "3 repetitions"})
        EXPECT_NE(r.out.find(s), std::string::npos) << s << "\n" << r.out;
    EXPECT_EQ(r.out.find("read peak"), std::string::npos) << "the read peak is measured only with --peak";
    auto flower = tp_test::run(tp_test::cli() + " bench-action '" + fixture().flower_gguf + "' --repeat 2 --warmup 0");
    EXPECT_EQ(flower.exit_code, 0) << flower.err;
    auto bad = tp_test::run(tp_test::cli() + " bench-action '" + fixture().gguf + "' --threads 0");
    EXPECT_EQ(bad.exit_code, 2);
    EXPECT_NE(bad.err.find("--threads"), std::string::npos) << bad.err;
}

TEST(BenchCli, BenchMatmulTimesOneShape) {
    for (const char* type : {"f32", "f16", "bf16", "q8_0", "q4_0"}) {
        auto r = tp_test::run(tp_test::cli() + " bench-matmul --type " + type +
                              " --m 3 --n 40 --k 64 --threads 2 --repeat 5 --working-set-mib 1");
        ASSERT_EQ(r.exit_code, 0) << type << ": " << r.err;
        for (const char* s : {"M=3 N=40 K=64", "copies cycled (cold)", "GB/s of weights", "over 5 products"})
            EXPECT_NE(r.out.find(s), std::string::npos) << type << ": " << s << "\n" << r.out;
    }
    auto hot = tp_test::run(tp_test::cli() + " bench-matmul --hot --repeat 3 --m 1 --n 16 --k 32");
    EXPECT_EQ(hot.exit_code, 0) << hot.err;
    EXPECT_NE(hot.out.find("one matrix (hot)"), std::string::npos) << hot.out;
    auto bad_type = tp_test::run(tp_test::cli() + " bench-matmul --type q5_1");
    EXPECT_EQ(bad_type.exit_code, 2);
    EXPECT_NE(bad_type.err.find("--type q5_1"), std::string::npos) << bad_type.err;
    auto bad_k = tp_test::run(tp_test::cli() + " bench-matmul --type q8_0 --k 48");
    EXPECT_EQ(bad_k.exit_code, 2);
    EXPECT_NE(bad_k.err.find("--k 48"), std::string::npos) << bad_k.err;
}

TEST(BenchCli, ComparesWithThePyTorchReferenceInTheSameRun) {
    if (!tp_test::python_has("torch"))  // install-deps.sh installs python3-torch: under CI its absence fails
        TP_SKIP_TEST("bench --reference (PyTorch timing and action comparison)",
                     "/usr/bin/python3 cannot import torch (Debian package python3-torch)");
    auto r = tp_test::run(tp_test::cli() + " bench '" + fixture().gguf + "' --threads 1 --steps 1 --warmup 0 --json" +
                          " --reference '" + fixture().dir + "/tiny.safetensors'");
    ASSERT_EQ(r.exit_code, 0) << r.err;
    auto j = nlohmann::json::parse(r.out);
    ASSERT_TRUE(j.contains("reference"));
    EXPECT_GT(j["reference"]["results"][0]["mean_ms"]["total"].get<double>(), 0.0);
    // same inputs and noise, f32 model: the two implementations agree
    const auto& ra = j["reference"]["actions"];
    ASSERT_EQ(ra.size(), 10u);
    std::vector<double> ref, ours;
    for (size_t t = 0; t < ra.size(); ++t)
        for (size_t k = 0; k < ra[t].size(); ++k) {
            ref.push_back(ra[t][k].is_number() ? ra[t][k].get<double>() : NAN);  // JSON has no NaN: null
            ours.push_back(j["actions"][t * 7 + k].is_number() ? j["actions"][t * 7 + k].get<double>() : NAN);
        }
    const double d = tp_test::max_abs_diff(ours, ref);
    EXPECT_TRUE(tp_test::within(d, 1e-4)) << d;
}

TEST(RunCli, BadFilesGiveOneLineErrorsNamingThem) {
    const auto& f = fixture();
    tp_test::write_file(f.dir + "/not-an-image.png", "this is not a PNG");
    tp_test::write_file(f.dir + "/not-a-model.gguf", "GGUF but not really");
    const std::string args = " --instruction x --proprio 0,0,0,0,0,0,0,0,0,0,0,0,0,0,0 --seed 1";
    auto r = tp_test::run(tp_test::cli() + " run '" + f.dir + "/not-a-model.gguf' --static '" + f.dir +
                          "/not-an-image.png' --gripper '" + f.dir + "/not-an-image.png'" + args);
    EXPECT_EQ(r.exit_code, 1);
    EXPECT_NE(r.err.find("not-a-model.gguf"), std::string::npos) << r.err;
    r = tp_test::run(tp_test::cli() + " run '" + f.gguf + "' --static '" + f.dir + "/not-an-image.png' --gripper '" +
                     f.dir + "/not-an-image.png'" + args);
    EXPECT_EQ(r.exit_code, 1);
    EXPECT_NE(r.err.find("not-an-image.png"), std::string::npos) << r.err;
    r = tp_test::run(tp_test::cli() + " run '" + f.gguf + "' --static /nonexistent.png --gripper /nonexistent.png" + args);
    EXPECT_EQ(r.exit_code, 2);
    EXPECT_NE(r.err.find("/nonexistent.png"), std::string::npos) << r.err;
}

// The FLOWER prompt rule (spec section 2) holds through every entry point, not only in build_prompt: the C++ API and
// the CLI produce the Python reference's ids (tests/data/prompt_golden.json) for multi-line, padded instructions, and
// the C API gives bitwise the actions of the plain instruction for a padded multi-line spelling of it.
TEST(Prompt, MultiLineInstructionsReachTheModelAsFlowerBuildsThem) {
    const nlohmann::json g = nlohmann::json::parse(tp_test::read_file(tp_test::source_dir() + "/tests/data/prompt_golden.json"));
    auto golden_case = [&](const std::string& name) {
        for (const auto& c : g["cases"]) if (c["name"] == name) return c;
        throw std::runtime_error("prompt_golden.json has no case " + name);
    };
    auto model = tp::Model::load(fixture().gguf);
    EXPECT_EQ(model->prompt_template(), g["prompt_template"].get<std::string>());
    tp::PolicyState st(*model, 1);
    for (const char* name : {"newline", "blank_lines_crlf", "mixed", "whitespace_only", "long_multiline_truncated"}) {
        const auto c = golden_case(name);
        Inputs in = make_inputs(112, 14, c["instruction"].get<std::string>());
        tp::PolicyOptions opt;
        opt.image_size = 112;
        tp::PolicyResult r;
        tp::policy_predict(*model, st, in.obs, opt, r);
        EXPECT_EQ(r.token_ids, c["ids"].get<std::vector<int32_t>>()) << name;
    }
    // CLI: the instruction is passed byte for byte (single quotes keep newlines, tabs and UTF-8 in sh).
    {
        const auto c = golden_case("mixed");
        const auto& f = fixture();
        auto img = pattern_image(112, 3);
        std::string ppm = "P6\n112 112\n255\n";
        ppm.append(reinterpret_cast<const char*>(img.data()), img.size());
        tp_test::write_file(f.dir + "/p.ppm", ppm);
        const std::string ins = c["instruction"];
        ASSERT_EQ(ins.find('\''), std::string::npos);
        auto r = tp_test::run(tp_test::cli() + " run '" + f.gguf + "' --static '" + f.dir + "/p.ppm' --gripper '" + f.dir +
                              "/p.ppm' --instruction '" + ins + "' --proprio 0,0,0,0,0,0,0,0,0,0,0,0,0,0,0 --seed 1 --json");
        ASSERT_EQ(r.exit_code, 0) << r.err;
        EXPECT_EQ(nlohmann::json::parse(r.out)["token_ids"].get<std::vector<int32_t>>(), c["ids"].get<std::vector<int32_t>>());
    }
    // C API: a padded, multi-line spelling of an instruction acts exactly like the plain one.
    tp_model* cm = nullptr;
    ASSERT_EQ(tp_model_load(fixture().gguf.c_str(), tp_model_default_params(), &cm), TP_OK);
    tp_context_params cp = tp_context_default_params();
    cp.image_size = 112;
    tp_context* ctx = nullptr;
    ASSERT_EQ(tp_context_new(cm, cp, &ctx), TP_OK);
    Inputs in = make_inputs(112, 15);
    auto predict = [&](const std::string& instruction) {
        tp_observation o{};
        o.static_view = {in.a.data(), 112, 112, 3, 0};
        o.gripper_view = {in.b.data(), 112, 112, 3, 0};
        o.instruction = instruction.c_str();
        o.proprio = in.obs.proprio.data();
        o.n_proprio = 15;
        o.seed = 5;
        std::vector<float> a(70);
        EXPECT_EQ(tp_predict(ctx, &o, a.data(), 70), TP_OK) << tp_last_error(ctx);
        return a;
    };
    const std::vector<float> plain = predict("push the red block to the left");
    EXPECT_EQ(predict("push the red block\r\n\t to the left \xC2\xA0\n"), plain);
    EXPECT_EQ(predict("push the red block\xE3\x80\x80\nto the left\xC2\x85"), plain);
    EXPECT_NE(predict("push the red block\tto the left"), plain);  // a tab inside a line is kept: another prompt
    tp_context_free(ctx);
    tp_model_free(cm);
}

// The log callback's contract (include/thinkproprio.h): one level-2 message per failing call, the text
// tp_last_error() returns; nothing for a call that succeeds.
TEST(CApi, LogCallbackGetsEachFailureAtLevelTwo) {
    static std::vector<std::pair<int, std::string>> logged;
    logged.clear();
    tp_set_log_callback([](int level, const char* msg, void*) { logged.emplace_back(level, msg); }, nullptr);
    tp_model* model = nullptr;
    EXPECT_EQ(tp_model_load("/nonexistent/model.gguf", tp_model_default_params(), &model), TP_ERR_FILE_NOT_FOUND);
    ASSERT_EQ(logged.size(), 1u);
    EXPECT_EQ(logged[0].first, 2);
    EXPECT_EQ(logged[0].second, std::string(tp_last_error(nullptr)));
    logged.clear();
    ASSERT_EQ(tp_model_load(fixture().gguf.c_str(), tp_model_default_params(), &model), TP_OK);
    EXPECT_TRUE(logged.empty()) << logged.front().second;
    tp_model_free(model);
    tp_set_log_callback(nullptr, nullptr);
}

TEST(CApi, PredictsAndReportsErrors) {
    tp_model* model = nullptr;
    ASSERT_EQ(tp_model_load("/nonexistent/model.gguf", tp_model_default_params(), &model), TP_ERR_FILE_NOT_FOUND);
    EXPECT_NE(std::string(tp_last_error(nullptr)).find("/nonexistent/model.gguf"), std::string::npos);
    ASSERT_EQ(tp_model_load(fixture().gguf.c_str(), tp_model_default_params(), &model), TP_OK);
    EXPECT_EQ(tp_model_action_window(model), 10);
    EXPECT_EQ(tp_model_action_dim(model), 7);
    EXPECT_EQ(tp_model_proprio_dim(model), 15);
    tp_context_params cp = tp_context_default_params();
    cp.n_threads = 0;
    tp_context* ctx = nullptr;
    EXPECT_EQ(tp_context_new(model, cp, &ctx), TP_ERR_INVALID_ARGUMENT);
    cp.n_threads = 2;
    ASSERT_EQ(tp_context_new(model, cp, &ctx), TP_OK);
    Inputs in = make_inputs(224, 10);
    tp_observation o = tp_test::c_observation(in);
    float actions[70];
    EXPECT_EQ(tp_predict(ctx, &o, actions, 69), TP_ERR_INVALID_ARGUMENT);
    ASSERT_EQ(tp_predict(ctx, &o, actions, 70), TP_OK) << tp_last_error(ctx);
    // same as the C++ API
    auto m = tp::Model::load(fixture().gguf);
    tp::PolicyState st(*m, 2);
    tp::PolicyResult r;
    tp::policy_predict(*m, st, in.obs, tp::PolicyOptions(), r);
    EXPECT_EQ(0, std::memcmp(actions, r.actions.data(), sizeof(actions)));
    int kept[100], n_kept = 0;
    EXPECT_EQ(tp_last_kept_tokens(ctx, kept, 100, &n_kept), TP_OK);
    EXPECT_EQ(n_kept, static_cast<int>(r.kept.size()));
    // bad inputs
    o.static_view.channels = 4;
    EXPECT_EQ(tp_predict(ctx, &o, actions, 70), TP_ERR_INPUT);
    EXPECT_NE(std::string(tp_last_error(ctx)).find("channels"), std::string::npos);
    o.static_view.channels = 3;
    double bad[15];
    std::copy(in.obs.proprio.begin(), in.obs.proprio.end(), bad);
    bad[9] = std::numeric_limits<double>::infinity();
    o.proprio = bad;
    EXPECT_EQ(tp_predict(ctx, &o, actions, 70), TP_ERR_INPUT);
    EXPECT_NE(std::string(tp_last_error(ctx)).find("index 9"), std::string::npos) << tp_last_error(ctx);
    o.proprio = in.obs.proprio.data();
    o.n_proprio = 14;
    EXPECT_EQ(tp_predict(ctx, &o, actions, 70), TP_ERR_INPUT);
    tp_context_free(ctx);
    tp_model_free(model);
}

// tp_predict_batch with n = 3 (different images, instructions, states and seeds, one with given noise) gives exactly
// the three single tp_predict results; a bad observation in the batch is reported with its index.
TEST(CApi, PredictBatchOfThreeEqualsThreeSingleCalls) {
    tp_model* model = nullptr;
    ASSERT_EQ(tp_model_load(fixture().gguf.c_str(), tp_model_default_params(), &model), TP_OK);
    tp_context_params cp = tp_context_default_params();
    cp.n_threads = 2;
    tp_context* ctx = nullptr;
    ASSERT_EQ(tp_context_new(model, cp, &ctx), TP_OK);
    std::vector<Inputs> ins;
    ins.push_back(make_inputs(224, 21));
    ins.push_back(make_inputs(224, 22, "open the drawer"));
    ins.push_back(make_inputs(224, 23, ""));
    std::vector<float> noise(70);
    for (int i = 0; i < 70; ++i) noise[i] = 0.02f * i - 0.7f;
    std::vector<tp_observation> obs(3);
    for (int i = 0; i < 3; ++i) {
        tp_observation& o = obs[i];
        o.static_view = {ins[i].a.data(), 224, 224, 3, 0};
        o.gripper_view = {ins[i].b.data(), 224, 224, 3, 0};
        o.instruction = ins[i].obs.instruction.c_str();
        o.proprio = ins[i].obs.proprio.data();
        o.n_proprio = 15;
        o.seed = ins[i].obs.seed;
    }
    obs[1].noise = noise.data();
    std::vector<float> batch(3 * 70, NAN);
    EXPECT_EQ(tp_predict_batch(ctx, obs.data(), 3, batch.data(), 3 * 70 - 1), TP_ERR_INVALID_ARGUMENT);
    ASSERT_EQ(tp_predict_batch(ctx, obs.data(), 3, batch.data(), 3 * 70), TP_OK) << tp_last_error(ctx);
    int kept_batch[100], n_kept_batch = 0;
    ASSERT_EQ(tp_last_kept_tokens(ctx, kept_batch, 100, &n_kept_batch), TP_OK);
    for (int i = 0; i < 3; ++i) {
        std::vector<float> single(70, NAN);
        ASSERT_EQ(tp_predict(ctx, &obs[i], single.data(), 70), TP_OK) << tp_last_error(ctx);
        EXPECT_EQ(0, std::memcmp(single.data(), &batch[i * 70], 70 * sizeof(float))) << "observation " << i;
        EXPECT_TRUE(tp_test::within(tp_test::max_abs(single), 1.0)) << "clamped, finite actions";
    }
    int kept_last[100], n_kept_last = 0;  // after the loop: the single call on observation 2, the batch's last
    ASSERT_EQ(tp_last_kept_tokens(ctx, kept_last, 100, &n_kept_last), TP_OK);
    EXPECT_EQ(n_kept_batch, n_kept_last);
    EXPECT_EQ(0, std::memcmp(kept_batch, kept_last, sizeof(int) * std::min(n_kept_last, 100)));
    EXPECT_NE(0, std::memcmp(&batch[0], &batch[70], 70 * sizeof(float)));
    std::vector<double> bad(ins[2].obs.proprio);
    bad[3] = NAN;
    obs[2].proprio = bad.data();
    EXPECT_EQ(tp_predict_batch(ctx, obs.data(), 3, batch.data(), 3 * 70), TP_ERR_INPUT);
    EXPECT_NE(std::string(tp_last_error(ctx)).find("index 3"), std::string::npos) << tp_last_error(ctx);
    EXPECT_NE(std::string(tp_last_error(ctx)).find("observation 2"), std::string::npos) << tp_last_error(ctx);
    tp_context_free(ctx);
    tp_model_free(model);
}

}  // namespace
