// Selection statistics (analysis/selection_stats.h) and results files (analysis/results.h): hand-made masks with
// hand-computed statistics, the exact random-selection IoU against full enumeration, and the results-file checks.
#include <sys/resource.h>

#include <cmath>

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include "analysis/results.h"
#include "analysis/selection_stats.h"
#include "base/error.h"
#include "tests/test_util.h"

namespace {

// One results line with only the fields the analysis tools read.
std::string line(const std::string& episode, int step, int n_steps, const std::string& instruction,
                 const std::vector<int>& lang, const std::vector<int>& prop, int n_visual_tokens = 10) {
    std::vector<int> u = lang;
    for (int p : prop)
        if (std::find(u.begin(), u.end(), p) == u.end()) u.push_back(p);
    std::sort(u.begin(), u.end());
    nlohmann::json j = {{"episode", episode}, {"step", step}, {"n_steps", n_steps}, {"seed", step},
                        {"instruction", instruction}, {"model", "m.gguf"}, {"image_size", 64},
                        {"n_visual_tokens", n_visual_tokens},
                        {"kept", {{"lang", lang}, {"prop", prop}, {"union", u}}}};
    return j.dump() + "\n";
}

// Three hand-made episodes over N_v = 10 (two views of a 2 x 2 grid plus their mean tokens):
//   A ("x", 3 steps): L = {0,1,2} {1,2} {1,2}, P = {2,3} {3,4} {}
//   B ("x", 2 steps): L = {0,1} {1,2,3},     P = {5} {3}
//   C ("y", 2 steps): L = {6} {},            P = {6} {}
struct HandMade {
    std::string a, b, c;
};
const HandMade& hand_made() {
    static HandMade h = [] {
        HandMade x;
        const std::string dir = tp_test::temp_dir("selstats");
        x.a = dir + "/a.jsonl";
        x.b = dir + "/b.jsonl";
        x.c = dir + "/c.jsonl";
        tp_test::write_file(x.a, line("A", 0, 3, "x", {0, 1, 2}, {2, 3}) + line("A", 1, 3, "x", {1, 2}, {3, 4}) +
                                     line("A", 2, 3, "x", {1, 2}, {}));
        // B's lines out of order: complete_episode sorts by step
        tp_test::write_file(x.b, line("B", 1, 2, "x", {1, 2, 3}, {3}) + line("B", 0, 2, "x", {0, 1}, {5}));
        tp_test::write_file(x.c, line("C", 0, 2, "y", {6}, {6}) + line("C", 1, 2, "y", {}, {}));
        return x;
    }();
    return h;
}

tp::SelectionStats hand_made_stats() {
    std::vector<std::vector<tp::StepRecord>> eps;
    for (const auto& p : {hand_made().a, hand_made().b, hand_made().c})
        eps.push_back(tp::complete_episode(tp::read_results(p)));
    return tp::selection_stats(eps);
}

TEST(SelectionStats, Iou) {
    EXPECT_DOUBLE_EQ(tp::iou({1, 2, 3}, {2, 3, 4}), 0.5);
    EXPECT_DOUBLE_EQ(tp::iou({}, {}), 1.0);
    EXPECT_DOUBLE_EQ(tp::iou({1}, {}), 0.0);
    EXPECT_DOUBLE_EQ(tp::iou({1, 5}, {1, 5}), 1.0);
}

TEST(SelectionStats, RandomIouByHand) {
    // n = 4, a = b = 2: P(k = 0, 1, 2) = 1/6, 4/6, 1/6 with IoU 0, 1/3, 1 -> 7/18
    EXPECT_NEAR(tp::random_iou_expected(4, 2, 2), 7.0 / 18.0, 1e-15);
    EXPECT_NEAR(tp::random_iou_expected(10, 10, 3), 0.3, 1e-15);  // B inside A always: IoU = b / n
    EXPECT_NEAR(tp::random_iou_expected(10, 4, 10), 0.4, 1e-15);
    EXPECT_EQ(tp::random_iou_expected(10, 0, 3), 0.0);
    EXPECT_EQ(tp::random_iou_expected(10, 0, 0), 1.0);
    EXPECT_NEAR(tp::random_iou_expected(7, 7, 7), 1.0, 1e-15);
    EXPECT_THROW(tp::random_iou_expected(5, 6, 1), tp::Error);
}

// Every pair of subsets of an n-set, enumerated once: mean[a][b] is the exact mean IoU over all pairs of sizes a and b
// (sums of rationals, in double).
std::vector<std::vector<double>> enumerated_random_iou(int n) {
    std::vector<std::vector<double>> sum(n + 1, std::vector<double>(n + 1, 0.0)), count = sum;
    for (unsigned A = 0; A < (1u << n); ++A)
        for (unsigned B = 0; B < (1u << n); ++B) {
            const int inter = __builtin_popcount(A & B), uni = __builtin_popcount(A | B);
            const int a = __builtin_popcount(A), b = __builtin_popcount(B);
            sum[a][b] += uni == 0 ? 1.0 : static_cast<double>(inter) / uni;
            count[a][b] += 1;
        }
    for (int a = 0; a <= n; ++a)
        for (int b = 0; b <= n; ++b) sum[a][b] /= count[a][b];
    return sum;
}

TEST(SelectionStats, RandomIouEqualsFullEnumeration) {
    for (int n = 1; n <= 9; ++n) {
        const auto mean = enumerated_random_iou(n);
        for (int a = 0; a <= n; ++a)
            for (int b = 0; b <= n; ++b)
                EXPECT_NEAR(tp::random_iou_expected(n, a, b), mean[a][b], 1e-13) << "n " << n << " a " << a << " b " << b;
    }
    // Symmetric in a and b, and stable at the full model's size (N_v = 2 (1 + 24^2) = 1154).
    EXPECT_NEAR(tp::random_iou_expected(1154, 300, 420), tp::random_iou_expected(1154, 420, 300), 1e-14);
    const double big = tp::random_iou_expected(1154, 300, 420);
    // The overlap concentrates at its mean a b / n = 109.2, so the IoU is close to 109.2 / (720 - 109.2).
    EXPECT_NEAR(big, 109.2 / (720 - 109.2), 2e-3);
}

TEST(SelectionStats, AlignByRelativeTime) {
    using P = std::vector<std::pair<int, int>>;
    EXPECT_EQ(tp::align_by_relative_time(3, 5), (P{{0, 0}, {1, 2}, {2, 4}}));
    EXPECT_EQ(tp::align_by_relative_time(5, 3), (P{{0, 0}, {2, 1}, {4, 2}}));
    EXPECT_EQ(tp::align_by_relative_time(4, 4), (P{{0, 0}, {1, 1}, {2, 2}, {3, 3}}));
    EXPECT_EQ(tp::align_by_relative_time(1, 4), (P{{0, 0}}));
    EXPECT_EQ(tp::align_by_relative_time(3, 2), (P{{0, 0}, {2, 1}}));
    EXPECT_EQ(tp::align_by_relative_time(4, 7), (P{{0, 0}, {1, 2}, {2, 4}, {3, 6}}));
}

TEST(SelectionStats, HandMadeMasksGiveTheExactStatistics) {
    const tp::SelectionStats s = hand_made_stats();
    EXPECT_EQ(s.n_visual_tokens, 10);
    EXPECT_EQ(s.n_episodes, 3);
    EXPECT_EQ(s.n_steps, 7);
    // token sources over the 7 steps
    EXPECT_DOUBLE_EQ(s.sources.lang_branch.mean, 13.0 / 7);  // 3 2 2 2 3 1 0
    EXPECT_DOUBLE_EQ(s.sources.prop_branch.mean, 1.0);       // 2 2 0 1 1 1 0
    EXPECT_DOUBLE_EQ(s.sources.both.mean, 3.0 / 7);          // 1 0 0 0 1 1 0
    EXPECT_DOUBLE_EQ(s.sources.lang_only.mean, 10.0 / 7);    // 2 2 2 2 2 0 0
    EXPECT_DOUBLE_EQ(s.sources.prop_only.mean, 4.0 / 7);     // 1 2 0 1 0 0 0
    EXPECT_DOUBLE_EQ(s.sources.kept.mean, 17.0 / 7);         // 4 4 2 3 3 1 0
    EXPECT_NEAR(s.sources.kept.std, std::sqrt(96.0) / 7, 1e-15);  // population: 55/7 - (17/7)^2 = 96/49
    EXPECT_EQ(s.sources.kept.min, 0);
    EXPECT_EQ(s.sources.kept.max, 4);
    EXPECT_EQ(s.sources.kept.n, 7);
    // temporal: A (0.6, 0.5), B (0.2), C (0) for the union; lang 2/3, 1, 1/4, 0; prop 1/3, 0, 0, 0
    EXPECT_EQ(s.temporal.n_pairs, 4);
    EXPECT_NEAR(s.temporal.iou[tp::kUnion].mean, 1.3 / 4, 1e-15);
    EXPECT_NEAR(s.temporal.iou[tp::kLangBranch].mean, 23.0 / 48, 1e-15);
    EXPECT_NEAR(s.temporal.iou[tp::kPropBranch].mean, 1.0 / 12, 1e-15);
    EXPECT_EQ(s.temporal.iou[tp::kUnion].min, 0.0);
    EXPECT_NEAR(s.temporal.iou[tp::kUnion].max, 0.6, 1e-15);
    const double random_union = (tp::random_iou_expected(10, 4, 4) + tp::random_iou_expected(10, 4, 2) +
                                 tp::random_iou_expected(10, 3, 3) + tp::random_iou_expected(10, 1, 0)) / 4;
    EXPECT_NEAR(s.temporal.random_iou[tp::kUnion], random_union, 1e-15);
    // cross-scene, same instruction: A (3 steps) with B (2 steps) at relative times 0 and 1 -> (A0, B0), (A2, B1)
    EXPECT_EQ(s.cross_same_instruction.n_pairs, 2);
    EXPECT_NEAR(s.cross_same_instruction.iou[tp::kUnion].mean, (0.4 + 2.0 / 3) / 2, 1e-15);
    EXPECT_NEAR(s.cross_same_instruction.iou[tp::kLangBranch].mean, (2.0 / 3 + 2.0 / 3) / 2, 1e-15);
    EXPECT_NEAR(s.cross_same_instruction.iou[tp::kPropBranch].mean, (0.0 + 0.0) / 2, 1e-15);
    EXPECT_NEAR(s.cross_same_instruction.random_iou[tp::kUnion],
                (tp::random_iou_expected(10, 4, 3) + tp::random_iou_expected(10, 2, 3)) / 2, 1e-15);
    // cross-scene, other instruction: A-C and B-C, 2 pairs each, no overlap anywhere
    EXPECT_EQ(s.cross_other_instruction.n_pairs, 4);
    EXPECT_EQ(s.cross_other_instruction.iou[tp::kUnion].mean, 0.0);
    // per episode
    ASSERT_EQ(s.episodes.size(), 3u);
    EXPECT_EQ(s.episodes[1].name, "B");
    EXPECT_EQ(s.episodes[1].n_steps, 2);
    EXPECT_DOUBLE_EQ(s.episodes[1].sources.kept.mean, 3.0);
    EXPECT_NEAR(s.episodes[0].temporal.iou[tp::kUnion].mean, 0.55, 1e-15);
    EXPECT_TRUE(s.notes.empty());
}

TEST(SelectionStats, CliTextJsonAndCsv) {
    const auto& h = hand_made();
    const std::string files = " --results '" + h.a + "' '" + h.b + "' '" + h.c + "'";
    auto r = tp_test::run(tp_test::cli() + " selection-stats" + files + " --json");
    ASSERT_EQ(r.exit_code, 0) << r.err;
    auto j = nlohmann::json::parse(r.out);
    EXPECT_DOUBLE_EQ(j["token_sources"]["union"]["mean"].get<double>(), 17.0 / 7);
    EXPECT_NEAR(j["consistency"]["temporal"]["union"]["mean"].get<double>(), 0.325, 1e-15);
    EXPECT_EQ(j["consistency"]["cross_same_instruction"]["n_pairs"].get<int>(), 2);
    EXPECT_EQ(j["episodes"][2]["instruction"].get<std::string>(), "y");
    r = tp_test::run(tp_test::cli() + " selection-stats" + files + " --csv");
    ASSERT_EQ(r.exit_code, 0) << r.err;
    EXPECT_EQ(r.out.rfind("table,episode,row,set,n,mean,std,min,max,random_iou\n", 0), 0u);
    const std::string row = "consistency,all,temporal,union,4,";
    const size_t at = r.out.find(row);
    ASSERT_NE(at, std::string::npos) << r.out;
    EXPECT_NEAR(std::stod(r.out.substr(at + row.size())), 0.325, 1e-15);
    EXPECT_NE(r.out.find("token_sources,B,union,,2,3,0,3,3,\n"), std::string::npos) << r.out;
    r = tp_test::run(tp_test::cli() + " selection-stats" + files);
    ASSERT_EQ(r.exit_code, 0) << r.err;
    EXPECT_NE(r.out.find("union (kept)              2.43   1.40     0     4    24.3 %"), std::string::npos) << r.out;
    EXPECT_NE(r.out.find("cross-scene, same instruction         2"), std::string::npos) << r.out;
    // argument errors exit 2
    r = tp_test::run(tp_test::cli() + " selection-stats");
    EXPECT_EQ(r.exit_code, 2);
    r = tp_test::run(tp_test::cli() + " selection-stats" + files + " --json --csv");
    EXPECT_EQ(r.exit_code, 2);
}

void expect_results_error(const std::string& contents, const std::vector<std::string>& parts, bool complete = false) {
    const std::string path = tp_test::temp_dir("results-bad") + "/r.jsonl";
    tp_test::write_file(path, contents);
    try {
        tp::ResultsFile f = tp::read_results(path);
        if (complete) tp::complete_episode(f);
        ADD_FAILURE() << "no error for " << contents;
    } catch (const tp::Error& e) {
        for (const auto& p : parts) {
            const std::string want = p == "PATH" ? path : p;
            EXPECT_NE(std::string(e.what()).find(want), std::string::npos) << e.what() << "\n  lacks: " << want;
        }
    }
}

TEST(Results, BadFilesNameFileLineAndField) {
    const std::string ok = line("A", 0, 2, "x", {1}, {2});
    expect_results_error(ok + "{not json\n", {"PATH", ":2:", "not a JSON object"});
    expect_results_error(ok + "\n", {":2:", "empty line"});
    expect_results_error(ok + line("A", 1, 2, "x", {1}, {2}).substr(0, 20), {":2:", "incomplete"});
    expect_results_error(line("A", 0, 2, "x", {1}, {12}), {":1:", "kept.prop[0]", "[0, 10)"});
    expect_results_error(line("A", 0, 2, "x", {1, 1}, {}), {":1:", "kept.lang", "twice"});
    expect_results_error(line("A", 3, 2, "x", {1}, {}), {":1:", "step 3 but n_steps is 2"});
    expect_results_error(line("A", 0, 2, "x", {1}, {}, 12), {":1:", "n_visual_tokens 12"});
    auto j = nlohmann::json::parse(ok);
    j["kept"]["union"] = {1};
    expect_results_error(j.dump() + "\n", {":1:", "kept.union is not the union"});
    j.erase("model");
    expect_results_error(j.dump() + "\n", {":1:", "missing field \"model\""});
    expect_results_error(ok, {"PATH", "step 1 of 2 is missing"}, true);
    expect_results_error(ok + ok, {":2:", "step 0 appears twice"}, true);
    expect_results_error(ok + line("B", 1, 2, "x", {1}, {}), {":2:", "differ from line 1"}, true);
    // the sampler: optional (files from before samplers lack it), a string when present, one per file
    auto s = nlohmann::json::parse(ok);
    s["sampler"] = 4;
    expect_results_error(s.dump() + "\n", {":1:", "field \"sampler\" must be a string"});
    s["sampler"] = "euler:4";
    auto s1 = nlohmann::json::parse(line("A", 1, 2, "x", {1}, {}));
    s1["sampler"] = "rk4:2";
    expect_results_error(s.dump() + "\n" + s1.dump() + "\n", {":2:", "sampler differ from line 1"}, true);
}

// Found while writing the results fuzz target (make fuzz; the fuzzer itself had not reached it in 90 s):
// complete_episode sized a table by the first line's n_steps, so one line claiming n_steps = 2^30 allocated and
// zeroed 8 GiB before reporting the missing steps.
TEST(Results, HugeStepCountAllocatesNothingForIt) {
    struct rusage before {};
    getrusage(RUSAGE_SELF, &before);
    expect_results_error(line("A", 0, 1 << 30, "x", {1}, {2}), {"PATH", "step 1 of 1073741824 is missing"}, true);
    expect_results_error(line("A", (1 << 30) - 1, 1 << 30, "x", {1}, {2}), {"PATH", "step 0 of 1073741824 is missing"},
                         true);
    struct rusage after {};
    getrusage(RUSAGE_SELF, &after);
    EXPECT_LT(after.ru_maxrss - before.ru_maxrss, 64 * 1024) << "peak RSS grew by " << after.ru_maxrss - before.ru_maxrss
                                                              << " KiB";
}

TEST(Results, PartialLastLineCanBeSkipped) {
    const std::string path = tp_test::temp_dir("results-partial") + "/r.jsonl";
    tp_test::write_file(path, line("A", 0, 2, "x", {1}, {2}) + "{\"episode\":");
    tp::ResultsFile f = tp::read_results(path, /*allow_partial_last=*/true);
    EXPECT_TRUE(f.truncated_last_line);
    ASSERT_EQ(f.steps.size(), 1u);
    EXPECT_EQ(f.steps[0].kept, (std::vector<int>{1, 2}));
}

TEST(Results, GridFromCount) {
    EXPECT_EQ(tp::visual_grid_from_count(100, "x"), 7);
    EXPECT_EQ(tp::visual_grid_from_count(1154, "x"), 24);
    EXPECT_EQ(tp::visual_grid_from_count(4, "x"), 1);
    EXPECT_THROW(tp::visual_grid_from_count(101, "x"), tp::Error);
    EXPECT_THROW(tp::visual_grid_from_count(98, "x"), tp::Error);
}

}  // namespace
