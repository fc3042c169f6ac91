// Safety shield (shield/): analytic collision cases with known answers, the motion model, the swept-volume bound,
// the policies, GGUF metadata and bad scene files.
#include <gtest/gtest.h>

#include <cmath>
#include <random>

#include "formats/gguf.h"
#include "shield/collide.h"
#include "shield/report.h"
#include "shield/scene.h"
#include "shield/shield.h"
#include "tests/test_expect.h"
#include "tests/test_util.h"

namespace {

using namespace tp::shield;
using tp_test::expect_error;

constexpr double kPi = 3.14159265358979323846;

// A CALVIN-layout proprio vector (15 values) with the tool at `pos`, Euler angles `euler`, gripper command `grip`.
std::vector<double> proprio_at(Vec3 pos, Vec3 euler = {}, double grip = 1.0) {
    std::vector<double> q(15, 0.0);
    for (int k = 0; k < 3; ++k) q[k] = pos[k], q[3 + k] = euler[k];
    q[14] = grip;
    return q;
}

// n_steps rows of [dx dy dz da db dc gripper].
std::vector<float> chunk(int n_steps, std::vector<float> row) {
    std::vector<float> a;
    for (int t = 0; t < n_steps; ++t) a.insert(a.end(), row.begin(), row.end());
    return a;
}

ChunkVerdict check(const Scene& s, const ShieldParams& p, const std::vector<double>& q, const std::vector<float>& a) {
    return check_chunk(s, p, q.data(), static_cast<int>(q.size()), a.data(), static_cast<int>(a.size() / 7), 7);
}

Scene scene_of(const std::string& json) { return parse_scene(json, "test.json"); }

ShieldParams with_tool(Shape tool) {
    ShieldParams p;
    p.tool = tool;
    return p;
}

const std::vector<float> kStill = chunk(1, {0, 0, 0, 0, 0, 0, 1});

// ---- analytic collision cases --------------------------------------------------------------------------------

TEST(Shield, DisjointBoxesAreClear) {
    // Unit box at the origin; the tool, a unit box, 1 um beyond face contact.
    Scene s = scene_of(R"({"obstacles": [{"name": "block", "type": "box", "size": [1, 1, 1]}]})");
    ChunkVerdict v = check(s, with_tool(Shape::box({0.5, 0.5, 0.5})), proprio_at({1.0 + 1e-6, 0.1, 0}), kStill);
    EXPECT_TRUE(v.safe());
    EXPECT_FALSE(v.steps[0].collision);
}

TEST(Shield, TouchingBoxesCollideWithZeroDepth) {
    Scene s = scene_of(R"({"obstacles": [{"name": "block", "type": "box", "size": [1, 1, 1]}]})");
    ChunkVerdict v = check(s, with_tool(Shape::box({0.5, 0.5, 0.5})), proprio_at({1.0, 0.1, 0}), kStill);
    ASSERT_FALSE(v.safe());
    EXPECT_TRUE(v.steps[0].collision);
    EXPECT_EQ(v.steps[0].obstacle, 0);
    EXPECT_NEAR(v.steps[0].contact.depth, 0.0, 1e-12);
    EXPECT_NEAR(v.steps[0].contact.direction.x, 1.0, 1e-12);  // the face normal that separates them
}

TEST(Shield, OverlappingBoxesDepthAndDirection) {
    Scene s = scene_of(R"({"obstacles": [{"name": "block", "type": "box", "size": [1, 1, 1]}]})");
    ChunkVerdict v = check(s, with_tool(Shape::box({0.5, 0.5, 0.5})), proprio_at({0.8, 0.1, 0}), kStill);
    ASSERT_TRUE(v.steps[0].collision);
    EXPECT_NEAR(v.steps[0].contact.depth, 0.2, 1e-9);
    EXPECT_NEAR(v.steps[0].contact.direction.x, 1.0, 1e-9);  // move the tool +x to separate
}

TEST(Shield, SphereIntoBoxAtKnownDepth) {
    // Sphere r = 0.1 whose centre is 0.1 - d above the box's top face (z = 0.5), well inside the face's extent.
    Scene s = scene_of(R"({"obstacles": [{"name": "table", "type": "box", "size": [1, 1, 1]}]})");
    for (double d : {0.001, 0.0123, 0.05}) {
        ChunkVerdict v = check(s, with_tool(Shape::sphere(0.1)), proprio_at({0.2, 0.3, 0.5 + 0.1 - d}), kStill);
        ASSERT_TRUE(v.steps[0].collision) << d;
        EXPECT_FALSE(v.steps[0].swept_only);
        EXPECT_NEAR(v.steps[0].contact.depth, d, 1e-7) << d;
        EXPECT_NEAR(v.steps[0].contact.direction.z, 1.0, 1e-6) << d;
    }
}

TEST(Shield, MprDepthNeverUnderstatesTheTrueDepth) {
    // Sphere r = 0.1 against the unit box at random centres near its surface, where the true penetration depth is
    // known: r - |c - clamp(c)| outside the box, r + (distance to the nearest face) inside. MPR's depth is the
    // distance to a supporting plane of the Minkowski difference, so it is >= the true depth (up to its tolerance),
    // and equal for shallow face contacts.
    Scene s = scene_of(R"({"obstacles": [{"name": "block", "type": "box", "size": [1, 1, 1]}]})");
    ShieldParams p = with_tool(Shape::sphere(0.1));
    std::mt19937_64 rng(3);
    std::uniform_real_distribution<double> U(-0.62, 0.62);
    int n_hits = 0, n_exact = 0;
    for (int i = 0; i < 2000; ++i) {
        const Vec3 c{U(rng), U(rng), U(rng)};
        double out2 = 0, inner = 1e9;
        bool inside = true;
        for (int k = 0; k < 3; ++k) {
            const double e = std::fabs(c[k]) - 0.5;
            if (e > 0) out2 += e * e, inside = false;
            inner = std::min(inner, -e);
        }
        const double truth = inside ? 0.1 + inner : 0.1 - std::sqrt(out2);
        ChunkVerdict v = check(s, p, proprio_at(c), kStill);
        if (truth < -1e-9) {
            EXPECT_FALSE(v.steps[0].collision) << c.x << " " << c.y << " " << c.z;
            continue;
        }
        if (truth < 1e-9) continue;  // grazing: either answer is acceptable
        ASSERT_TRUE(v.steps[0].collision) << c.x << " " << c.y << " " << c.z;
        ++n_hits;
        EXPECT_GE(v.steps[0].contact.depth, truth - 1e-8) << c.x << " " << c.y << " " << c.z;
        n_exact += std::fabs(v.steps[0].contact.depth - truth) < 1e-7;
    }
    EXPECT_GT(n_hits, 300);
    EXPECT_GT(n_exact, n_hits / 2);
}

TEST(Shield, DepthInsideAThinWallIsTheWayOut) {
    // A sphere r = 5 cm centred in a 1 mm wall: the two centres coincide, so MPR's own search direction is
    // arbitrary (it reported 0.71 m here); the axis candidates give the true depth 0.05 + 0.0005 along x.
    Scene s = scene_of(R"({"obstacles": [{"name": "wall", "type": "box", "size": [0.001, 1, 1], "position": [0.1, 0, 0.5]}]})");
    ChunkVerdict v = check(s, with_tool(Shape::sphere(0.05)), proprio_at({0.1, 0, 0.5}), kStill);
    ASSERT_TRUE(v.steps[0].collision);
    EXPECT_NEAR(v.steps[0].contact.depth, 0.0505, 1e-12);
    EXPECT_NEAR(std::fabs(v.steps[0].contact.direction.x), 1.0, 1e-12);
    // Moving by depth along direction leaves them touching, not overlapping.
    const Vec3 out = v.steps[0].contact.depth * v.steps[0].contact.direction;
    EXPECT_FALSE(check(s, with_tool(Shape::sphere(0.05)), proprio_at(Vec3{0.1, 0, 0.5} + 1.000001 * out), kStill).steps[0].collision);
}

TEST(Shield, CapsulePassesJustBesideCylinder) {
    // Vertical cylinder r = 0.05 at the origin; a vertical capsule tool r = 0.02 moves along x at height 0, from
    // x = -0.1 in 10 steps of 0.02 m. Centre distance to clear: 0.07.
    Scene s = scene_of(R"({"obstacles": [{"name": "post", "type": "cylinder", "radius": 0.05, "height": 0.4}]})");
    ShieldParams p = with_tool(Shape::capsule(0.02, 0.05));
    const auto a = chunk(10, {1, 0, 0, 0, 0, 0, 1});
    ChunkVerdict beside = check(s, p, proprio_at({-0.1, 0.07 + 0.001, 0}), a);
    EXPECT_TRUE(beside.safe());
    // 1 mm closer than contact: pose 4 (x = 0) penetrates by 1 mm along y; the sweep of step 5 (x 0 -> 0.02)
    // still meets it although pose 5 (|x| = 0.02 > sqrt(0.07^2 - 0.069^2) = 0.0118) does not.
    ChunkVerdict into = check(s, p, proprio_at({-0.1, 0.07 - 0.001, 0}), a);
    ASSERT_FALSE(into.safe());
    EXPECT_EQ(into.first_unsafe, 4);
    EXPECT_FALSE(into.steps[4].swept_only);
    EXPECT_NEAR(into.steps[4].contact.depth, 0.001, 1e-7);
    EXPECT_NEAR(into.steps[4].contact.direction.y, 1.0, 1e-6);
    EXPECT_TRUE(into.steps[5].collision);
    EXPECT_TRUE(into.steps[5].swept_only);
    EXPECT_FALSE(into.steps[6].collision);
    EXPECT_FALSE(into.steps[3].collision);
}

TEST(Shield, FastMoveThroughThinWallCaughtOnlyBySweep) {
    // A 1 mm wall at x = 0; a sphere r = 1 cm jumps from x = -5 cm to +5 cm in one step (10 cm per unit).
    Scene s = scene_of(R"({"obstacles": [{"name": "wall", "type": "box", "size": [0.001, 1, 1]}]})");
    ShieldParams p = with_tool(Shape::sphere(0.01));
    p.motion.translation_scale = 0.1;
    const auto a = chunk(1, {1, 0, 0, 0, 0, 0, 1});
    p.check_swept = false;
    EXPECT_TRUE(check(s, p, proprio_at({-0.05, 0, 0}), a).safe());
    p.check_swept = true;
    ChunkVerdict v = check(s, p, proprio_at({-0.05, 0, 0}), a);
    ASSERT_FALSE(v.safe());
    EXPECT_EQ(v.first_unsafe, 0);
    EXPECT_TRUE(v.steps[0].swept_only);
    EXPECT_EQ(s.obstacles[v.steps[0].obstacle].name, "wall");
}

TEST(Shield, PathLeavesWorkspaceAtKnownStep) {
    // Sphere r = 1 cm moving +2 cm per step from x = 0; the workspace ends at x = 0.1: pose t reaches
    // 0.02 (t + 1) + 0.01, outside first at t = 4 by 1 cm.
    Scene s = scene_of(R"({"workspace": {"min": [-0.1, -0.1, -0.1], "max": [0.1, 0.1, 0.1]}})");
    ChunkVerdict v = check(s, with_tool(Shape::sphere(0.01)), proprio_at({0, 0, 0}), chunk(10, {1, 0, 0, 0, 0, 0, 1}));
    EXPECT_EQ(v.first_unsafe, 4);
    EXPECT_FALSE(v.steps[3].outside_workspace);
    EXPECT_TRUE(v.steps[4].outside_workspace);
    EXPECT_NEAR(v.steps[4].workspace_excess, 0.01, 1e-12);
    EXPECT_FALSE(v.steps[4].collision);
}

TEST(Shield, RotatedToolBoxChangesVerdict) {
    // A tool box 20 cm long along its x axis, at the origin; an obstacle box spans x = 0.08 .. 0.18.
    Scene s = scene_of(R"({"obstacles": [{"name": "bin", "type": "box", "size": [0.1, 0.1, 0.1], "position": [0.13, 0, 0]}]})");
    ShieldParams p = with_tool(Shape::box({0.1, 0.01, 0.01}));
    ChunkVerdict straight = check(s, p, proprio_at({0, 0, 0}), kStill);
    ASSERT_TRUE(straight.steps[0].collision);
    EXPECT_NEAR(straight.steps[0].contact.depth, 0.02, 1e-9);
    // Turned 90 degrees about z (proprio yaw), the box lies along y and reaches only x = 0.01.
    EXPECT_TRUE(check(s, p, proprio_at({0, 0, 0}, {0, 0, kPi / 2}), kStill).safe());
    // Rotated about x instead, the long axis stays on x: still a collision.
    EXPECT_FALSE(check(s, p, proprio_at({0, 0, 0}, {kPi / 2, 0, 0}), kStill).safe());
}

TEST(Shield, ObstacleRotationAndShapesFromScene) {
    // A box 1 x 0.1 x 0.1 turned 90 degrees about z lies along y: its AABB and the collision follow.
    Scene s = scene_of(R"({"obstacles": [
        {"name": "beam", "type": "box", "size": [1, 0.1, 0.1], "rotation": [0, 0, 1.5707963267948966]},
        {"name": "ball", "type": "sphere", "radius": 0.1, "position": [2, 0, 0]},
        {"name": "rod", "type": "capsule", "radius": 0.05, "length": 0.4, "position": [0, 2, 0]},
        {"name": "tet", "type": "convex_hull", "points": [[0,0,0],[0.1,0,0],[0,0.1,0],[0,0,0.1]], "position": [0, 0, 2]}]})");
    ASSERT_EQ(s.obstacles.size(), 4u);
    EXPECT_NEAR(s.obstacles[0].aabb.max.y, 0.5, 1e-12);
    EXPECT_NEAR(s.obstacles[0].aabb.max.x, 0.05, 1e-12);
    EXPECT_NEAR(s.obstacles[2].aabb.max.z, 0.25, 1e-12);  // half length + radius
    EXPECT_NEAR(s.obstacles[3].aabb.min.z, 2.0, 1e-12);
    ShieldParams p = with_tool(Shape::sphere(0.02));
    EXPECT_FALSE(check(s, p, proprio_at({0, 0.45, 0}), kStill).safe());  // inside the turned beam
    EXPECT_TRUE(check(s, p, proprio_at({0.45, 0, 0}), kStill).safe());   // where the unturned beam would be
    ChunkVerdict v = check(s, p, proprio_at({0.02, 0.02, 2.02}), kStill);
    ASSERT_TRUE(v.steps[0].collision);
    EXPECT_EQ(s.obstacles[v.steps[0].obstacle].name, "tet");
    EXPECT_FALSE(check(s, p, proprio_at({0, 2, 0.22}), kStill).safe());  // within the capsule's end cap
    EXPECT_TRUE(check(s, p, proprio_at({0, 2, 0.28}), kStill).safe());
}

TEST(Shield, DeepestObstacleIsReported) {
    Scene s = scene_of(R"({"obstacles": [
        {"name": "shallow", "type": "box", "size": [1, 1, 1], "position": [0, 0, -0.5]},
        {"name": "deep", "type": "box", "size": [0.2, 0.2, 0.2], "position": [0, 0, 0.05]}]})");
    ChunkVerdict v = check(s, with_tool(Shape::sphere(0.01)), proprio_at({0, 0, 0.005}), kStill);
    ASSERT_TRUE(v.steps[0].collision);
    EXPECT_EQ(v.steps[0].n_obstacles, 2);
    EXPECT_EQ(s.obstacles[v.steps[0].obstacle].name, "deep");
}

TEST(Shield, ClearanceGrowsTheTool) {
    Scene s = scene_of(R"({"obstacles": [{"name": "block", "type": "box", "size": [1, 1, 1]}]})");
    ShieldParams p = with_tool(Shape::sphere(0.1));
    const auto q = proprio_at({0, 0, 0.5 + 0.1 + 0.004});  // 4 mm above the face
    EXPECT_TRUE(check(s, p, q, kStill).safe());
    p.clearance = 0.005;
    ChunkVerdict v = check(s, p, q, kStill);
    ASSERT_FALSE(v.safe());
    EXPECT_NEAR(v.steps[0].contact.depth, 0.001, 1e-7);
}

TEST(Shield, ToolOffsetIsInTheToolFrame) {
    // The tool sphere sits 0.1 m along tool z; pointing the tool down (roll pi) puts it 0.1 m below the TCP.
    Scene s = scene_of(R"({"obstacles": [{"name": "table", "type": "box", "size": [1, 1, 0.5], "position": [0, 0, -0.25]}]})");
    ShieldParams p = with_tool(Shape::sphere(0.02));
    p.tool_offset = {0, 0, 0.1};
    EXPECT_TRUE(check(s, p, proprio_at({0, 0, 0.05}), kStill).safe());
    ChunkVerdict v = check(s, p, proprio_at({0, 0, 0.05}, {kPi, 0, 0}), kStill);
    ASSERT_FALSE(v.safe());
    EXPECT_NEAR(v.steps[0].contact.depth, 0.07, 1e-7);  // sphere bottom at 0.05 - 0.1 - 0.02 = -0.07
}

// ---- motion model ---------------------------------------------------------------------------------------------

TEST(ShieldMotion, WorldFrameAddsScaledDeltasAndEulerAngles) {
    MotionParams m;
    const auto q = proprio_at({0.1, 0.2, 0.3}, {0.1, -0.2, 0.3});
    const auto a = chunk(10, {0.5, -1, 0.25, 1, 0, -0.5, 1});
    PosePath path = integrate_chunk(m, q.data(), 15, a.data(), 10, 7);
    ASSERT_EQ(path.poses.size(), 10u);
    for (int t = 0; t < 10; ++t) {
        const double n = t + 1;
        EXPECT_NEAR(path.poses[t].position.x, 0.1 + n * 0.5 * 0.02, 1e-15);
        EXPECT_NEAR(path.poses[t].position.y, 0.2 - n * 0.02, 1e-15);
        EXPECT_NEAR(path.poses[t].position.z, 0.3 + n * 0.25 * 0.02, 1e-15);
        const Vec3 e = euler_from_rotation(path.poses[t].rotation);
        EXPECT_NEAR(e.x, 0.1 + n * 0.05, 1e-12);
        EXPECT_NEAR(e.y, -0.2, 1e-12);
        EXPECT_NEAR(e.z, 0.3 - n * 0.025, 1e-12);
    }
}

TEST(ShieldMotion, ToolFrameMovesAlongTheCurrentAxes) {
    MotionParams m;
    m.frame = ActionFrame::Tool;
    // Yawed 90 degrees: tool x is world y. Two steps of +1 in x: +0.04 m in world y.
    const auto q = proprio_at({0, 0, 0}, {0, 0, kPi / 2});
    const auto a = chunk(2, {1, 0, 0, 0, 0, 0, 1});
    PosePath path = integrate_chunk(m, q.data(), 15, a.data(), 2, 7);
    EXPECT_NEAR(path.poses[1].position.x, 0.0, 1e-15);
    EXPECT_NEAR(path.poses[1].position.y, 0.04, 1e-15);
    // A tool-frame roll composes on the right: R = Rz(pi/2) * Rx(0.05).
    const auto r = chunk(1, {0, 0, 0, 1, 0, 0, 1});
    PosePath turned = integrate_chunk(m, q.data(), 15, r.data(), 1, 7);
    const Mat3 want = rotation_from_euler({0, 0, kPi / 2}) * rotation_from_euler({0.05, 0, 0});
    EXPECT_NEAR(rotation_angle(turned.poses[0].rotation, want), 0.0, 1e-12);
}

TEST(ShieldMotion, IndexMappingAndScalesAreConfigurable) {
    MotionParams m;
    m.position_index[0] = 4, m.position_index[1] = 5, m.position_index[2] = 6;
    m.orientation_index[0] = m.orientation_index[1] = m.orientation_index[2] = -1;  // identity start orientation
    m.translation_scale = 0.01;
    m.gripper_state_index = -1;
    const std::vector<double> q = {9, 9, 9, 9, 1, 2, 3};
    const auto a = chunk(1, {1, 1, 1, 1, 1, 1, 1});
    PosePath path = integrate_chunk(m, q.data(), 7, a.data(), 1, 7);
    EXPECT_NEAR(path.start.position.x, 1, 0);
    EXPECT_NEAR(path.start.position.z, 3, 0);
    EXPECT_NEAR(path.poses[0].position.y, 2.01, 1e-15);
    EXPECT_NEAR(rotation_angle(path.start.rotation, Mat3{}), 0.0, 0);
}

TEST(ShieldMotion, BadInputsNameTheIndex) {
    MotionParams m;
    auto q = proprio_at({0, 0, 0});
    auto a = chunk(2, {0, 0, 0, 0, 0, 0, 1});
    q[4] = std::nan("");
    expect_error([&] { integrate_chunk(m, q.data(), 15, a.data(), 2, 7); }, {"proprio[4]", "not finite"});
    q[4] = 0;
    a[7 + 2] = INFINITY;
    expect_error([&] { integrate_chunk(m, q.data(), 15, a.data(), 2, 7); }, {"actions[1][2]", "not finite"});
    expect_error([&] { integrate_chunk(m, q.data(), 5, a.data(), 2, 7); }, {"orientation_index[2] = 5", "out of range"});
    m.translation_scale = -1;
    expect_error([&] { integrate_chunk(m, q.data(), 15, a.data(), 2, 7); }, {"translation_scale"});
}

TEST(ShieldMotion, GgufMetadataRoundTripsAndDefaultsWhenAbsent) {
    const std::string dir = tp_test::temp_dir("shield_gguf");
    MotionParams m;
    m.position_index[0] = 7;
    m.orientation_index[0] = m.orientation_index[1] = m.orientation_index[2] = -1;
    m.translation_scale = 0.03;
    m.rotation_scale = 0.07;
    m.frame = ActionFrame::Tool;
    m.gripper_state_index = -1;
    tp::GGUFWriter w;
    write_motion_gguf(w, m);
    w.write(dir + "/m.gguf");
    bool found = false;
    MotionParams r = read_motion_gguf(tp::GGUFReader(dir + "/m.gguf"), &found);
    EXPECT_TRUE(found);
    EXPECT_EQ(r.position_index[0], 7);
    EXPECT_EQ(r.orientation_index[2], -1);
    EXPECT_EQ(r.translation_scale, 0.03);
    EXPECT_EQ(r.rotation_scale, 0.07);
    EXPECT_EQ(r.frame, ActionFrame::Tool);
    EXPECT_EQ(r.gripper_action_index, 6);
    EXPECT_EQ(r.gripper_state_index, -1);

    tp::GGUFWriter empty;
    empty.write(dir + "/old.gguf");
    MotionParams d = read_motion_gguf(tp::GGUFReader(dir + "/old.gguf"), &found);
    EXPECT_FALSE(found);
    EXPECT_EQ(d.translation_scale, 0.02);
    EXPECT_EQ(d.rotation_scale, 0.05);

    tp::GGUFWriter partial;
    partial.set("thinkproprio.motion.frame", tp::GGUFValue::str("world"));
    partial.write(dir + "/partial.gguf");
    expect_error([&] { read_motion_gguf(tp::GGUFReader(dir + "/partial.gguf")); },
                 {"partial.gguf", "thinkproprio.motion.position_index", "missing"});
}

TEST(ShieldMotion, JsonOverridesSomeFieldsAndRejectsTheRest) {
    MotionParams m = motion_from_json_text(
        R"({"position_index": [8, 9, 10], "orientation_index": null, "frame": "tool", "gripper_state_index": null})", "m.json");
    EXPECT_EQ(m.position_index[2], 10);
    EXPECT_EQ(m.orientation_index[0], -1);
    EXPECT_EQ(m.frame, ActionFrame::Tool);
    EXPECT_EQ(m.gripper_state_index, -1);
    EXPECT_EQ(m.translation_scale, 0.02);  // untouched
    expect_error([] { motion_from_json_text(R"({"scale": 1})", "m.json"); }, {"m.json", "unknown key 'scale'"});
    expect_error([] { motion_from_json_text(R"({"position_index": [0, 1]})", "m.json"); }, {"m.json", "position_index"});
    expect_error([] { motion_from_json_text(R"({"rotation_scale": 0})", "m.json"); }, {"m.json", "rotation_scale"});
    expect_error([] { motion_from_json_text(R"({"frame": "base"})", "m.json"); }, {"m.json", "'base'"});
    expect_error([] { motion_from_json_text(R"({"gripper_action_index": 3})", "m.json"); }, {"gripper_action_index = 3", "overlaps"});
    expect_error([] { motion_from_json_text("{", "m.json"); }, {"m.json", "bad JSON"});
}

// ---- the swept volume holds a rotating move --------------------------------------------------------------------

Mat3 axis_angle(Vec3 u, double a) {
    const double c = std::cos(a), s = std::sin(a), C = 1 - c;
    Mat3 r;
    r.m[0][0] = c + u.x * u.x * C, r.m[0][1] = u.x * u.y * C - u.z * s, r.m[0][2] = u.x * u.z * C + u.y * s;
    r.m[1][0] = u.y * u.x * C + u.z * s, r.m[1][1] = c + u.y * u.y * C, r.m[1][2] = u.y * u.z * C - u.x * s;
    r.m[2][0] = u.z * u.x * C - u.y * s, r.m[2][1] = u.z * u.y * C + u.x * s, r.m[2][2] = c + u.z * u.z * C;
    return r;
}

TEST(ShieldSweep, GrownHullContainsEveryIntermediatePlacement) {
    // Tool: a box with an offset. Between two poses it translates linearly and turns about a fixed axis. For
    // random directions d, every intermediate placement's support along d must not exceed the sweep set's.
    ShieldParams p = with_tool(Shape::box({0.04, 0.1, 0.02}));
    p.tool_offset = {0, 0, 0.08};
    std::mt19937_64 rng(7);
    std::uniform_real_distribution<double> U(-1, 1);
    auto unit = [&] {
        Vec3 v{U(rng), U(rng), U(rng)};
        return (1.0 / norm(v)) * v;
    };
    double worst_with = -1e9, worst_without = -1e9;
    for (int trial = 0; trial < 200; ++trial) {
        const double theta = 0.05 + 0.45 * (U(rng) + 1) / 2;  // up to 0.5 rad per step
        const Vec3 axis = unit();
        // TCP poses a -> b; the tool sits at tool_offset in the TCP frame.
        auto tool_at = [&](const Pose& tcp) { return Pose{tcp.position + tcp.rotation * p.tool_offset, tcp.rotation}; };
        Pose a{{U(rng), U(rng), U(rng)}, rotation_from_euler({U(rng), U(rng), U(rng)})};
        Pose b{a.position + 0.02 * unit(), a.rotation * axis_angle(axis, theta)};
        const ConvexSet grown{&p.tool, tool_at(a), tool_at(b), true, sweep_margin(p, a, b)};
        const ConvexSet bare{&p.tool, tool_at(a), tool_at(b), true, 0.0};
        for (int k = 1; k < 16; ++k) {
            const double t = k / 16.0;
            const Pose m = tool_at({(1 - t) * a.position + t * b.position, a.rotation * axis_angle(axis, t * theta)});
            const ConvexSet placed{&p.tool, m, m, false, 0.0};
            for (int j = 0; j < 20; ++j) {
                const Vec3 d = unit();
                const double inside = dot(placed.support(d), d);
                worst_with = tp_test::max_nan(worst_with, inside - dot(grown.support(d), d));  // NaN fails
                worst_without = std::max(worst_without, inside - dot(bare.support(d), d));
            }
        }
    }
    EXPECT_LE(worst_with, 1e-12);
    EXPECT_GT(worst_without, 1e-4);  // without the margin the turning box does stick out: the test can fail
}

// ---- policies ---------------------------------------------------------------------------------------------------

struct PolicyCase : ::testing::Test {
    // Workspace ends at x = 0.1; sphere r = 1 cm moving +2 cm per step: steps 4.. are unsafe.
    Scene s = scene_of(R"({"workspace": {"min": [-0.1, -0.1, -0.1], "max": [0.1, 0.1, 0.1]}})");
    ShieldParams p = with_tool(Shape::sphere(0.01));
    std::vector<double> q = proprio_at({0, 0, 0}, {}, -1.0);  // gripper currently closed
    std::vector<float> a;
    void SetUp() override {
        for (int t = 0; t < 10; ++t) a.insert(a.end(), {1, 0.1f * t, 0, 0, 0, 0.2f, t < 3 ? 1.0f : -1.0f});
    }
    std::vector<float> run(Policy policy) {
        p.policy = policy;
        ChunkVerdict v = check(s, p, q, a);
        EXPECT_EQ(v.first_unsafe, 4);
        return apply_policy(v, p, q.data(), 15, a.data(), 10, 7);
    }
};

TEST_F(PolicyCase, ReportLeavesActionsUnchanged) { EXPECT_EQ(run(Policy::Report), a); }

TEST_F(PolicyCase, TruncateKeepsStepsBeforeFirstUnsafeAndHoldsGripper) {
    const auto out = run(Policy::Truncate);
    for (int t = 0; t < 4; ++t)
        for (int k = 0; k < 7; ++k) EXPECT_EQ(out[t * 7 + k], a[t * 7 + k]);
    for (int t = 4; t < 10; ++t) {
        for (int k = 0; k < 6; ++k) EXPECT_EQ(out[t * 7 + k], 0.0f) << t << " " << k;
        EXPECT_EQ(out[t * 7 + 6], a[3 * 7 + 6]);  // the last kept step's gripper command
    }
}

TEST_F(PolicyCase, StopZeroesEveryStepAndHoldsTheCurrentGripper) {
    const auto out = run(Policy::Stop);
    for (int t = 0; t < 10; ++t) {
        for (int k = 0; k < 6; ++k) EXPECT_EQ(out[t * 7 + k], 0.0f);
        EXPECT_EQ(out[t * 7 + 6], -1.0f);  // proprio[14], not the chunk's +1 at step 0
    }
}

TEST_F(PolicyCase, SafeChunkIsNeverChanged) {
    s = scene_of("{}");
    for (Policy pol : {Policy::Truncate, Policy::Stop}) {
        p.policy = pol;
        ChunkVerdict v = check(s, p, q, a);
        EXPECT_TRUE(v.safe());
        EXPECT_EQ(apply_policy(v, p, q.data(), 15, a.data(), 10, 7), a);
    }
}

TEST_F(PolicyCase, JsonAndLineDescribeTheVerdict) {
    p.policy = Policy::Truncate;
    ChunkVerdict v = check(s, p, q, a);
    const auto out = apply_policy(v, p, q.data(), 15, a.data(), 10, 7);
    nlohmann::json j = verdict_json(s, p, v, out, 7);
    EXPECT_EQ(j["policy"], "truncate");
    EXPECT_EQ(j["safe"], false);
    EXPECT_EQ(j["first_unsafe_step"], 4);
    EXPECT_EQ(j["steps"].size(), 10u);
    EXPECT_EQ(j["steps"][4]["outside_workspace"], true);
    EXPECT_EQ(j["steps"][4]["obstacle"], nullptr);
    EXPECT_EQ(j["actions"][5][0], 0.0);
    const std::string line = verdict_line(s, p, v);
    EXPECT_NE(line.find("UNSAFE from step 4"), std::string::npos) << line;
    EXPECT_NE(line.find("leaves the workspace by 0.0100 m"), std::string::npos) << line;
}

// ---- scene files ----------------------------------------------------------------------------------------------

TEST(ShieldScene, ParsesWorkspaceAndDefaults) {
    Scene s = scene_of(R"({"version": 1, "description": "cell",
        "workspace": {"min": [-0.5, -0.5, 0], "max": [0.5, 0.5, 1]},
        "obstacles": [{"name": "a", "type": "sphere", "radius": 0.1}]})");
    EXPECT_TRUE(s.has_workspace);
    EXPECT_EQ(s.workspace.max.z, 1.0);
    EXPECT_EQ(s.obstacles[0].pose.position.x, 0.0);
    EXPECT_FALSE(scene_of("{}").has_workspace);
}

struct BadScene {
    const char* json;
    std::vector<std::string> needles;
};

TEST(ShieldScene, BadFilesAreErrorsNamingObstacleAndField) {
    const BadScene cases[] = {
        {R"({"obstacles": [)", {"test.json", "bad JSON"}},
        {R"([1, 2])", {"expected a JSON object"}},
        {R"({"obstacles": [{"name": "w", "type": "cone", "radius": 1}]})", {"obstacle 'w'", "'type'", "'cone'", "not a shape type"}},
        {R"({"obstacles": [{"name": "w", "type": "box", "size": [1, -0.1, 1]}]})", {"obstacle 'w'", "size[1]", "-0.1", "> 0"}},
        {R"({"obstacles": [{"name": "w", "type": "sphere", "radius": 0}]})", {"obstacle 'w'", "'radius'", "> 0"}},
        {R"({"obstacles": [{"name": "w", "type": "cylinder", "radius": 1, "height": -2}]})", {"obstacle 'w'", "'height'"}},
        {R"({"obstacles": [{"name": "w", "type": "capsule", "radius": 1, "length": 0}]})", {"obstacle 'w'", "'length'"}},
        {R"({"obstacles": [{"name": "flat", "type": "convex_hull", "points": [[0,0,0],[1,0,0],[0,1,0],[1,1,0]]}]})",
         {"obstacle 'flat'", "'points'", "degenerate", "one plane"}},
        {R"({"obstacles": [{"name": "tri", "type": "convex_hull", "points": [[0,0,0],[1,0,0],[0,1,0]]}]})",
         {"obstacle 'tri'", "'points'", "3 points"}},
        {R"({"obstacles": [{"name": "line", "type": "convex_hull", "points": [[0,0,0],[1,0,0],[2,0,0],[3,0,0]]}]})",
         {"obstacle 'line'", "one line"}},
        {R"({"obstacles": [{"name": "a", "type": "sphere", "radius": 1}, {"name": "a", "type": "sphere", "radius": 2}]})",
         {"obstacle 'a' (obstacles[1])", "'name'", "duplicates", "obstacles[0]"}},
        {R"({"obstacles": [{"name": "n", "type": "sphere", "radius": 1, "position": [0, NaN, 0]}]})",
         {"obstacle 'n'", "position[1]", "NaN"}},
        {R"({"obstacles": [{"name": "i", "type": "sphere", "radius": -Infinity}]})", {"obstacle 'i'", "'radius'", "-Infinity"}},
        {R"({"workspace": {"min": [0, 0, 0], "max": [1, Infinity, 1]}})", {"workspace", "max[1]", "Infinity"}},
        {R"({"obstacles": [{"name": "h", "type": "convex_hull", "points": [[0,0,0],[1,0,0],[0,1,NaN],[0,0,1]]}]})",
         {"obstacle 'h'", "points[2][2]", "NaN"}},
        {R"({"obstacles": [{"name": "t", "type": "box", "size": [1, 1, 1], "radius": 2}]})", {"obstacle 't'", "'radius'", "not a field of a box"}},
        {R"({"obstacles": [{"name": "m", "type": "box"}]})", {"obstacle 'm'", "'size'", "missing"}},
        {R"({"obstacles": [{"type": "box", "size": [1, 1, 1]}]})", {"obstacles[0]", "'name'", "missing"}},
        {R"({"obstacles": [{"name": "s", "type": "box", "size": [1, 1]}]})", {"obstacle 's'", "'size'", "3 numbers"}},
        {R"({"obstacles": [{"name": "s", "type": "box", "size": [1, "1", 1]}]})", {"obstacle 's'", "size[1]", "a string"}},
        {R"({"obstacles": [{"name": "r", "type": "sphere", "radius": 1, "rotation": [0, 0]}]})", {"obstacle 'r'", "'rotation'"}},
        {R"({"workspace": {"min": [0, 0, 0], "max": [1, 0, 1]}})", {"workspace", "max[1]", "greater than min[1]"}},
        {R"({"obstacles": [{"name": "k", "type": "sphere", "radius": 1, "radius": 2}]})", {"the key 'radius' appears twice"}},
        {R"({"version": 2})", {"'version'", "not supported"}},
        {R"({"obstacle": []})", {"'obstacle'", "not a field of the scene"}},
        {R"({"obstacles": {"name": "x"}})", {"'obstacles'", "must be a list"}},
    };
    for (const BadScene& c : cases) {
        SCOPED_TRACE(c.json);
        expect_error([&] { scene_of(c.json); }, c.needles);
    }
}

TEST(ShieldScene, StringsMayContainTheWordsNaNAndInfinity) {
    Scene s = scene_of(R"({"description": "NaN Infinity", "obstacles": [{"name": "NaN", "type": "sphere", "radius": 1}]})");
    EXPECT_EQ(s.obstacles[0].name, "NaN");
}

TEST(ShieldScene, TheDocumentedExampleLoads) {
    // docs/shield.md section 6: the first ```json block is a complete scene file.
    const std::string doc = tp_test::read_file(tp_test::source_dir() + "/docs/shield.md");
    const size_t b = doc.find("```json\n"), e = doc.find("```", b + 8);
    ASSERT_NE(b, std::string::npos);
    Scene s = parse_scene(doc.substr(b + 8, e - b - 8), "docs/shield.md");
    EXPECT_TRUE(s.has_workspace);
    ASSERT_EQ(s.obstacles.size(), 5u);
    EXPECT_EQ(s.obstacles[4].name, "fixture");
    EXPECT_EQ(s.obstacles[4].shape.type, ShapeType::ConvexHull);
}

TEST(ShieldScene, MissingFileIsAnError) {
    expect_error([] { load_scene("/nonexistent/scene.json"); }, {"/nonexistent/scene.json", "cannot open"});
}

}  // namespace
