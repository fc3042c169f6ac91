// The safety shield's C API (include/thinkproprio.h, docs/shield.md): scenes, parameters, tp_check_chunk. Errors
// follow the C API's convention: a status code plus the calling thread's tp_last_error(NULL).
#include <algorithm>
#include <cmath>
#include <cstring>
#include <memory>
#include <string>

#include "base/error.h"
#include "runtime/capi_internal.h"
#include "runtime/model.h"
#include "shield/shield.h"
#include "thinkproprio.h"

namespace sh = tp::shield;
using tp_capi::set_error;

struct tp_scene {
    sh::Scene scene;
};

namespace {

void copy_motion(const sh::MotionParams& m, tp_shield_params& p) {
    for (int k = 0; k < 3; ++k) p.position_index[k] = m.position_index[k], p.orientation_index[k] = m.orientation_index[k];
    p.translation_scale = m.translation_scale;
    p.rotation_scale = m.rotation_scale;
    p.frame = m.frame == sh::ActionFrame::Tool ? TP_FRAME_TOOL : TP_FRAME_WORLD;
    p.gripper_action_index = m.gripper_action_index;
    p.gripper_state_index = m.gripper_state_index;
}

// A C enum field read as its int: a C caller may store any int there, and loading a value outside the enum's
// range as the C++ enum type is undefined behaviour (UBSan reported params.policy = 7 under make test-sanitize).
template <class E>
int enum_field(const E& e) {
    static_assert(sizeof(E) == sizeof(int), "C enums are int-sized here");
    int v = 0;
    std::memcpy(&v, &e, sizeof v);
    return v;
}

// The C parameters as the shield's; a bad field throws tp::Error naming it.
sh::ShieldParams to_params(const tp_shield_params& c) {
    sh::ShieldParams p;
    sh::MotionParams& m = p.motion;
    for (int k = 0; k < 3; ++k) m.position_index[k] = c.position_index[k], m.orientation_index[k] = c.orientation_index[k];
    m.translation_scale = c.translation_scale;
    m.rotation_scale = c.rotation_scale;
    const int frame = enum_field(c.frame);
    if (frame != TP_FRAME_WORLD && frame != TP_FRAME_TOOL) tp::fail("params.frame = ", frame, " is not a tp_action_frame");
    m.frame = frame == TP_FRAME_TOOL ? sh::ActionFrame::Tool : sh::ActionFrame::World;
    m.gripper_action_index = c.gripper_action_index;
    m.gripper_state_index = c.gripper_state_index;
    for (int k = 0; k < 3; ++k)
        if (!std::isfinite(c.tool_size[k])) tp::fail("params.tool_size[", k, "] is not finite");
    switch (enum_field(c.tool_shape)) {
        case TP_TOOL_SPHERE: p.tool = sh::Shape::sphere(c.tool_size[0]); break;
        case TP_TOOL_BOX: p.tool = sh::Shape::box({c.tool_size[0] / 2, c.tool_size[1] / 2, c.tool_size[2] / 2}); break;
        case TP_TOOL_CAPSULE: p.tool = sh::Shape::capsule(c.tool_size[0], c.tool_size[1] / 2); break;
        default: tp::fail("params.tool_shape = ", enum_field(c.tool_shape), " is not a tp_tool_shape");
    }
    p.tool_offset = {c.tool_offset[0], c.tool_offset[1], c.tool_offset[2]};
    p.clearance = c.clearance;
    p.check_swept = c.check_swept != 0;
    switch (enum_field(c.policy)) {
        case TP_SHIELD_REPORT: p.policy = sh::Policy::Report; break;
        case TP_SHIELD_TRUNCATE: p.policy = sh::Policy::Truncate; break;
        case TP_SHIELD_STOP: p.policy = sh::Policy::Stop; break;
        default: tp::fail("params.policy = ", enum_field(c.policy), " is not a tp_shield_policy");
    }
    p.validate("params");
    return p;
}

void copy_vec(sh::Vec3 v, double* out) { out[0] = v.x, out[1] = v.y, out[2] = v.z; }

}  // namespace

extern "C" {

tp_status tp_scene_load(const char* path, tp_scene** out) {
    if (!out) return set_error(nullptr, TP_ERR_INVALID_ARGUMENT, "tp_scene_load: out_scene is NULL");
    *out = nullptr;
    if (!path) return set_error(nullptr, TP_ERR_INVALID_ARGUMENT, "tp_scene_load: path is NULL");
    try {
        auto s = std::make_unique<tp_scene>();
        s->scene = sh::load_scene(path);
        *out = s.release();
        return TP_OK;
    } catch (const tp::Error& e) {
        return set_error(nullptr, TP_ERR_INPUT, e.what());
    } catch (const std::exception& e) {
        return set_error(nullptr, TP_ERR_INTERNAL, e.what());
    }
}

void tp_scene_free(tp_scene* scene) { delete scene; }

int tp_scene_n_obstacles(const tp_scene* s) { return s ? static_cast<int>(s->scene.obstacles.size()) : 0; }

const char* tp_scene_obstacle_name(const tp_scene* s, int i) {
    if (!s || i < 0 || i >= static_cast<int>(s->scene.obstacles.size())) return nullptr;
    return s->scene.obstacles[i].name.c_str();
}

tp_shield_params tp_shield_default_params(void) {
    const sh::ShieldParams d;
    tp_shield_params p;
    std::memset(&p, 0, sizeof p);
    copy_motion(d.motion, p);
    p.action_dim = 7;
    p.tool_shape = TP_TOOL_SPHERE;
    p.tool_size[0] = d.tool.radius;
    p.clearance = d.clearance;
    p.check_swept = d.check_swept ? 1 : 0;
    p.policy = TP_SHIELD_REPORT;
    return p;
}

tp_status tp_model_shield_params(const tp_model* model, tp_shield_params* params) {
    if (!model || !params) return set_error(nullptr, TP_ERR_INVALID_ARGUMENT, "tp_model_shield_params: NULL argument");
    try {
        copy_motion(sh::read_motion_gguf(tp_capi::model_of(model)->gguf()), *params);
        return TP_OK;
    } catch (const tp::Error& e) {
        return set_error(nullptr, TP_ERR_MODEL, e.what());
    }
}

tp_status tp_check_chunk(const tp_scene* scene, const double* proprio, int n_proprio, float* actions, size_t n_actions,
                         tp_shield_params params, tp_shield_result* result) {
    const char* fn = "tp_check_chunk: ";
    if (!scene || !actions || !result || (n_proprio > 0 && !proprio) || n_proprio < 0)
        return set_error(nullptr, TP_ERR_INVALID_ARGUMENT, std::string(fn) + "NULL scene, actions, result or proprio");
    std::memset(result, 0, sizeof *result);
    const int dim = params.action_dim;
    if (dim < 6 || dim > 1024)
        return set_error(nullptr, TP_ERR_INVALID_ARGUMENT, std::string(fn) + "params.action_dim = " + std::to_string(dim) +
                                                               " (must be 6..1024)");
    if (n_actions == 0 || n_actions % static_cast<size_t>(dim) != 0 || n_actions / dim > TP_SHIELD_MAX_STEPS)
        return set_error(nullptr, TP_ERR_INVALID_ARGUMENT,
                         std::string(fn) + "n_actions = " + std::to_string(n_actions) + " is not n_steps x action_dim (" +
                             std::to_string(dim) + ") with 1 <= n_steps <= " + std::to_string(TP_SHIELD_MAX_STEPS));
    const int n_steps = static_cast<int>(n_actions / dim);
    sh::ShieldParams p;
    try {
        p = to_params(params);
        p.motion.validate("params", n_proprio, dim);
    } catch (const tp::Error& e) {
        return set_error(nullptr, TP_ERR_INVALID_ARGUMENT, fn + std::string(e.what()));
    }
    try {
        const sh::ChunkVerdict v = sh::check_chunk(scene->scene, p, proprio, n_proprio, actions, n_steps, dim);
        const std::vector<float> out = sh::apply_policy(v, p, proprio, n_proprio, actions, n_steps, dim);
        result->n_steps = n_steps;
        result->safe = v.safe() ? 1 : 0;
        result->first_unsafe_step = v.first_unsafe;
        result->modified = !std::equal(out.begin(), out.end(), actions);
        for (int t = 0; t < n_steps; ++t) {
            const sh::StepVerdict& s = v.steps[t];
            tp_shield_step& r = result->steps[t];
            r.flags = (s.collision ? TP_STEP_COLLISION : 0) | (s.swept_only ? TP_STEP_SWEPT_ONLY : 0) |
                      (s.outside_workspace ? TP_STEP_OUTSIDE_WORKSPACE : 0);
            r.obstacle = s.obstacle;
            r.n_obstacles = s.n_obstacles;
            r.depth = s.collision ? s.contact.depth : 0.0;
            copy_vec(s.collision ? s.contact.direction : sh::Vec3{}, r.direction);
            r.workspace_excess = s.workspace_excess;
            copy_vec(s.pose.position, r.position);
            copy_vec(sh::euler_from_rotation(s.pose.rotation), r.orientation);
        }
        std::copy(out.begin(), out.end(), actions);
        return TP_OK;
    } catch (const tp::Error& e) {
        return set_error(nullptr, TP_ERR_INPUT, fn + std::string(e.what()));
    } catch (const std::exception& e) {
        return set_error(nullptr, TP_ERR_INTERNAL, fn + std::string(e.what()));
    }
}

}  // extern "C"
