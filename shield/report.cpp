#include "shield/report.h"

#include <cstdio>

namespace tp::shield {
namespace {

nlohmann::json vec(Vec3 v) { return nlohmann::json::array({v.x, v.y, v.z}); }

std::string describe(const Scene& scene, const StepVerdict& s) {
    char buf[256];
    std::string out;
    if (s.collision) {
        std::snprintf(buf, sizeof buf, "collides with '%s' (depth %.4f m%s%s)", scene.obstacles[s.obstacle].name.c_str(),
                      s.contact.depth, s.swept_only ? ", swept volume only" : "",
                      s.n_obstacles > 1 ? (", " + std::to_string(s.n_obstacles) + " obstacles met").c_str() : "");
        out += buf;
    }
    if (s.outside_workspace) {
        std::snprintf(buf, sizeof buf, "%sleaves the workspace by %.4f m", out.empty() ? "" : " and ", s.workspace_excess);
        out += buf;
    }
    return out;
}

}  // namespace

nlohmann::json verdict_json(const Scene& scene, const ShieldParams& p, const ChunkVerdict& v,
                            const std::vector<float>& executed, int action_dim) {
    using nlohmann::json;
    json steps = json::array();
    for (size_t t = 0; t < v.steps.size(); ++t) {
        const StepVerdict& s = v.steps[t];
        json j;
        j["step"] = t;
        j["safe"] = s.safe();
        j["position"] = vec(s.pose.position);
        j["orientation"] = vec(euler_from_rotation(s.pose.rotation));
        j["collision"] = s.collision;
        j["obstacle"] = s.collision ? json(scene.obstacles[s.obstacle].name) : json(nullptr);
        j["n_obstacles"] = s.n_obstacles;
        j["depth"] = s.collision ? s.contact.depth : 0.0;
        j["direction"] = vec(s.collision ? s.contact.direction : Vec3{});
        j["swept_only"] = s.swept_only;
        j["outside_workspace"] = s.outside_workspace;
        j["workspace_excess"] = s.workspace_excess;
        steps.push_back(j);
    }
    json actions = json::array();
    for (size_t t = 0; t < v.steps.size(); ++t)
        actions.push_back(std::vector<float>(executed.begin() + t * action_dim, executed.begin() + (t + 1) * action_dim));
    json out;
    out["scene"] = scene.source;
    out["n_obstacles"] = scene.obstacles.size();
    out["policy"] = policy_name(p.policy);
    out["safe"] = v.safe();
    out["first_unsafe_step"] = v.first_unsafe < 0 ? json(nullptr) : json(v.first_unsafe);
    out["start"] = {{"position", vec(v.start.position)}, {"orientation", vec(euler_from_rotation(v.start.rotation))}};
    out["steps"] = steps;
    out["actions"] = actions;
    return out;
}

std::string verdict_line(const Scene& scene, const ShieldParams& p, const ChunkVerdict& v) {
    std::string head = "shield (" + std::string(policy_name(p.policy)) + ", " + std::to_string(scene.obstacles.size()) +
                       " obstacle" + (scene.obstacles.size() == 1 ? "" : "s") + "): ";
    if (v.safe()) return head + "safe, all " + std::to_string(v.steps.size()) + " steps clear";
    const int f = v.first_unsafe;
    std::string line = head + "UNSAFE from step " + std::to_string(f) + ": " + describe(scene, v.steps[f]);
    int later = 0;
    for (size_t t = f + 1; t < v.steps.size(); ++t) later += !v.steps[t].safe();
    if (later) line += "; " + std::to_string(later) + " later step" + (later == 1 ? "" : "s") + " unsafe too";
    if (p.policy == Policy::Truncate) line += "; steps " + std::to_string(f) + "-" + std::to_string(v.steps.size() - 1) + " replaced by zero motion";
    if (p.policy == Policy::Stop) line += "; all steps replaced by zero motion";
    return line;
}

}  // namespace tp::shield
