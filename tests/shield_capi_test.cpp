// The safety shield through the C API only (include/thinkproprio.h): scenes, default and model parameters,
// tp_check_chunk's result and in-place policies, status codes and tp_last_error.
#include <gtest/gtest.h>

#include <cmath>
#include <cstring>
#include <string>
#include <thread>
#include <vector>

#include "tests/test_util.h"
#include "thinkproprio.h"

namespace {

std::string q(const std::string& s) { return "'" + s + "'"; }

struct Files {
    std::string dir, scene, bad_scene;
    Files() {
        dir = tp_test::temp_dir("shield_capi");
        scene = dir + "/scene.json";
        // A 1 mm wall at x = 0.1; the workspace ends at z = 0.9.
        tp_test::write_file(scene, R"({"workspace": {"min": [-0.5, -0.5, 0], "max": [0.5, 0.5, 0.9]},
            "obstacles": [{"name": "table", "type": "box", "size": [1, 1, 0.1], "position": [0, 0, -0.05]},
                          {"name": "wall", "type": "box", "size": [0.001, 1, 1], "position": [0.1, 0, 0.5]}]})");
        bad_scene = dir + "/bad.json";
        tp_test::write_file(bad_scene, R"({"obstacles": [{"name": "hull", "type": "convex_hull", "points": [[0,0,0],[1,0,0],[0,1,0]]}]})");
    }
};
const Files& files() {
    static Files f;
    return f;
}

// 10 steps of +x (2 cm each) from x = 0, z = 0.5; the gripper command switches to -1 from step 2.
std::vector<float> chunk() {
    std::vector<float> a;
    for (int t = 0; t < 10; ++t) a.insert(a.end(), {1, 0, 0, 0, 0, 0, t < 2 ? 1.0f : -1.0f});
    return a;
}
const std::vector<double> kProprio = {0, 0, 0.5, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 1};

TEST(ShieldCapi, DefaultParamsAreCalvins) {
    tp_shield_params p = tp_shield_default_params();
    EXPECT_EQ(p.position_index[0], 0);
    EXPECT_EQ(p.position_index[2], 2);
    EXPECT_EQ(p.orientation_index[0], 3);
    EXPECT_EQ(p.translation_scale, 0.02);
    EXPECT_EQ(p.rotation_scale, 0.05);
    EXPECT_EQ(p.frame, TP_FRAME_WORLD);
    EXPECT_EQ(p.action_dim, 7);
    EXPECT_EQ(p.gripper_action_index, 6);
    EXPECT_EQ(p.gripper_state_index, 14);
    EXPECT_EQ(p.tool_shape, TP_TOOL_SPHERE);
    EXPECT_EQ(p.tool_size[0], 0.05);
    EXPECT_EQ(p.check_swept, 1);
    EXPECT_EQ(p.policy, TP_SHIELD_REPORT);
}

TEST(ShieldCapi, SceneLoadAndNames) {
    tp_scene* s = nullptr;
    ASSERT_EQ(tp_scene_load(files().scene.c_str(), &s), TP_OK) << tp_last_error(nullptr);
    EXPECT_EQ(tp_scene_n_obstacles(s), 2);
    EXPECT_STREQ(tp_scene_obstacle_name(s, 1), "wall");
    EXPECT_EQ(tp_scene_obstacle_name(s, 2), nullptr);
    EXPECT_EQ(tp_scene_obstacle_name(s, -1), nullptr);
    tp_scene_free(s);

    tp_scene* bad = reinterpret_cast<tp_scene*>(0x1);
    EXPECT_EQ(tp_scene_load(files().bad_scene.c_str(), &bad), TP_ERR_INPUT);
    EXPECT_EQ(bad, nullptr);
    const std::string err = tp_last_error(nullptr);
    EXPECT_NE(err.find("bad.json"), std::string::npos) << err;
    EXPECT_NE(err.find("obstacle 'hull'"), std::string::npos) << err;
    EXPECT_NE(err.find("'points'"), std::string::npos) << err;
    EXPECT_EQ(tp_scene_load(nullptr, &bad), TP_ERR_INVALID_ARGUMENT);
    EXPECT_EQ(tp_scene_load("/nonexistent.json", &bad), TP_ERR_INPUT);
    tp_scene_free(nullptr);
}

TEST(ShieldCapi, CheckChunkReportsAndTruncatesInPlace) {
    tp_scene* s = nullptr;
    ASSERT_EQ(tp_scene_load(files().scene.c_str(), &s), TP_OK);
    tp_shield_params p = tp_shield_default_params();
    p.tool_size[0] = 0.01;  // sphere r = 1 cm: pose t at x = 0.02 (t + 1) meets the wall at step 4
    std::vector<float> a = chunk();
    tp_shield_result r;
    ASSERT_EQ(tp_check_chunk(s, kProprio.data(), 15, a.data(), a.size(), p, &r), TP_OK) << tp_last_error(nullptr);
    EXPECT_EQ(r.n_steps, 10);
    EXPECT_EQ(r.safe, 0);
    EXPECT_EQ(r.first_unsafe_step, 4);
    EXPECT_EQ(r.modified, 0);
    EXPECT_EQ(a, chunk());  // report never changes the chunk
    EXPECT_EQ(r.steps[3].flags, 0);
    EXPECT_EQ(r.steps[4].flags, TP_STEP_COLLISION);
    EXPECT_EQ(r.steps[5].flags, TP_STEP_COLLISION | TP_STEP_SWEPT_ONLY);
    EXPECT_STREQ(tp_scene_obstacle_name(s, r.steps[4].obstacle), "wall");
    EXPECT_EQ(r.steps[4].n_obstacles, 1);
    EXPECT_NEAR(r.steps[4].depth, 0.0105, 1e-9);  // sphere centre at x = 0.1: half the wall + the radius
    EXPECT_NEAR(std::fabs(r.steps[4].direction[0]), 1.0, 1e-12);
    EXPECT_NEAR(r.steps[4].position[0], 0.10, 1e-7);
    EXPECT_NEAR(r.steps[4].position[2], 0.5, 0);
    EXPECT_EQ(r.steps[4].obstacle, 1);

    p.policy = TP_SHIELD_TRUNCATE;
    ASSERT_EQ(tp_check_chunk(s, kProprio.data(), 15, a.data(), a.size(), p, &r), TP_OK);
    EXPECT_EQ(r.modified, 1);
    for (int t = 0; t < 10; ++t) {
        EXPECT_EQ(a[t * 7], t < 4 ? 1.0f : 0.0f) << t;
        EXPECT_EQ(a[t * 7 + 6], t < 2 ? 1.0f : -1.0f) << t;  // step 3's command (-1) held from step 4 on
    }
    // Checking the truncated chunk again: safe, and not modified.
    ASSERT_EQ(tp_check_chunk(s, kProprio.data(), 15, a.data(), a.size(), p, &r), TP_OK);
    EXPECT_EQ(r.safe, 1);
    EXPECT_EQ(r.first_unsafe_step, -1);
    EXPECT_EQ(r.modified, 0);

    // Upwards past the workspace top (z = 0.9): tool frame not needed, world z.
    std::vector<float> up;
    for (int t = 0; t < 10; ++t) up.insert(up.end(), {0, 0, 1, 0, 0, 0, 1});
    std::vector<double> high = kProprio;
    high[2] = 0.76;  // pose t at z = 0.76 + 0.02 (t + 1), the sphere's top 0.05 higher: outside from step 4 by 1 cm
    p = tp_shield_default_params();
    p.policy = TP_SHIELD_STOP;
    ASSERT_EQ(tp_check_chunk(s, high.data(), 15, up.data(), up.size(), p, &r), TP_OK);
    EXPECT_EQ(r.first_unsafe_step, 4);
    EXPECT_EQ(r.steps[4].flags, TP_STEP_OUTSIDE_WORKSPACE);
    EXPECT_NEAR(r.steps[4].workspace_excess, 0.01, 1e-9);
    for (int t = 0; t < 10; ++t) {
        EXPECT_EQ(up[t * 7 + 2], 0.0f);
        EXPECT_EQ(up[t * 7 + 6], 1.0f);  // proprio[14]
    }
    tp_scene_free(s);
}

TEST(ShieldCapi, BadArgumentsAndInputsHaveTheirStatus) {
    tp_scene* s = nullptr;
    ASSERT_EQ(tp_scene_load(files().scene.c_str(), &s), TP_OK);
    tp_shield_params p = tp_shield_default_params();
    std::vector<float> a = chunk();
    tp_shield_result r;
    auto check = [&](tp_shield_params pp, const double* q, int nq, size_t n) {
        return tp_check_chunk(s, q, nq, a.data(), n, pp, &r);
    };
    EXPECT_EQ(tp_check_chunk(nullptr, kProprio.data(), 15, a.data(), a.size(), p, &r), TP_ERR_INVALID_ARGUMENT);
    EXPECT_EQ(tp_check_chunk(s, kProprio.data(), 15, nullptr, a.size(), p, &r), TP_ERR_INVALID_ARGUMENT);
    EXPECT_EQ(tp_check_chunk(s, kProprio.data(), 15, a.data(), a.size(), p, nullptr), TP_ERR_INVALID_ARGUMENT);
    EXPECT_EQ(check(p, kProprio.data(), 15, a.size() - 1), TP_ERR_INVALID_ARGUMENT);
    EXPECT_NE(std::string(tp_last_error(nullptr)).find("n_actions = 69"), std::string::npos) << tp_last_error(nullptr);
    EXPECT_EQ(check(p, kProprio.data(), 15, 0), TP_ERR_INVALID_ARGUMENT);
    tp_shield_params bad = p;
    bad.policy = static_cast<tp_shield_policy>(7);
    EXPECT_EQ(check(bad, kProprio.data(), 15, a.size()), TP_ERR_INVALID_ARGUMENT);
    EXPECT_NE(std::string(tp_last_error(nullptr)).find("params.policy = 7"), std::string::npos) << tp_last_error(nullptr);
    bad = p;
    bad.tool_size[0] = -1;
    EXPECT_EQ(check(bad, kProprio.data(), 15, a.size()), TP_ERR_INVALID_ARGUMENT);
    EXPECT_NE(std::string(tp_last_error(nullptr)).find("tool radius"), std::string::npos) << tp_last_error(nullptr);
    bad = p;
    bad.tool_shape = TP_TOOL_BOX;  // sizes 0.05, 0, 0
    EXPECT_EQ(check(bad, kProprio.data(), 15, a.size()), TP_ERR_INVALID_ARGUMENT);
    bad = p;
    bad.action_dim = 5;
    EXPECT_EQ(check(bad, kProprio.data(), 15, a.size()), TP_ERR_INVALID_ARGUMENT);
    // The default mapping needs proprio[14]: a 9-value vector is an argument error naming the index.
    EXPECT_EQ(check(p, kProprio.data(), 9, a.size()), TP_ERR_INVALID_ARGUMENT);
    EXPECT_NE(std::string(tp_last_error(nullptr)).find("gripper_state_index = 14"), std::string::npos) << tp_last_error(nullptr);
    // NaN in the state or the chunk: input errors naming the index; the chunk is left as it was.
    std::vector<double> nan_q = kProprio;
    nan_q[1] = NAN;
    EXPECT_EQ(check(p, nan_q.data(), 15, a.size()), TP_ERR_INPUT);
    EXPECT_NE(std::string(tp_last_error(nullptr)).find("proprio[1]"), std::string::npos) << tp_last_error(nullptr);
    a[3 * 7 + 4] = NAN;
    p.policy = TP_SHIELD_STOP;
    EXPECT_EQ(check(p, kProprio.data(), 15, a.size()), TP_ERR_INPUT);
    EXPECT_NE(std::string(tp_last_error(nullptr)).find("actions[3][4]"), std::string::npos) << tp_last_error(nullptr);
    EXPECT_EQ(a[0], 1.0f);
    tp_scene_free(s);
}

TEST(ShieldCapi, OneSceneSharedBetweenThreads) {
    // include/thinkproprio.h: a scene is read-only after loading and may be shared between threads, and errors are
    // the calling thread's. Reference results one at a time, then four threads checking the same scene at once (one
    // of them also failing on NaN in between) must reproduce them byte for byte.
    tp_scene* s = nullptr;
    ASSERT_EQ(tp_scene_load(files().scene.c_str(), &s), TP_OK);
    tp_shield_params p = tp_shield_default_params();
    p.tool_size[0] = 0.01;
    p.policy = TP_SHIELD_TRUNCATE;
    constexpr int kCases = 6;
    auto start = [](int c) {  // cases 0-2 meet the wall at different steps, 3-5 stay clear of it (y = 0.7 is outside
        std::vector<double> q = kProprio;  // the workspace instead, from step 0)
        q[0] = -0.02 * c;
        if (c >= 3) q[1] = 0.7;
        return q;
    };
    std::vector<tp_shield_result> want(kCases);
    std::vector<std::vector<float>> want_actions(kCases);
    for (int c = 0; c < kCases; ++c) {
        want_actions[c] = chunk();
        ASSERT_EQ(tp_check_chunk(s, start(c).data(), 15, want_actions[c].data(), 70, p, &want[c]), TP_OK);
    }
    EXPECT_EQ(want[0].first_unsafe_step, 4);
    EXPECT_EQ(want[1].first_unsafe_step, 5);
    EXPECT_EQ(want[2].first_unsafe_step, 6);
    EXPECT_EQ(want[3].first_unsafe_step, 0);
    std::vector<int> mismatches(4, 0);
    std::vector<std::string> errors(4);
    int n_logged = 0;  // the log callback runs under the library's lock
    tp_set_log_callback([](int level, const char*, void* n) { *static_cast<int*>(n) += level == 2; }, &n_logged);
    std::vector<std::thread> threads;
    for (int w = 0; w < 4; ++w)
        threads.emplace_back([&, w] {
            for (int round = 0; round < 50; ++round)
                for (int c = 0; c < kCases; ++c) {
                    std::vector<float> a = chunk();
                    tp_shield_result r;
                    std::memset(&r, 0xff, sizeof r);
                    const tp_status st = tp_check_chunk(s, start(c).data(), 15, a.data(), a.size(), p, &r);
                    mismatches[w] += st != TP_OK || std::memcmp(&r, &want[c], sizeof r) != 0 || a != want_actions[c];
                    if (w == 0) {
                        std::vector<double> nan_q = start(c);
                        nan_q[1] = NAN;
                        mismatches[w] += tp_check_chunk(s, nan_q.data(), 15, a.data(), a.size(), p, &r) != TP_ERR_INPUT;
                    }
                }
            errors[w] = tp_last_error(nullptr);
        });
    for (std::thread& t : threads) t.join();
    tp_set_log_callback(nullptr, nullptr);
    EXPECT_EQ(n_logged, 50 * kCases);
    for (int w = 0; w < 4; ++w) EXPECT_EQ(mismatches[w], 0) << "thread " << w;
    EXPECT_NE(errors[0].find("proprio[1]"), std::string::npos) << errors[0];
    for (int w = 1; w < 4; ++w) EXPECT_EQ(errors[w], "") << "thread " << w << " sees another thread's error";
    tp_scene_free(s);
}

TEST(ShieldCapi, ModelParamsComeFromTheMetadata) {
    const std::string dir = tp_test::temp_dir("shield_capi_model");
    auto r = tp_test::run(tp_test::cli() + " synth --config tiny --seed 4 --out " + q(dir + "/t.safetensors"));
    ASSERT_EQ(r.exit_code, 0) << r.err;
    tp_test::write_file(dir + "/motion.json", R"({"rotation_scale": 0.1, "frame": "tool", "gripper_state_index": null})");
    r = tp_test::run(tp_test::cli() + " convert " + q(dir + "/t.safetensors") + " --out " + q(dir + "/t.gguf") +
                     " --motion " + q(dir + "/motion.json") + " --quiet --tokenizer " +
                     q(tp_test::source_dir() + "/tests/data/florence2/tokenizer.json"));
    ASSERT_EQ(r.exit_code, 0) << r.err;
    tp_model* m = nullptr;
    ASSERT_EQ(tp_model_load((dir + "/t.gguf").c_str(), tp_model_default_params(), &m), TP_OK) << tp_last_error(nullptr);
    tp_shield_params p = tp_shield_default_params();
    p.tool_size[0] = 0.02;
    ASSERT_EQ(tp_model_shield_params(m, &p), TP_OK);
    EXPECT_EQ(p.rotation_scale, 0.1);
    EXPECT_EQ(p.frame, TP_FRAME_TOOL);
    EXPECT_EQ(p.gripper_state_index, -1);
    EXPECT_EQ(p.translation_scale, 0.02);
    EXPECT_EQ(p.tool_size[0], 0.02);  // the tool is not part of the model
    EXPECT_EQ(tp_model_shield_params(nullptr, &p), TP_ERR_INVALID_ARGUMENT);
    tp_model_free(m);
}

}  // namespace
