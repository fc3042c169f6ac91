#include "shield/motion.h"

#include <cmath>

#include <nlohmann/json.hpp>

#include "base/error.h"
#include "formats/gguf.h"
#include "formats/text_file.h"

namespace tp::shield {

const char* frame_name(ActionFrame f) { return f == ActionFrame::Tool ? "tool" : "world"; }

ActionFrame parse_frame(const std::string& s, const std::string& what) {
    if (s == "world") return ActionFrame::World;
    if (s == "tool") return ActionFrame::Tool;
    fail(what, ": frame '", s, "' is neither 'world' nor 'tool'");
}

void MotionParams::validate(const std::string& source, int n_proprio, int action_dim) const {
    auto index_ok = [&](const char* field, int k, int v, int limit, const char* of) {
        if (v >= -1 && (limit <= 0 || v < limit)) return;  // (checked on every chunk: no strings unless it fails)
        const std::string name = std::string(field) + (k >= 0 ? "[" + std::to_string(k) + "]" : "");
        if (v < -1) fail(source, ": ", name, " = ", v, " is not an index (>= 0, or -1 for none)");
        fail(source, ": ", name, " = ", v, " is out of range for ", of, " of length ", limit);
    };
    for (int k = 0; k < 3; ++k) {
        if (position_index[k] < 0) fail(source, ": position_index[", k, "] = ", position_index[k], " must be >= 0");
        index_ok("position_index", k, position_index[k], n_proprio, "a proprio vector");
        index_ok("orientation_index", k, orientation_index[k], n_proprio, "a proprio vector");
    }
    const bool none = orientation_index[0] == -1 && orientation_index[1] == -1 && orientation_index[2] == -1;
    if (!none && (orientation_index[0] < 0 || orientation_index[1] < 0 || orientation_index[2] < 0))
        fail(source, ": orientation_index must be three indices, or -1,-1,-1 for none");
    if (!std::isfinite(translation_scale) || !(translation_scale > 0))
        fail(source, ": translation_scale = ", translation_scale, " must be a finite number > 0");
    if (!std::isfinite(rotation_scale) || !(rotation_scale > 0))
        fail(source, ": rotation_scale = ", rotation_scale, " must be a finite number > 0");
    index_ok("gripper_action_index", -1, gripper_action_index, action_dim, "an action row");
    if (gripper_action_index >= 0 && gripper_action_index < 6)
        fail(source, ": gripper_action_index = ", gripper_action_index, " overlaps the motion columns 0-5");
    index_ok("gripper_state_index", -1, gripper_state_index, n_proprio, "a proprio vector");
}

namespace {
const char* const kPrefix = "thinkproprio.motion.";
std::string key(const char* field) { return std::string(kPrefix) + field; }
}  // namespace

void write_motion_gguf(GGUFWriter& w, const MotionParams& m) {
    w.set(key("position_index"), GGUFValue::arr_i32({m.position_index[0], m.position_index[1], m.position_index[2]}));
    w.set(key("orientation_index"),
          GGUFValue::arr_i32({m.orientation_index[0], m.orientation_index[1], m.orientation_index[2]}));
    w.set(key("translation_scale"), GGUFValue::f64(m.translation_scale));
    w.set(key("rotation_scale"), GGUFValue::f64(m.rotation_scale));
    w.set(key("frame"), GGUFValue::str(frame_name(m.frame)));
    w.set(key("gripper_action_index"), GGUFValue::i32(m.gripper_action_index));
    w.set(key("gripper_state_index"), GGUFValue::i32(m.gripper_state_index));
}

MotionParams read_motion_gguf(const GGUFReader& r, bool* found) {
    static const char* const fields[] = {"position_index",  "orientation_index",    "translation_scale",
                                         "rotation_scale",  "frame",                "gripper_action_index",
                                         "gripper_state_index"};
    int present = 0;
    for (const char* f : fields) present += r.find(key(f)) != nullptr;
    if (found) *found = present > 0;
    MotionParams m;
    if (present == 0) return m;
    for (const char* f : fields)
        if (!r.find(key(f))) fail(r.path(), ": metadata key ", key(f), " is missing (the other motion keys are present)");
    auto triple = [&](const char* f, int* out) {
        const std::vector<int64_t> v = r.get_i64_array(key(f));
        if (v.size() != 3) fail(r.path(), ": metadata key ", key(f), " has ", v.size(), " values, expected 3");
        for (int k = 0; k < 3; ++k) {
            if (v[k] < -1 || v[k] > 1 << 20) fail(r.path(), ": metadata key ", key(f), "[", k, "] = ", v[k], " is impossible");
            out[k] = static_cast<int>(v[k]);
        }
    };
    auto index = [&](const char* f) {
        const int64_t v = r.get_i64(key(f));
        if (v < -1 || v > 1 << 20) fail(r.path(), ": metadata key ", key(f), " = ", v, " is impossible");
        return static_cast<int>(v);
    };
    triple("position_index", m.position_index);
    triple("orientation_index", m.orientation_index);
    m.translation_scale = r.get_f64(key("translation_scale"));
    m.rotation_scale = r.get_f64(key("rotation_scale"));
    m.frame = parse_frame(r.get_string(key("frame")), r.path() + ": metadata key " + key("frame"));
    m.gripper_action_index = index("gripper_action_index");
    m.gripper_state_index = index("gripper_state_index");
    m.validate(r.path() + " (metadata thinkproprio.motion.*)");
    return m;
}

MotionParams motion_from_json_text(const std::string& text, const std::string& source, MotionParams m) {
    using nlohmann::json;
    json j;
    try {
        j = json::parse(text);
    } catch (const json::exception& e) {
        fail("motion model ", source, ": bad JSON: ", e.what());
    }
    if (!j.is_object()) fail("motion model ", source, ": expected a JSON object");
    auto bad = [&](const std::string& k, const char* want) { fail("motion model ", source, ": key '", k, "' must be ", want); };
    auto index = [&](const std::string& k, const json& v) {
        if (v.is_null()) return -1;
        if (!v.is_number_integer() || v.get<int64_t>() < 0 || v.get<int64_t>() > 1 << 20) bad(k, "an index >= 0 or null");
        return static_cast<int>(v.get<int64_t>());
    };
    auto triple = [&](const std::string& k, const json& v, int* out, bool nullable) {
        if (nullable && v.is_null()) {
            out[0] = out[1] = out[2] = -1;
            return;
        }
        if (!v.is_array() || v.size() != 3) bad(k, nullable ? "a list of 3 indices or null" : "a list of 3 indices");
        for (int i = 0; i < 3; ++i) {
            if (v[i].is_null()) bad(k, "a list of 3 indices");
            out[i] = index(k + "[" + std::to_string(i) + "]", v[i]);
        }
    };
    auto number = [&](const std::string& k, const json& v) {
        if (!v.is_number()) bad(k, "a number");
        return v.get<double>();
    };
    for (auto it = j.begin(); it != j.end(); ++it) {
        const std::string& k = it.key();
        const json& v = it.value();
        if (k == "position_index") triple(k, v, m.position_index, false);
        else if (k == "orientation_index") triple(k, v, m.orientation_index, true);
        else if (k == "translation_scale") m.translation_scale = number(k, v);
        else if (k == "rotation_scale") m.rotation_scale = number(k, v);
        else if (k == "frame") {
            if (!v.is_string()) bad(k, "'world' or 'tool'");
            m.frame = parse_frame(v.get<std::string>(), "motion model " + source);
        } else if (k == "gripper_action_index") m.gripper_action_index = index(k, v);
        else if (k == "gripper_state_index") m.gripper_state_index = index(k, v);
        else
            fail("motion model ", source, ": unknown key '", k, "' (known: position_index, orientation_index, ",
                 "translation_scale, rotation_scale, frame, gripper_action_index, gripper_state_index)");
    }
    m.validate("motion model " + source);
    return m;
}

MotionParams load_motion_json(const std::string& path) {
    return motion_from_json_text(read_text_file(path, "motion model"), path);
}

PosePath integrate_chunk(const MotionParams& m, const double* proprio, int n_proprio, const float* actions,
                         int n_steps, int action_dim) {
    m.validate("motion model", n_proprio, action_dim);
    if (action_dim < 6) fail("actions: ", action_dim, " columns; the motion model needs at least 6 (dx dy dz da db dc)");
    if (n_steps < 1) fail("actions: the chunk has no steps");
    auto state = [&](int idx) {
        const double v = proprio[idx];
        if (!std::isfinite(v)) fail("proprio[", idx, "] is not finite");
        return v;
    };
    PosePath path;
    path.poses.reserve(n_steps);
    Vec3 euler;
    for (int k = 0; k < 3; ++k) {
        path.start.position[k] = state(m.position_index[k]);
        euler[k] = m.orientation_index[0] >= 0 ? state(m.orientation_index[k]) : 0.0;
    }
    path.start.rotation = rotation_from_euler(euler);
    Pose pose = path.start;
    for (int t = 0; t < n_steps; ++t) {
        const float* a = actions + static_cast<size_t>(t) * action_dim;
        for (int k = 0; k < action_dim; ++k)
            if (!std::isfinite(a[k])) fail("actions[", t, "][", k, "] is not finite");
        const Vec3 dp = m.translation_scale * Vec3{a[0], a[1], a[2]};
        const Vec3 dr = m.rotation_scale * Vec3{a[3], a[4], a[5]};
        if (m.frame == ActionFrame::World) {
            pose.position = pose.position + dp;
            euler = euler + dr;
            pose.rotation = rotation_from_euler(euler);
        } else {
            pose.position = pose.position + pose.rotation * dp;
            pose.rotation = pose.rotation * rotation_from_euler(dr);
        }
        path.poses.push_back(pose);
    }
    return path;
}

}  // namespace tp::shield
