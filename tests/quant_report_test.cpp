// quant-report (analysis/quant_report.h, tools/quant_report.cpp) on the trained tiny checkpoint and the shipped
// episodes: identical models report zero everywhere; a model with one selector norm perturbed reports the flipped
// instruction-branch votes, and no deviation upstream of the selector; the output formats and argument errors.
// The deviation helpers shared with `samplers` (analysis/deviation.h), including NaN.
#include <cmath>
#include <cstring>
#include <fstream>
#include <limits>

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include "analysis/deviation.h"
#include "formats/gguf.h"
#include "tests/test_util.h"

namespace {

std::string test_data(const std::string& rel) { return tp_test::source_dir() + "/tests/data/" + rel; }

struct Fixture {
    std::string dir, f32, perturbed;
};

// The trained tiny checkpoint at f32, and a copy whose s.lang.guide_norm.weight has every other sign flipped (the
// instruction branch's guide rows change, nothing before the selector does).
const Fixture& fixture() {
    static Fixture f = [] {
        Fixture x;
        x.dir = tp_test::temp_dir("quant_report");
        x.f32 = x.dir + "/tt-f32.gguf";
        auto r = tp_test::run(tp_test::cli() + " convert '" + test_data("trained-tiny/thinkproprio-tiny-toy.ckpt") +
                              "' --out '" + x.f32 + "' --type f32 --embed-type f32 --quiet --tokenizer '" +
                              test_data("florence2/tokenizer.json") + "'");
        if (r.exit_code != 0) throw std::runtime_error("convert failed: " + r.err);
        std::string bytes = tp_test::read_file(x.f32);
        {
            tp::GGUFReader g(x.f32);
            const tp::GGUFTensorInfo& t = g.tensor("s.lang.guide_norm.weight");
            const size_t at = g.data_offset() + t.offset;
            for (int64_t i = 0; i < t.n_elements(); i += 2) {
                float v;
                std::memcpy(&v, &bytes[at + 4 * i], 4);
                v = -v;
                std::memcpy(&bytes[at + 4 * i], &v, 4);
            }
        }
        x.perturbed = x.dir + "/tt-perturbed.gguf";
        tp_test::write_file(x.perturbed, bytes);
        return x;
    }();
    return f;
}

nlohmann::json report(const std::string& base, const std::string& cand, const std::string& episodes,
                      tp_test::RunResult* out = nullptr) {
    std::string cmd = tp_test::cli() + " quant-report '" + base + "' '" + cand + "' --json";
    std::stringstream ss(episodes);
    for (std::string e; ss >> e;) cmd += " --episode '" + test_data("episodes/" + e) + "'";
    auto r = tp_test::run(cmd);
    if (out) *out = r;
    EXPECT_EQ(r.exit_code, 0) << r.err;
    return nlohmann::json::parse(r.out);
}

TEST(QuantReport, IdenticalModelsReportZeroEverywhere) {
    tp_test::RunResult run;
    const auto j = report(fixture().f32, fixture().f32, "toy-5003 toy-5001", &run);
    EXPECT_EQ(j["n_steps"], 28 + 34);
    EXPECT_EQ(j["episodes"].size(), 2u);
    for (const char* set : {"lang", "prop", "union"}) {
        EXPECT_EQ(j["kept"][set]["steps_differ"], 0) << set;
        EXPECT_EQ(j["kept"][set]["mean_symmetric_difference"], 0.0) << set;
    }
    EXPECT_EQ(j["votes_changed"]["lang"], 0);
    EXPECT_EQ(j["votes_changed"]["prop"], 0);
    EXPECT_GT(j["votes_changed"]["lang_rows"].get<int>(), 0);
    for (const char* k : {"max_abs_preclamp", "mean_abs_preclamp", "max_abs_clamped", "mean_abs_clamped"})
        EXPECT_EQ(j["actions"][k], 0.0) << k;
    EXPECT_EQ(j["actions"]["steps_differ"], 0);
    for (const char* st : {"davit", "visual_tokens", "encoder_input", "encoder_output", "velocity"}) {
        EXPECT_EQ(j["stages"][st]["steps"], 62) << st;
        EXPECT_EQ(j["stages"][st]["max_abs"], 0.0) << st;
        EXPECT_EQ(j["stages"][st]["max_rel_rms"], 0.0) << st;
    }
    ASSERT_EQ(j["steps"].size(), 62u);
    EXPECT_EQ(j["steps"][0]["episode"], "toy-5003");
    EXPECT_EQ(j["steps"][28]["episode"], "toy-5001");
    EXPECT_EQ(j["steps"][28]["step"], 0);
    // progress on stderr (not a terminal here: a line per 10 %), nothing else
    EXPECT_NE(run.err.find("quant-report ["), std::string::npos) << run.err;
}

TEST(QuantReport, OnePerturbedSelectorNormShowsTheFlipsAndWhereTheyEnter) {
    const auto j = report(fixture().f32, fixture().perturbed, "toy-5003");
    const int n = j["n_steps"];
    EXPECT_EQ(n, 28);
    EXPECT_GT(j["kept"]["lang"]["steps_differ"].get<int>(), 0);
    EXPECT_GT(j["kept"]["union"]["steps_differ"].get<int>(), 0);
    EXPECT_GT(j["kept"]["lang"]["mean_symmetric_difference"].get<double>(), 0.0);
    EXPECT_GT(j["votes_changed"]["lang"].get<int>(), 0);
    // the proprio branch and everything before the selector are untouched
    EXPECT_EQ(j["kept"]["prop"]["steps_differ"], 0);
    EXPECT_EQ(j["votes_changed"]["prop"], 0);
    EXPECT_EQ(j["stages"]["davit"]["max_abs"], 0.0);
    EXPECT_EQ(j["stages"]["visual_tokens"]["max_abs"], 0.0);
    EXPECT_EQ(j["stages"]["davit"]["steps"], n);
    // the encoder is compared only where the kept sets agree
    const int same = n - j["kept"]["union"]["steps_differ"].get<int>();
    EXPECT_EQ(j["stages"]["encoder_input"]["steps"], same);
    EXPECT_GT(j["actions"]["max_abs_preclamp"].get<double>(), 0.0);
    EXPECT_GT(j["stages"]["velocity"]["max_abs"].get<double>(), 0.0);
    // per-step rows agree with the totals
    int lang = 0, unions = 0, chunks = 0;
    for (const auto& s : j["steps"]) {
        lang += s["sym_diff_lang"].get<int>() > 0;
        unions += s["sym_diff_union"].get<int>() > 0;
        chunks += s["chunk_differs"].get<bool>();
        if (s["sym_diff_union"].get<int>() > 0) {
            EXPECT_TRUE(s["encoder_input_rel_rms"].is_null());
        }
    }
    EXPECT_EQ(lang, j["kept"]["lang"]["steps_differ"]);
    EXPECT_EQ(unions, j["kept"]["union"]["steps_differ"]);
    EXPECT_EQ(chunks, j["actions"]["steps_differ"]);
}

TEST(QuantReport, TextAndCsv) {
    const std::string base = tp_test::cli() + " quant-report '" + fixture().f32 + "' '" + fixture().perturbed +
                             "' --quiet --episode '" + test_data("episodes/toy-5003") + "'";
    auto text = tp_test::run(base);
    ASSERT_EQ(text.exit_code, 0) << text.err;
    EXPECT_TRUE(text.err.empty()) << text.err;  // --quiet
    for (const char* want : {"instruction branch", "proprio branch", "union (kept)", "before clamping",
                             "after clamping", "DaViT features", "encoder output", "velocity", "> 0.05"})
        EXPECT_NE(text.out.find(want), std::string::npos) << want << "\n" << text.out;
    auto csv = tp_test::run(base + " --csv");
    ASSERT_EQ(csv.exit_code, 0) << csv.err;
    std::stringstream ss(csv.out);
    std::string line;
    std::getline(ss, line);
    EXPECT_EQ(line.rfind("episode,step,sym_diff_lang,sym_diff_prop,sym_diff_union,", 0), 0u) << line;
    int rows = 0;
    while (std::getline(ss, line)) {
        EXPECT_EQ(line.rfind("toy-5003," + std::to_string(rows) + ",", 0), 0u) << line;
        ++rows;
    }
    EXPECT_EQ(rows, 28);
}

TEST(QuantReport, ArgumentAndInputErrors) {
    const std::string q = tp_test::cli() + " quant-report '" + fixture().f32 + "' '" + fixture().f32 + "'";
    auto r = tp_test::run(q);  // no --episode
    EXPECT_EQ(r.exit_code, 2);
    EXPECT_NE(r.err.find("--episode"), std::string::npos) << r.err;
    r = tp_test::run(q + " --json --csv --episode '" + test_data("episodes/toy-5003") + "'");
    EXPECT_EQ(r.exit_code, 2);
    EXPECT_NE(r.err.find("exclude"), std::string::npos) << r.err;
    r = tp_test::run(q + " --episode '" + fixture().dir + "/no-such-episode'");
    EXPECT_EQ(r.exit_code, 1);
    EXPECT_NE(r.err.find("no-such-episode"), std::string::npos) << r.err;
    EXPECT_TRUE(r.out.empty());
}

TEST(Deviation, ActionsAndArraysIncludingNaN) {
    tp::ActionDeviation d;
    const std::vector<float> ref = {0.f, 0.5f, 1.f}, x = {0.1f, 0.5f, 1.f};
    EXPECT_NEAR(d.add(x, x, ref, ref, 0.05), 0.1, 1e-7);
    EXPECT_EQ(d.n_chunks, 1);
    EXPECT_EQ(d.n_chunks_over, 1);
    EXPECT_NEAR(d.mean_clamped(), 0.1 / 3, 1e-7);
    d.add(ref, ref, ref, ref, 0.05);
    EXPECT_EQ(d.n_chunks_over, 1);
    const std::vector<float> bad = {std::numeric_limits<float>::quiet_NaN(), 0.5f, 1.f};
    d.add(bad, bad, ref, ref, 0.05);
    EXPECT_EQ(d.n_chunks_over, 2);  // a NaN chunk differs
    EXPECT_TRUE(std::isnan(d.max_clamped));
    d.add(ref, ref, ref, ref, 0.05);
    EXPECT_TRUE(std::isnan(d.max_pre));  // stays NaN

    const float a[2] = {3.f, 4.f}, b[2] = {3.f, 3.f}, z[2] = {0.f, 0.f};
    auto ab = tp::array_difference(b, a, 2);
    EXPECT_DOUBLE_EQ(ab.max_abs, 1.0);
    EXPECT_DOUBLE_EQ(ab.rel_rms, 1.0 / 5.0);
    EXPECT_EQ(tp::array_difference(z, z, 2).rel_rms, 0.0);
    EXPECT_TRUE(std::isinf(tp::array_difference(a, z, 2).rel_rms));
    const float n[2] = {std::numeric_limits<float>::quiet_NaN(), 0.f};
    auto nd = tp::array_difference(n, a, 2);
    EXPECT_TRUE(std::isnan(nd.rel_rms));
    EXPECT_TRUE(std::isnan(nd.max_abs));
    tp::StageDeviation s;
    tp::add_difference(s, ab);
    tp::add_difference(s, nd);
    EXPECT_EQ(s.n, 2);
    EXPECT_TRUE(std::isnan(s.max_abs));
    EXPECT_TRUE(std::isnan(s.mean_rel_rms()));
}

}  // namespace
