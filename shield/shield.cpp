#include "shield/shield.h"

#include <algorithm>
#include <cmath>

#include "base/error.h"
#include "shield/collide.h"

namespace tp::shield {

const char* policy_name(Policy p) {
    switch (p) {
        case Policy::Report: return "report";
        case Policy::Truncate: return "truncate";
        case Policy::Stop: return "stop";
    }
    return "?";
}

Policy parse_policy(const std::string& s, const std::string& what) {
    if (s == "report") return Policy::Report;
    if (s == "truncate") return Policy::Truncate;
    if (s == "stop") return Policy::Stop;
    fail(what, ": policy '", s, "' is not one of report, truncate, stop");
}

void ShieldParams::validate(const std::string& source) const {
    auto finite_positive = [&](const char* field, double v) {
        if (!std::isfinite(v) || !(v > 0)) fail(source, ": ", field, " = ", v, " must be a finite number > 0");
    };
    switch (tool.type) {
        case ShapeType::Box:
            finite_positive("tool size[0]", tool.half_extents.x);
            finite_positive("tool size[1]", tool.half_extents.y);
            finite_positive("tool size[2]", tool.half_extents.z);
            break;
        case ShapeType::Sphere: finite_positive("tool radius", tool.radius); break;
        case ShapeType::Capsule:
            finite_positive("tool radius", tool.radius);
            finite_positive("tool length", tool.half_length);
            break;
        default: fail(source, ": the tool must be a box, capsule or sphere, not a ", shape_type_name(tool.type));
    }
    for (int k = 0; k < 3; ++k)
        if (!std::isfinite(tool_offset[k])) fail(source, ": tool offset[", k, "] is not finite");
    if (!std::isfinite(clearance) || clearance < 0) fail(source, ": clearance = ", clearance, " must be >= 0");
    motion.validate(source);
}

namespace {

// How far the tool's core (the part not made of a ball: a box, a capsule's segment, a sphere's centre) reaches
// from the tool origin. A ball is the same after any rotation, so only the core's points move off the chord.
double core_reach(const ShieldParams& p) {
    double core = 0;
    if (p.tool.type == ShapeType::Box) core = norm(p.tool.half_extents);
    if (p.tool.type == ShapeType::Capsule) core = p.tool.half_length;
    return norm(p.tool_offset) + core;
}

Pose tool_pose(const Pose& tcp, Vec3 offset) { return {tcp.position + tcp.rotation * offset, tcp.rotation}; }

}  // namespace

double sweep_margin(const ShieldParams& p, const Pose& from, const Pose& to) {
    // Each core point x (relative to the TCP) follows c(t) + R(t) x: the linear part stays on the chord, and the
    // turning part deviates from linear interpolation by at most max|x''| / 8 = |x| theta^2 / 8 (the interpolation
    // error bound t (1 - t) / 2 * max|f''| of a curve with f(0) = f(1) = 0).
    const double theta = rotation_angle(from.rotation, to.rotation);
    return core_reach(p) * theta * theta / 8;
}

ChunkVerdict check_chunk(const Scene& scene, const ShieldParams& p, const double* proprio, int n_proprio,
                         const float* actions, int n_steps, int action_dim) {
    p.validate("parameters");  // (cheap: builds no strings unless it fails)
    const PosePath path = integrate_chunk(p.motion, proprio, n_proprio, actions, n_steps, action_dim);
    ChunkVerdict v;
    v.start = path.start;
    v.steps.reserve(n_steps);
    Pose prev = tool_pose(path.start, p.tool_offset);
    for (int t = 0; t < n_steps; ++t) {
        StepVerdict s;
        s.pose = path.poses[t];
        const Pose cur = tool_pose(s.pose, p.tool_offset);
        const ConvexSet at{&p.tool, cur, cur, false, p.clearance};
        const ConvexSet sweep{&p.tool, prev, cur, true, p.clearance + sweep_margin(p, prev, cur)};
        const ConvexSet& whole = p.check_swept ? sweep : at;
        const Aabb box = whole.aabb();
        if (scene.has_workspace) {
            const Aabb& ws = scene.workspace;
            for (int k = 0; k < 3; ++k)
                s.workspace_excess = std::max({s.workspace_excess, ws.min[k] - box.min[k], box.max[k] - ws.max[k]});
            s.outside_workspace = s.workspace_excess > 0;
        }
        bool met_at_pose = false;
        for (size_t i = 0; i < scene.obstacles.size(); ++i) {
            const Obstacle& ob = scene.obstacles[i];
            if (!overlaps(box, ob.aabb)) continue;
            const ConvexSet obstacle = ob.set();
            ++v.n_narrow_phase;
            Contact swept_contact, pose_contact;
            if (p.check_swept && !penetration(obstacle, sweep, &swept_contact)) continue;  // the whole step is clear
            const bool hit_pose = penetration(obstacle, at, &pose_contact);
            if (!hit_pose && !p.check_swept) continue;
            const Contact& c = hit_pose ? pose_contact : swept_contact;
            ++s.n_obstacles;
            met_at_pose = met_at_pose || hit_pose;
            if (s.obstacle < 0 || c.depth > s.contact.depth) {
                s.obstacle = static_cast<int>(i);
                s.contact = c;
            }
        }
        s.collision = s.n_obstacles > 0;
        s.swept_only = s.collision && !met_at_pose;
        if (!s.safe() && v.first_unsafe < 0) v.first_unsafe = t;
        v.steps.push_back(s);
        prev = cur;
    }
    return v;
}

std::vector<float> apply_policy(const ChunkVerdict& v, const ShieldParams& p, const double* proprio, int n_proprio,
                                const float* actions, int n_steps, int action_dim) {
    std::vector<float> out(actions, actions + static_cast<size_t>(n_steps) * action_dim);
    if (p.policy == Policy::Report || v.safe()) return out;
    const int first = p.policy == Policy::Stop ? 0 : v.first_unsafe;
    const int g = p.motion.gripper_action_index;
    float held = 0;
    if (g >= 0) {
        if (first > 0) held = out[static_cast<size_t>(first - 1) * action_dim + g];
        else if (p.motion.gripper_state_index >= 0 && p.motion.gripper_state_index < n_proprio)
            held = static_cast<float>(proprio[p.motion.gripper_state_index]);
        else held = out[g];
    }
    for (int t = first; t < n_steps; ++t) {
        float* a = out.data() + static_cast<size_t>(t) * action_dim;
        std::fill(a, a + 6, 0.0f);
        if (g >= 0) a[g] = held;
    }
    return out;
}

}  // namespace tp::shield
