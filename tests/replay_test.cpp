// The episode tools end to end on the shipped episodes with the trained tiny checkpoint: replay (fields, the seed
// per step, --resume, nothing written on a bad episode), selection-stats from a model, overlay from a replay and from
// one observation.
#include <filesystem>

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>

#include "tests/test_util.h"

namespace fs = std::filesystem;

namespace {

// Committed test data (tests/data/trained-tiny, tests/data/episodes): nothing here can skip.
std::string test_data(const std::string& rel) { return tp_test::source_dir() + "/tests/data/" + rel; }

struct Fixture {
    std::string dir, gguf, episodes;
};

// The trained tiny checkpoint converted at f32 (the embeddings too), and the episodes folder.
const Fixture& fixture() {
    static Fixture f = [] {
        Fixture x;
        const std::string ckpt = test_data("trained-tiny/thinkproprio-tiny-toy.ckpt");
        x.episodes = test_data("episodes");
        x.dir = tp_test::temp_dir("replay");
        x.gguf = x.dir + "/trained-tiny.gguf";
        auto r = tp_test::run(tp_test::cli() + " convert '" + ckpt + "' --out '" + x.gguf +
                              "' --type f32 --embed-type f32 --quiet --tokenizer '" + tp_test::source_dir() +
                              "/tests/data/florence2/tokenizer.json'");
        if (r.exit_code != 0) throw std::runtime_error("convert failed: " + r.err);
        return x;
    }();
    return f;
}

std::vector<nlohmann::json> read_jsonl(const std::string& path) {
    std::vector<nlohmann::json> out;
    std::istringstream in(tp_test::read_file(path));
    for (std::string line; std::getline(in, line);) out.push_back(nlohmann::json::parse(line));
    return out;
}

// A results line without its timings (the only field that differs between two runs of the same step).
nlohmann::json without_timings(nlohmann::json j) {
    j.erase("timings_ms");
    return j;
}

std::string replay_cmd(const std::string& episode, const std::string& out, const std::string& extra = "") {
    return tp_test::cli() + " replay '" + fixture().gguf + "' --episode '" + fixture().episodes + "/" + episode +
           "' --out '" + out + "'" + extra;
}

// The replay of toy-5003 (28 steps), made once.
const std::string& replay_5003() {
    static std::string path = [] {
        const std::string p = tp_test::temp_dir("replay-5003") + "/toy-5003.jsonl";
        auto r = tp_test::run(replay_cmd("toy-5003", p, " --threads 2"));
        if (r.exit_code != 0) throw std::runtime_error("replay failed: " + r.err);
        return p;
    }();
    return path;
}

TEST(Replay, OneLinePerStepWithRunsFieldsAndTheStepSeed) {
    const auto lines = read_jsonl(replay_5003());
    ASSERT_EQ(lines.size(), 28u);
    for (size_t k = 0; k < lines.size(); ++k) {
        const auto& j = lines[k];
        EXPECT_EQ(j["step"].get<int>(), static_cast<int>(k));
        EXPECT_EQ(j["n_steps"].get<int>(), 28);
        EXPECT_EQ(j["seed"].get<uint64_t>(), k);  // seed_base 0 + step
        EXPECT_EQ(j["episode"].get<std::string>(), "toy-5003");
        EXPECT_EQ(j["instruction"].get<std::string>(), "move to the pink block");
        EXPECT_EQ(j["n_visual_tokens"].get<int>(), 100);
        for (const char* key : {"actions", "actions_preclamp", "kept", "token_ids", "proprio_ids", "n_encoder_tokens",
                                "timings_ms", "model", "image_size"})
            EXPECT_TRUE(j.contains(key)) << key;
        EXPECT_EQ(j["actions"].size(), 10u);
    }
    // Step 5 is `run --seed 5` on the step's frames, instruction and proprio: the same fields, bit for bit.
    const std::string ep = fixture().episodes + "/toy-5003";
    std::istringstream proprio(tp_test::read_file(ep + "/proprio.txt"));
    std::string state;
    for (int i = 0; i <= 5; ++i) std::getline(proprio, state);
    auto r = tp_test::run(tp_test::cli() + " run '" + fixture().gguf + "' --static '" + ep + "/static/000005.png' --gripper '" +
                          ep + "/gripper/000005.png' --instruction 'move to the pink block' --proprio=" + state +
                          " --seed 5 --json");
    ASSERT_EQ(r.exit_code, 0) << r.err;
    nlohmann::json run = without_timings(nlohmann::json::parse(r.out)), rep = without_timings(lines[5]);
    for (auto& [key, value] : run.items()) EXPECT_EQ(rep[key], value) << key;
    EXPECT_GT(lines[5]["kept"]["union"].size(), 10u);  // the trained selector keeps about a third
    EXPECT_LT(lines[5]["kept"]["union"].size(), 60u);
}

TEST(Replay, ResumeFinishesAnInterruptedReplay) {
    const std::string full = tp_test::read_file(replay_5003());
    const std::string dir = tp_test::temp_dir("replay-resume"), out = dir + "/r.jsonl";
    // the first 20 lines and half of the 21st, as an interrupted replay leaves them
    size_t cut = 0;
    for (int i = 0; i < 20; ++i) cut = full.find('\n', cut) + 1;
    tp_test::write_file(out, full.substr(0, cut + 40));
    auto r = tp_test::run(replay_cmd("toy-5003", out, " --resume"));
    ASSERT_EQ(r.exit_code, 0) << r.err;
    EXPECT_NE(r.err.find("dropped an incomplete last line"), std::string::npos) << r.err;
    EXPECT_NE(r.err.find("20 of 28 steps already done, 8 to run"), std::string::npos) << r.err;
    EXPECT_NE(r.err.find("ETA"), std::string::npos) << r.err;
    const auto resumed = read_jsonl(out), reference = read_jsonl(replay_5003());
    ASSERT_EQ(resumed.size(), reference.size());
    for (size_t k = 0; k < resumed.size(); ++k) EXPECT_EQ(without_timings(resumed[k]), without_timings(reference[k])) << k;
    // nothing left to do: the file stays as it is
    r = tp_test::run(replay_cmd("toy-5003", out, " --resume"));
    ASSERT_EQ(r.exit_code, 0) << r.err;
    EXPECT_EQ(read_jsonl(out).size(), 28u);
    // another seed is another replay: refused, file untouched
    const std::string before = tp_test::read_file(out);
    r = tp_test::run(replay_cmd("toy-5003", out, " --resume --seed 100"));
    EXPECT_EQ(r.exit_code, 1);
    EXPECT_NE(r.err.find(out + ":1: seed is 0, this replay's is 100"), std::string::npos) << r.err;
    EXPECT_EQ(tp_test::read_file(out), before);
    // so is another sampler; --steps 4 is the model's default, euler:4, so it resumes (nothing left to run)
    r = tp_test::run(replay_cmd("toy-5003", out, " --resume --sampler rk4:2"));
    EXPECT_EQ(r.exit_code, 1);
    EXPECT_NE(r.err.find(out + ":1: sampler is euler:4, this replay's is rk4:2"), std::string::npos) << r.err;
    EXPECT_EQ(tp_test::read_file(out), before);
    r = tp_test::run(replay_cmd("toy-5003", out, " --resume --steps 4"));
    EXPECT_EQ(r.exit_code, 0) << r.err;
    EXPECT_EQ(tp_test::read_file(out), before);
    r = tp_test::run(replay_cmd("toy-5001", out, " --resume"));
    EXPECT_EQ(r.exit_code, 1);
    EXPECT_NE(r.err.find("episode is toy-5003, this replay's is toy-5001"), std::string::npos) << r.err;
    // --resume needs --out
    r = tp_test::run(tp_test::cli() + " replay '" + fixture().gguf + "' --episode '" + fixture().episodes + "/toy-5003' --resume");
    EXPECT_EQ(r.exit_code, 2);
}

// --sampler: every line records the spec that ran and its NFE; the kept tokens do not depend on the sampler (the
// selection runs before it), the actions do; --resume continues only a replay with the same sampler, and refuses a
// file whose lines do not record one (written before samplers existed).
TEST(Replay, SamplerIsRecordedAndResumeKeepsIt) {
    const std::string dir = tp_test::temp_dir("replay-sampler"), out = dir + "/heun.jsonl";
    auto r = tp_test::run(replay_cmd("toy-5003", out, " --sampler heun:2 --quiet"));
    ASSERT_EQ(r.exit_code, 0) << r.err;
    const auto heun = read_jsonl(out), euler = read_jsonl(replay_5003());
    ASSERT_EQ(heun.size(), 28u);
    bool actions_differ = false;
    for (size_t k = 0; k < heun.size(); ++k) {
        EXPECT_EQ(heun[k]["sampler"].get<std::string>(), "heun:2");
        EXPECT_EQ(heun[k]["nfe"].get<int>(), 4);
        EXPECT_EQ(euler[k]["sampler"].get<std::string>(), "euler:4");
        EXPECT_EQ(heun[k]["kept"], euler[k]["kept"]) << k;
        actions_differ = actions_differ || heun[k]["actions_preclamp"] != euler[k]["actions_preclamp"];
    }
    EXPECT_TRUE(actions_differ);
    // interrupted after 10 steps, resumed with the same sampler: the same file as the uninterrupted replay
    const std::string full = tp_test::read_file(out), part = dir + "/part.jsonl";
    size_t cut = 0;
    for (int i = 0; i < 10; ++i) cut = full.find('\n', cut) + 1;
    tp_test::write_file(part, full.substr(0, cut));
    r = tp_test::run(replay_cmd("toy-5003", part, " --resume --quiet"));  // the default, euler:4: refused
    EXPECT_EQ(r.exit_code, 1);
    EXPECT_NE(r.err.find(part + ":1: sampler is heun:2, this replay's is euler:4"), std::string::npos) << r.err;
    EXPECT_EQ(tp_test::read_file(part), full.substr(0, cut));
    r = tp_test::run(replay_cmd("toy-5003", part, " --resume --quiet --sampler heun:2"));
    ASSERT_EQ(r.exit_code, 0) << r.err;
    const auto resumed = read_jsonl(part);
    ASSERT_EQ(resumed.size(), heun.size());
    for (size_t k = 0; k < resumed.size(); ++k) EXPECT_EQ(without_timings(resumed[k]), without_timings(heun[k])) << k;
    // lines without a sampler field: not known to be this replay's
    nlohmann::json old_line = heun[0];
    old_line.erase("sampler");
    const std::string old_file = dir + "/old.jsonl";
    tp_test::write_file(old_file, old_line.dump() + "\n");
    r = tp_test::run(replay_cmd("toy-5003", old_file, " --resume --quiet --sampler heun:2"));
    EXPECT_EQ(r.exit_code, 1);
    EXPECT_NE(r.err.find(old_file + ":1: sampler is not recorded"), std::string::npos) << r.err;
    // a bad spec, or --sampler with --steps: argument errors, nothing written
    const std::string none = dir + "/none.jsonl";
    r = tp_test::run(replay_cmd("toy-5003", none, " --sampler rk5:4"));
    EXPECT_EQ(r.exit_code, 2);
    EXPECT_NE(r.err.find("rk5:4"), std::string::npos) << r.err;
    r = tp_test::run(replay_cmd("toy-5003", none, " --sampler rk4:2 --steps 4"));
    EXPECT_EQ(r.exit_code, 2);
    EXPECT_FALSE(fs::exists(none));
}

TEST(Replay, BadEpisodeWritesNothing) {
    const std::string dir = tp_test::temp_dir("replay-bad"), ep = dir + "/ep", out = dir + "/r.jsonl";
    fs::copy(fixture().episodes + "/toy-5003", ep, fs::copy_options::recursive);
    fs::remove(ep + "/static/000007.png");
    const std::string cmd = tp_test::cli() + " replay '" + fixture().gguf + "' --episode '" + ep + "' --out '" + out + "'";
    auto r = tp_test::run(cmd);
    EXPECT_EQ(r.exit_code, 1);
    EXPECT_NE(r.err.find(ep + "/static/000007.png: missing frame for step 7"), std::string::npos) << r.err;
    EXPECT_FALSE(fs::exists(out));
    // states of the wrong length for the model
    fs::copy_file(fixture().episodes + "/toy-5003/static/000000.png", ep + "/static/000007.png");
    std::string states;
    for (int i = 0; i < 28; ++i) states += "0.1,0.2,0.3\n";
    tp_test::write_file(ep + "/proprio.txt", states);
    r = tp_test::run(cmd);
    EXPECT_EQ(r.exit_code, 1);
    EXPECT_NE(r.err.find(ep + "/proprio.txt:1: 3 values per line, but the model takes 15"), std::string::npos) << r.err;
    EXPECT_FALSE(fs::exists(out));
}

TEST(SelectionStatsCli, FromAModelEqualsFromItsReplay) {
    auto a = tp_test::run(tp_test::cli() + " selection-stats --json --results '" + replay_5003() + "'");
    ASSERT_EQ(a.exit_code, 0) << a.err;
    auto b = tp_test::run(tp_test::cli() + " selection-stats --json --quiet '" + fixture().gguf + "' --episode '" +
                          fixture().episodes + "/toy-5003'");
    ASSERT_EQ(b.exit_code, 0) << b.err;
    EXPECT_EQ(nlohmann::json::parse(a.out), nlohmann::json::parse(b.out));
    const auto j = nlohmann::json::parse(a.out);
    EXPECT_EQ(j["n_steps"].get<int>(), 28);
    EXPECT_EQ(j["consistency"]["temporal"]["n_pairs"].get<int>(), 27);
    // a trained selector is far more consistent over time than random sets of the same sizes
    EXPECT_GT(j["consistency"]["temporal"]["union"]["mean"].get<double>(),
              2 * j["consistency"]["temporal"]["union"]["random_iou"].get<double>());
}

TEST(OverlayCli, EpisodeStepsAndContactSheet) {
    const std::string out = tp_test::temp_dir("overlay-cli") + "/ov";
    auto r = tp_test::run(tp_test::cli() + " overlay --results '" + replay_5003() + "' --episode '" + fixture().episodes +
                          "/toy-5003' --out '" + out + "' --every 9 --sheet 4");
    ASSERT_EQ(r.exit_code, 0) << r.err;
    auto files = tp_test::list_dir(out);
    std::sort(files.begin(), files.end());
    EXPECT_EQ(files, (std::vector<std::string>{"contact_sheet.png", "step_000000.png", "step_000009.png",
                                               "step_000018.png", "step_000027.png"}));
    cv::Mat img = cv::imread(out + "/step_000009.png");
    EXPECT_EQ(img.cols, 3 * 12 + 2 * 448);
    // the results of another episode are refused, nothing written
    const std::string out2 = tp_test::temp_dir("overlay-cli") + "/ov2";
    r = tp_test::run(tp_test::cli() + " overlay --results '" + replay_5003() + "' --episode '" + fixture().episodes +
                     "/toy-5001' --out '" + out2 + "'");
    EXPECT_EQ(r.exit_code, 1);
    EXPECT_NE(r.err.find("a replay of episode toy-5003"), std::string::npos) << r.err;
    EXPECT_FALSE(fs::exists(out2));
}

TEST(OverlayCli, OneObservation) {
    const std::string ep = fixture().episodes + "/toy-5001";
    std::string state;
    std::istringstream(tp_test::read_file(ep + "/proprio.txt")) >> state;
    const std::string out = tp_test::temp_dir("overlay-one") + "/one.png";
    const std::string args = " --static '" + ep + "/static/000000.png' --gripper '" + ep +
                             "/gripper/000000.png' --instruction 'push the red block to the left' --proprio " + state;
    auto r = tp_test::run(tp_test::cli() + " overlay '" + fixture().gguf + "'" + args + " --out '" + out + "'");
    ASSERT_EQ(r.exit_code, 0) << r.err;
    EXPECT_NE(r.out.find("kept "), std::string::npos);
    EXPECT_TRUE(fs::exists(out));
    r = tp_test::run(tp_test::cli() + " overlay '" + fixture().gguf + "'" + args + " --out '" + out + ".jpg'");
    EXPECT_EQ(r.exit_code, 2);
    r = tp_test::run(tp_test::cli() + " overlay --out x.png");
    EXPECT_EQ(r.exit_code, 2);
}

}  // namespace
