// The safety shield from the command line: check-path (JSON / text / .npy / exit codes), the motion metadata the
// converter stores (convert --motion, check-path --model) and run --scene / --shield-policy on a tiny model.
#include <gtest/gtest.h>

#include <cmath>

#include <nlohmann/json.hpp>

#include "formats/gguf.h"
#include "formats/npy.h"
#include "shield/motion.h"
#include "tests/test_util.h"

namespace {

using nlohmann::json;

std::string q(const std::string& s) { return "'" + s + "'"; }

// A 1 mm wall at x = 0.0995 .. 0.1005 inside a workspace; the chunk moves +2 cm per step along x from x = 0: a
// sphere of 1 cm at pose t (x = 0.02 (t + 1)) first meets the wall at step 4 (x = 0.10; step 3 sweeps x 0.05 ..
// 0.09). CALVIN layout proprio, gripper command -1.
struct Files {
    std::string dir, scene, chunk_json, chunk_npy, proprio = "0,0,0.5,0,0,0,0,0,0,0,0,0,0,0,-1";
    Files() {
        dir = tp_test::temp_dir("shield_cli");
        scene = dir + "/scene.json";
        tp_test::write_file(scene, R"({"workspace": {"min": [-0.5, -0.5, 0], "max": [0.5, 0.5, 1]},
            "obstacles": [{"name": "wall", "type": "box", "size": [0.001, 1, 1], "position": [0.1, 0, 0.5]}]})");
        json rows = json::array();
        std::vector<float> a;
        for (int t = 0; t < 10; ++t) {
            rows.push_back({1, 0, 0, 0, 0, 0, 1});
            a.insert(a.end(), {1, 0, 0, 0, 0, 0, 1});
        }
        chunk_json = dir + "/chunk.json";
        tp_test::write_file(chunk_json, rows.dump());
        chunk_npy = dir + "/chunk.npy";
        tp::write_npy_f32(chunk_npy, {10, 7}, a.data());
    }
};
const Files& files() {
    static Files f;
    return f;
}

tp_test::RunResult check_path(const std::string& args) {
    const Files& f = files();
    return tp_test::run(tp_test::cli() + " check-path --scene " + q(f.scene) + " --proprio " + f.proprio + " " + args);
}

TEST(CheckPathCli, JsonVerdictAndTruncatedChunk) {
    auto r = check_path("--actions " + q(files().chunk_json) + " --tool sphere:0.01 --policy truncate --json");
    ASSERT_EQ(r.exit_code, 0) << r.err;
    json j = json::parse(r.out);
    EXPECT_EQ(j["safe"], false);
    EXPECT_EQ(j["first_unsafe_step"], 4);
    EXPECT_EQ(j["policy"], "truncate");
    EXPECT_EQ(j["steps"][4]["obstacle"], "wall");
    EXPECT_EQ(j["steps"][5]["swept_only"], true);  // pose 5 (x = 0.12) is past the wall, its sweep is not
    EXPECT_EQ(j["actions"][3][0], 1.0);
    EXPECT_EQ(j["actions"][4][0], 0.0);
    EXPECT_EQ(j["actions"][9][6], 1.0);  // the last kept step's gripper command
    // .npy input gives the same verdict.
    auto n = check_path("--actions " + q(files().chunk_npy) + " --tool sphere:0.01 --policy truncate --json");
    ASSERT_EQ(n.exit_code, 0) << n.err;
    EXPECT_EQ(json::parse(n.out)["steps"], j["steps"]);
}

TEST(CheckPathCli, TextOutputHasOneLinePerStepAndTheSummary) {
    auto r = check_path("--actions " + q(files().chunk_json) + " --tool sphere:0.01");
    ASSERT_EQ(r.exit_code, 0) << r.err;
    EXPECT_NE(r.out.find("shield (report, 1 obstacle): UNSAFE from step 4"), std::string::npos) << r.out;
    EXPECT_NE(r.out.find("collides with 'wall'"), std::string::npos) << r.out;
    EXPECT_EQ(r.out.find("chunk to execute"), std::string::npos) << r.out;  // report changes nothing
}

TEST(CheckPathCli, AcceptsTheWholeRunJsonObject) {
    const Files& f = files();
    json run_out = {{"actions", json::parse(tp_test::read_file(f.chunk_json))}, {"kept", {{"union", {1, 2}}}}};
    tp_test::write_file(f.dir + "/run.json", run_out.dump());
    auto r = check_path("--actions " + q(f.dir + "/run.json") + " --tool sphere:0.01 --json");
    ASSERT_EQ(r.exit_code, 0) << r.err;
    EXPECT_EQ(json::parse(r.out)["first_unsafe_step"], 4);
}

TEST(CheckPathCli, BadSceneIsExit1NamingObstacleAndFieldWithNothingChecked) {
    const Files& f = files();
    tp_test::write_file(f.dir + "/bad.json", R"({"obstacles": [{"name": "post", "type": "cylinder", "radius": 0.1, "height": -1}]})");
    auto r = tp_test::run(tp_test::cli() + " check-path --scene " + q(f.dir + "/bad.json") + " --proprio " + f.proprio +
                          " --actions " + q(f.chunk_json) + " --json");
    EXPECT_EQ(r.exit_code, 1);
    EXPECT_EQ(r.out, "");
    EXPECT_NE(r.err.find("bad.json"), std::string::npos) << r.err;
    EXPECT_NE(r.err.find("obstacle 'post'"), std::string::npos) << r.err;
    EXPECT_NE(r.err.find("'height'"), std::string::npos) << r.err;
}

TEST(CheckPathCli, BadArgumentsAreExit2AndBadInputsExit1) {
    const std::string a = "--actions " + q(files().chunk_json);
    for (const char* bad : {"--policy bogus", "--tool box:0.1,0.2", "--tool cone:1", "--tool sphere:-1",
                            "--orientation-index 1,2", "--gripper-state-index x", "--frame base"}) {
        auto r = check_path(a + " " + bad);
        EXPECT_EQ(r.exit_code, 2) << bad << "\n" << r.err;
        EXPECT_EQ(r.out, "") << bad;
    }
    // Indices beyond the proprio vector, and NaN in the state: input errors naming the index.
    auto r = check_path(a + " --position-index 0,1,20");
    EXPECT_EQ(r.exit_code, 1);
    EXPECT_NE(r.err.find("position_index[2] = 20"), std::string::npos) << r.err;
    r = tp_test::run(tp_test::cli() + " check-path --scene " + q(files().scene) +
                     " --proprio 0,0,nan,0,0,0,0,0,0,0,0,0,0,0,1 " + a);
    EXPECT_EQ(r.exit_code, 1);
    EXPECT_NE(r.err.find("proprio[2]"), std::string::npos) << r.err;
    // NaN / Infinity as Python's json.dump writes them, and NaN in a .npy: input errors naming the element.
    tp_test::write_file(files().dir + "/nan.json", "[[1,0,0,0,0,0,1],[1,0,0,0,0,NaN,1]]");
    r = check_path("--actions " + q(files().dir + "/nan.json"));
    EXPECT_EQ(r.exit_code, 1);
    EXPECT_NE(r.err.find("actions[1][5] is NaN"), std::string::npos) << r.err;
    tp_test::write_file(files().dir + "/inf.json", R"({"actions": [[1,0,-Infinity,0,0,0,1]]})");
    r = check_path("--actions " + q(files().dir + "/inf.json"));
    EXPECT_EQ(r.exit_code, 1);
    EXPECT_NE(r.err.find("actions[0][2] is -Infinity"), std::string::npos) << r.err;
    const float nan_row[7] = {1, 0, 0, NAN, 0, 0, 1};
    tp::write_npy_f32(files().dir + "/nan.npy", {1, 7}, nan_row);
    r = check_path("--actions " + q(files().dir + "/nan.npy"));
    EXPECT_EQ(r.exit_code, 1);
    EXPECT_NE(r.err.find("actions[0][3]"), std::string::npos) << r.err;
    EXPECT_EQ(r.out, "");
    tp_test::write_file(files().dir + "/ragged.json", "[[1,0,0,0,0,0,1],[1,0,0]]");
    r = check_path("--actions " + q(files().dir + "/ragged.json"));
    EXPECT_EQ(r.exit_code, 1);
    EXPECT_NE(r.err.find("actions[1]"), std::string::npos) << r.err;
}

TEST(CheckPathCli, OverridesChangeTheVerdict) {
    // Half the translation scale: pose t is at x = 0.01 (t + 1), which reaches the wall at step 8.
    auto r = check_path("--actions " + q(files().chunk_json) + " --tool sphere:0.01 --translation-scale 0.01 --json");
    ASSERT_EQ(r.exit_code, 0) << r.err;
    EXPECT_EQ(json::parse(r.out)["first_unsafe_step"], 8);
    // Tool frame, yawed 90 degrees: +x in the tool frame is +y in the world: the wall is never reached.
    auto y = tp_test::run(tp_test::cli() + " check-path --scene " + q(files().scene) +
                          " --proprio 0,0,0.5,0,0,1.5707963267948966,0,0,0,0,0,0,0,0,-1 --actions " +
                          q(files().chunk_json) + " --tool sphere:0.01 --frame tool --json");
    ASSERT_EQ(y.exit_code, 0) << y.err;
    EXPECT_EQ(json::parse(y.out)["safe"], true);
}

TEST(CheckPathCli, NegativeFirstProprioValue) {
    auto r = tp_test::run(tp_test::cli() + " check-path --scene " + q(files().scene) +
                          " --proprio -0.3,0,0.5,0,0,0,0,0,0,0,0,0,0,0,-1 --actions " + q(files().chunk_json) +
                          " --tool sphere:0.01 --json");
    ASSERT_EQ(r.exit_code, 0) << r.err;
    EXPECT_NEAR(json::parse(r.out)["start"]["position"][0].get<double>(), -0.3, 1e-15);
    EXPECT_EQ(json::parse(r.out)["safe"], true);  // ends at x = -0.1 + 0.01, short of the wall
}

TEST(BenchShieldCli, RunsAndEveryNearObstacleReachesTheNarrowPhase) {
    // A smoke test of the generator and the output (timings are not checked: benchmarks are tools).
    auto r = tp_test::run(tp_test::cli() + " bench-shield --obstacles 1,5 --repeat 2 --rounds 1 --json");
    ASSERT_EQ(r.exit_code, 0) << r.err;
    json j = json::parse(r.out);
    ASSERT_EQ(j["results"].size(), 4u);
    for (const auto& row : j["results"]) {
        if (row["layout"] == "near") {
            EXPECT_GE(row["narrow_phase_tests"].get<int>(), row["obstacles"].get<int>());
        }
        EXPECT_GT(row["us_per_chunk_min"].get<double>(), 0.0);
    }
}

// ---- with a model ----------------------------------------------------------------------------------------------

struct Model {
    std::string dir, gguf, motion_gguf;
    Model() {
        dir = tp_test::temp_dir("shield_model");
        const std::string tok = " --tokenizer " + q(tp_test::source_dir() + "/tests/data/florence2/tokenizer.json") + " --quiet";
        auto r = tp_test::run(tp_test::cli() + " synth --config tiny --seed 5 --out " + q(dir + "/tiny.safetensors"));
        if (r.exit_code != 0) throw std::runtime_error("synth failed: " + r.err);
        gguf = dir + "/tiny.gguf";
        r = tp_test::run(tp_test::cli() + " convert " + q(dir + "/tiny.safetensors") + " --out " + q(gguf) + tok);
        if (r.exit_code != 0) throw std::runtime_error("convert failed: " + r.err);
        tp_test::write_file(dir + "/motion.json", R"({"translation_scale": 0.01, "frame": "tool"})");
        motion_gguf = dir + "/motion.gguf";
        r = tp_test::run(tp_test::cli() + " convert " + q(dir + "/tiny.safetensors") + " --out " + q(motion_gguf) +
                         " --motion " + q(dir + "/motion.json") + tok);
        if (r.exit_code != 0) throw std::runtime_error("convert --motion failed: " + r.err);
    }
};
const Model& model() {
    static Model m;
    return m;
}

TEST(ShieldModel, ConverterStoresTheMotionModel) {
    bool found = false;
    tp::shield::MotionParams d = tp::shield::read_motion_gguf(tp::GGUFReader(model().gguf), &found);
    EXPECT_TRUE(found);
    EXPECT_EQ(d.translation_scale, 0.02);
    EXPECT_EQ(d.rotation_scale, 0.05);
    EXPECT_EQ(d.frame, tp::shield::ActionFrame::World);
    EXPECT_EQ(d.position_index[0], 0);
    EXPECT_EQ(d.orientation_index[2], 5);
    EXPECT_EQ(d.gripper_state_index, 14);
    tp::shield::MotionParams m = tp::shield::read_motion_gguf(tp::GGUFReader(model().motion_gguf));
    EXPECT_EQ(m.translation_scale, 0.01);
    EXPECT_EQ(m.frame, tp::shield::ActionFrame::Tool);
    EXPECT_EQ(m.rotation_scale, 0.05);  // not in the file: the default
    // check-path --model reads it; the command line still wins.
    auto r = check_path("--actions " + q(files().chunk_json) + " --tool sphere:0.01 --json --model " + q(model().motion_gguf));
    ASSERT_EQ(r.exit_code, 0) << r.err;
    EXPECT_EQ(json::parse(r.out)["first_unsafe_step"], 8);
    r = check_path("--actions " + q(files().chunk_json) + " --tool sphere:0.01 --json --translation-scale 0.02 --model " +
                   q(model().motion_gguf));
    EXPECT_EQ(json::parse(r.out)["first_unsafe_step"], 4);
    // A bad motion file stops the conversion, naming it.
    tp_test::write_file(model().dir + "/bad_motion.json", R"({"position_index": [0, 1, 99]})");
    auto c = tp_test::run(tp_test::cli() + " convert " + q(model().dir + "/tiny.safetensors") + " --out " +
                          q(model().dir + "/never.gguf") + " --motion " + q(model().dir + "/bad_motion.json") +
                          " --tokenizer " + q(tp_test::source_dir() + "/tests/data/florence2/tokenizer.json") + " --quiet");
    EXPECT_EQ(c.exit_code, 1);
    EXPECT_NE(c.err.find("position_index[2] = 99"), std::string::npos) << c.err;
    EXPECT_FALSE(tp_test::file_exists(model().dir + "/never.gguf"));
}

std::string run_cmd(const std::string& extra) {
    const std::string demo = tp_test::source_dir() + "/tests/data/demo/";
    return tp_test::cli() + " run " + q(model().gguf) + " --static " + q(demo + "static.png") + " --gripper " +
           q(demo + "gripper.png") + " --instruction 'push the red block' --seed 3 --proprio " + files().proprio + " " +
           extra;
}

TEST(ShieldModel, RunAddsTheShieldObjectAndLine) {
    // A scene whose workspace is a 1 cm box around the start: any motion of a 5 cm sphere leaves it at step 0.
    tp_test::write_file(model().dir + "/tight.json", R"({"workspace": {"min": [-0.01, -0.01, 0.49], "max": [0.01, 0.01, 0.51]}})");
    auto plain = tp_test::run(run_cmd("--json"));
    ASSERT_EQ(plain.exit_code, 0) << plain.err;
    json p = json::parse(plain.out);
    EXPECT_FALSE(p.contains("shield"));

    auto r = tp_test::run(run_cmd("--json --scene " + q(model().dir + "/tight.json") + " --shield-policy stop"));
    ASSERT_EQ(r.exit_code, 0) << r.err;
    json j = json::parse(r.out);
    ASSERT_TRUE(j.contains("shield"));
    EXPECT_EQ(j["actions"], p["actions"]);  // the policy's prediction is kept as it was
    EXPECT_EQ(j["shield"]["policy"], "stop");
    EXPECT_EQ(j["shield"]["first_unsafe_step"], 0);
    EXPECT_EQ(j["shield"]["steps"][0]["outside_workspace"], true);
    for (const auto& row : j["shield"]["actions"]) {
        for (int k = 0; k < 6; ++k) EXPECT_EQ(row[k], 0.0);
        EXPECT_EQ(row[6], -1.0);  // proprio[14]: the current gripper command
    }
    auto t = tp_test::run(run_cmd("--scene " + q(model().dir + "/tight.json")));
    ASSERT_EQ(t.exit_code, 0) << t.err;
    EXPECT_NE(t.out.find("shield (report, 0 obstacles): UNSAFE from step 0: leaves the workspace"), std::string::npos) << t.out;
}

TEST(ShieldModel, RunWithABadSceneStopsBeforeThePolicy) {
    tp_test::write_file(model().dir + "/dup.json", R"({"obstacles": [{"name": "a", "type": "sphere", "radius": 1},
        {"name": "a", "type": "sphere", "radius": 1}]})");
    auto r = tp_test::run(run_cmd("--json --scene " + q(model().dir + "/dup.json")));
    EXPECT_EQ(r.exit_code, 1);
    EXPECT_EQ(r.out, "");
    EXPECT_NE(r.err.find("obstacle 'a' (obstacles[1])"), std::string::npos) << r.err;
}

}  // namespace
