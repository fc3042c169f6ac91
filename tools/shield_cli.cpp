#include "tools/shield_cli.h"

#include <cmath>
#include <cstdio>
#include <cstdlib>

#include "formats/gguf.h"
#include "shield/report.h"

namespace tp_cli {
namespace {

namespace sh = tp::shield;

// "a,b,c" -> numbers; false if an item is not a finite number.
bool split_numbers(const std::string& text, std::vector<double>& out) {
    out.clear();
    size_t pos = 0;
    while (true) {
        const size_t comma = text.find(',', pos);
        const std::string item = text.substr(pos, comma == std::string::npos ? std::string::npos : comma - pos);
        char* end = nullptr;
        const double v = std::strtod(item.c_str(), &end);
        if (item.empty() || *end != '\0' || !std::isfinite(v)) return false;
        out.push_back(v);
        if (comma == std::string::npos) return true;
        pos = comma + 1;
    }
}

bool is_index(double v) { return v >= 0 && v <= (1 << 20) && std::floor(v) == v; }

// "sphere:R", "box:X,Y,Z" (full edge lengths), "capsule:R,L" (L between the cap centres); sizes in metres > 0.
std::string tool_error(const std::string& spec, sh::Shape* shape) {
    const size_t colon = spec.find(':');
    const std::string kind = spec.substr(0, colon);
    std::vector<double> v;
    if (colon == std::string::npos || !split_numbers(spec.substr(colon + 1), v))
        return "'" + spec + "' is not sphere:R, box:X,Y,Z or capsule:R,L (metres)";
    for (double x : v)
        if (!(x > 0)) return "'" + spec + "': sizes must be > 0";
    if (kind == "sphere" && v.size() == 1) {
        if (shape) *shape = sh::Shape::sphere(v[0]);
    } else if (kind == "box" && v.size() == 3) {
        if (shape) *shape = sh::Shape::box({v[0] / 2, v[1] / 2, v[2] / 2});
    } else if (kind == "capsule" && v.size() == 2) {
        if (shape) *shape = sh::Shape::capsule(v[0], v[1] / 2);
    } else {
        return "'" + spec + "' is not sphere:R, box:X,Y,Z or capsule:R,L (metres)";
    }
    return "";
}

// "i,j,k" of indices, or (none_ok) "none".
std::string triple_error(const std::string& s, bool none_ok) {
    if (none_ok && s == "none") return "";
    std::vector<double> v;
    if (!split_numbers(s, v) || v.size() != 3 || !is_index(v[0]) || !is_index(v[1]) || !is_index(v[2]))
        return "'" + s + "' is not three indices i,j,k" + std::string(none_ok ? " or none" : "");
    return "";
}

std::string index_error(const std::string& s) {
    std::vector<double> v;
    if (s == "none" || (split_numbers(s, v) && v.size() == 1 && is_index(v[0]))) return "";
    return "'" + s + "' is not an index or none";
}

void set_triple(const std::string& s, int* out) {
    if (s == "none") {
        out[0] = out[1] = out[2] = -1;
        return;
    }
    std::vector<double> v;
    split_numbers(s, v);
    for (int k = 0; k < 3; ++k) out[k] = static_cast<int>(v[k]);
}

int to_index(const std::string& s) { return s == "none" ? -1 : std::atoi(s.c_str()); }

std::string short_number(double v) {
    char buf[32];
    std::snprintf(buf, sizeof buf, "%g", v);
    return buf;
}

}  // namespace

void ShieldCli::add_options(CLI::App& app, const std::string& policy_flag, bool scene_required) {
    const std::string g = "Safety shield";
    auto* scene_opt = app.add_option("--scene", scene_path, "scene JSON: workspace box and obstacles (docs/shield.md)")
                          ->check(CLI::ExistingFile)
                          ->group(g);
    if (scene_required) scene_opt->required();
    app.add_option(policy_flag, policy, "what to do with an unsafe chunk: report (actions unchanged), truncate "
                   "(zero motion from the first unsafe step), stop (zero motion throughout)")
        ->check(CLI::IsMember({"report", "truncate", "stop"}))
        ->capture_default_str()
        ->group(g);
    app.add_option("--tool", tool, "tool (gripper) shape in the tool frame: sphere:R, box:X,Y,Z (edge lengths) or "
                   "capsule:R,L (along tool z, L between cap centres); metres. Default sphere:" +
                   short_number(sh::ShieldParams{}.tool.radius))
        ->check(CLI::Validator([](std::string& s) { return tool_error(s, nullptr); }, "SHAPE"))
        ->group(g);
    app.add_option("--tool-offset", tool_offset, "tool shape centre in the tool frame, x,y,z metres (default 0,0,0)")
        ->check(CLI::Validator([](std::string& s) {
            std::vector<double> v;
            return split_numbers(s, v) && v.size() == 3 ? std::string() : "'" + s + "' is not x,y,z";
        }, "X,Y,Z"))
        ->group(g);
    app.add_option("--clearance", clearance, "safety margin: grow the tool by this many metres")
        ->check(CLI::Range(0.0, 10.0))
        ->group(g);
    app.add_flag("--no-swept", no_swept, "check the poses only, not the volume swept between them")->group(g);
    const std::string from = " (default: the model's metadata, else CALVIN's)";
    app.add_option("--position-index", position_index, "proprio indices of the tool position" + from)
        ->check(CLI::Validator([](std::string& s) { return triple_error(s, false); }, "I,J,K"))
        ->group(g);
    app.add_option("--orientation-index", orientation_index, "proprio indices of the Euler angles, or none" + from)
        ->check(CLI::Validator([](std::string& s) { return triple_error(s, true); }, "I,J,K|none"))
        ->group(g);
    app.add_option("--translation-scale", translation_scale, "metres per unit of action[0:3]" + from)
        ->check(CLI::Range(1e-9, 1e3))
        ->group(g);
    app.add_option("--rotation-scale", rotation_scale, "radians per unit of action[3:6]" + from)
        ->check(CLI::Range(1e-9, 1e3))
        ->group(g);
    app.add_option("--frame", frame, "frame of the relative actions: world or tool" + from)
        ->check(CLI::IsMember({"world", "tool"}))
        ->group(g);
    app.add_option("--gripper-action-index", gripper_action_index, "action column of the gripper command, or none" + from)
        ->check(CLI::Validator([](std::string& s) { return index_error(s); }, "I|none"))
        ->group(g);
    app.add_option("--gripper-state-index", gripper_state_index,
                   "proprio index of the current gripper command (held by truncate / stop), or none" + from)
        ->check(CLI::Validator([](std::string& s) { return index_error(s); }, "I|none"))
        ->group(g);
}

void ShieldCli::load(const tp::GGUFReader* model) {
    scene = sh::load_scene(scene_path);
    params = sh::ShieldParams{};
    if (model) params.motion = sh::read_motion_gguf(*model);
    sh::MotionParams& m = params.motion;
    if (!position_index.empty()) set_triple(position_index, m.position_index);
    if (!orientation_index.empty()) set_triple(orientation_index, m.orientation_index);
    if (translation_scale > 0) m.translation_scale = translation_scale;
    if (rotation_scale > 0) m.rotation_scale = rotation_scale;
    if (!frame.empty()) m.frame = sh::parse_frame(frame, "--frame");
    if (!gripper_action_index.empty()) m.gripper_action_index = to_index(gripper_action_index);
    if (!gripper_state_index.empty()) m.gripper_state_index = to_index(gripper_state_index);
    if (!tool.empty()) tool_error(tool, &params.tool);
    if (!tool_offset.empty()) {
        std::vector<double> v;
        split_numbers(tool_offset, v);
        params.tool_offset = {v[0], v[1], v[2]};
    }
    params.clearance = clearance;
    params.check_swept = !no_swept;
    params.policy = sh::parse_policy(policy, "--policy");
    params.validate("shield options");
}

ShieldCli::Outcome ShieldCli::check(const std::vector<double>& proprio, const std::vector<float>& actions,
                                    int n_steps, int action_dim) const {
    Outcome o;
    const int nq = static_cast<int>(proprio.size());
    o.verdict = sh::check_chunk(scene, params, proprio.data(), nq, actions.data(), n_steps, action_dim);
    o.executed = sh::apply_policy(o.verdict, params, proprio.data(), nq, actions.data(), n_steps, action_dim);
    o.json = sh::verdict_json(scene, params, o.verdict, o.executed, action_dim);
    o.line = sh::verdict_line(scene, params, o.verdict);
    return o;
}

}  // namespace tp_cli
