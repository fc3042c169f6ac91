#include "shield/scene.h"

#include <cmath>
#include <map>
#include <set>
#include <sstream>

#include <nlohmann/json.hpp>

#include "base/error.h"
#include "formats/text_file.h"

namespace tp::shield {
namespace {

using nlohmann::json;

const std::string kNonFiniteMarker = "\x01nonfinite:";

}  // namespace

std::string mark_nonfinite(const std::string& text) {
    static const char* const tokens[] = {"-Infinity", "Infinity", "NaN"};
    std::string out;
    out.reserve(text.size());
    bool in_string = false, escaped = false;
    for (size_t i = 0; i < text.size();) {
        const char c = text[i];
        if (in_string) {
            out += c;
            if (escaped) escaped = false;
            else if (c == '\\') escaped = true;
            else if (c == '"') in_string = false;
            ++i;
            continue;
        }
        if (c == '"') {
            in_string = true;
            out += c;
            ++i;
            continue;
        }
        bool replaced = false;
        for (const char* t : tokens) {
            const size_t n = std::char_traits<char>::length(t);
            if (text.compare(i, n, t) == 0) {
                out += "\"\\u0001nonfinite:" + std::string(t) + "\"";
                i += n;
                replaced = true;
                break;
            }
        }
        if (!replaced) out += text[i++];
    }
    return out;
}

std::string nonfinite_token(const json& v) {
    if (!v.is_string()) return "";
    const std::string& t = v.get_ref<const std::string&>();
    return t.rfind(kNonFiniteMarker, 0) == 0 ? t.substr(kNonFiniteMarker.size()) : "";
}

namespace {

// Where a field lives, for messages: "obstacle 'wall' (obstacles[2]): ", "workspace: " or "".
struct Where {
    const std::string& source;
    std::string prefix;

    [[noreturn]] void fail_field(const std::string& field, const std::string& what) const {
        fail("scene ", source, ": ", prefix, "field '", field, "' ", what);
    }
};

std::string kind_of(const json& v) {
    if (v.is_string()) return nonfinite_token(v).empty() ? "a string" : "a non-finite number";
    if (v.is_boolean()) return "a boolean";
    if (v.is_number()) return "a number";
    if (v.is_array()) return "a list";
    if (v.is_object()) return "an object";
    return "null";
}

double number(const Where& w, const std::string& field, const json& v) {
    if (const std::string t = nonfinite_token(v); !t.empty()) w.fail_field(field, "is " + t + " (must be a finite number)");
    if (!v.is_number()) w.fail_field(field, "must be a number, got " + kind_of(v));
    const double d = v.get<double>();
    if (!std::isfinite(d)) w.fail_field(field, "is not finite");
    return d;
}

double positive(const Where& w, const std::string& field, const json& v) {
    const double d = number(w, field, v);
    if (!(d > 0)) {
        std::ostringstream os;
        os << "= " << d << " must be > 0";
        w.fail_field(field, os.str());
    }
    return d;
}

Vec3 vec3(const Where& w, const std::string& field, const json& v) {
    if (!v.is_array() || v.size() != 3)
        w.fail_field(field, "must be a list of 3 numbers, got " + (v.is_array() ? std::to_string(v.size()) + " items" : kind_of(v)));
    Vec3 r;
    for (int k = 0; k < 3; ++k) r[k] = number(w, field + "[" + std::to_string(k) + "]", v[k]);
    return r;
}

Vec3 positive_vec3(const Where& w, const std::string& field, const json& v) {
    Vec3 r = vec3(w, field, v);
    for (int k = 0; k < 3; ++k) positive(w, field + "[" + std::to_string(k) + "]", r[k]);
    return r;
}

const json& required(const Where& w, const json& obj, const char* key) {
    auto it = obj.find(key);
    if (it == obj.end()) w.fail_field(key, "is missing");
    return *it;
}

void only_keys(const Where& w, const json& obj, const std::set<std::string>& allowed, const std::string& what) {
    for (auto it = obj.begin(); it != obj.end(); ++it)
        if (!allowed.count(it.key())) {
            std::string list;
            for (const auto& k : allowed) list += (list.empty() ? "" : ", ") + k;
            w.fail_field(it.key(), "is not a field of " + what + " (known: " + list + ")");
        }
}

Obstacle parse_obstacle(const std::string& source, const json& o, size_t index,
                        std::map<std::string, size_t>& names) {
    const std::string at = "obstacles[" + std::to_string(index) + "]";
    Where w{source, at + ": "};
    if (!o.is_object()) fail("scene ", source, ": ", at, " must be an object, got ", kind_of(o));
    const json& name_v = required(w, o, "name");
    if (!name_v.is_string() || name_v.get<std::string>().empty())
        w.fail_field("name", "must be a non-empty string, got " + kind_of(name_v));
    Obstacle ob;
    ob.name = name_v.get<std::string>();
    w.prefix = "obstacle '" + ob.name + "' (" + at + "): ";
    if (auto it = names.find(ob.name); it != names.end())
        w.fail_field("name", "duplicates the name of obstacles[" + std::to_string(it->second) + "]");
    names[ob.name] = index;

    const json& type_v = required(w, o, "type");
    const std::string type = type_v.is_string() ? type_v.get<std::string>() : std::string();
    static const std::map<std::string, std::set<std::string>> fields = {
        {"box", {"size"}},
        {"sphere", {"radius"}},
        {"cylinder", {"radius", "height"}},
        {"capsule", {"radius", "length"}},
        {"convex_hull", {"points"}},
    };
    auto ft = fields.find(type);
    if (ft == fields.end())
        w.fail_field("type", (type_v.is_string() ? "= '" + type + "'" : "(" + kind_of(type_v) + ")") +
                                 " is not a shape type (box, sphere, cylinder, capsule, convex_hull)");
    std::set<std::string> allowed = ft->second;
    allowed.insert({"name", "type", "position", "rotation"});
    only_keys(w, o, allowed, "a " + type);

    if (type == "box") {
        ob.shape = Shape::box(0.5 * positive_vec3(w, "size", required(w, o, "size")));
    } else if (type == "sphere") {
        ob.shape = Shape::sphere(positive(w, "radius", required(w, o, "radius")));
    } else if (type == "cylinder") {
        const double r = positive(w, "radius", required(w, o, "radius"));
        ob.shape = Shape::cylinder(r, 0.5 * positive(w, "height", required(w, o, "height")));
    } else if (type == "capsule") {
        const double r = positive(w, "radius", required(w, o, "radius"));
        ob.shape = Shape::capsule(r, 0.5 * positive(w, "length", required(w, o, "length")));
    } else {
        const json& pts = required(w, o, "points");
        if (!pts.is_array()) w.fail_field("points", "must be a list of [x, y, z] points, got " + kind_of(pts));
        std::vector<Vec3> p;
        for (size_t i = 0; i < pts.size(); ++i) p.push_back(vec3(w, "points[" + std::to_string(i) + "]", pts[i]));
        const std::string why = hull_degeneracy(p);
        if (!why.empty()) w.fail_field("points", "describe a degenerate hull: " + why);
        ob.shape = Shape::hull(std::move(p));
    }
    if (auto it = o.find("position"); it != o.end()) ob.pose.position = vec3(w, "position", *it);
    if (auto it = o.find("rotation"); it != o.end()) ob.pose.rotation = rotation_from_euler(vec3(w, "rotation", *it));
    ob.aabb = ob.set().aabb();
    return ob;
}

}  // namespace

std::string hull_degeneracy(const std::vector<Vec3>& p) {
    if (p.size() < 4) return std::to_string(p.size()) + " points (a hull needs at least 4 not on one plane)";
    // Farthest pair from p[0] / from that point, then the point farthest from their line, then from their plane:
    // a volume exists iff the last distance is a real fraction of the extent.
    auto farthest = [&](auto dist) {
        size_t best = 0;
        double bd = -1;
        for (size_t i = 0; i < p.size(); ++i)
            if (double d = dist(p[i]); d > bd) bd = d, best = i;
        return std::make_pair(best, bd);
    };
    const size_t a = farthest([&](Vec3 q) { return norm(q - p[0]); }).first;
    const auto [b, extent] = farthest([&](Vec3 q) { return norm(q - p[a]); });
    const double tol = 1e-9 * extent;
    if (!(extent > 0)) return "all points coincide";
    const Vec3 u = (1.0 / extent) * (p[b] - p[a]);
    const auto [c, line_dist] = farthest([&](Vec3 q) { return norm(cross(u, q - p[a])); });
    if (!(line_dist > tol)) return "all points lie on one line";
    Vec3 n = cross(u, p[c] - p[a]);
    n = (1.0 / norm(n)) * n;
    const double plane_dist = farthest([&](Vec3 q) { return std::fabs(dot(n, q - p[a])); }).second;
    if (!(plane_dist > tol)) return "all points lie on one plane";
    return "";
}

Scene parse_scene(const std::string& text, const std::string& source) {
    json j;
    std::vector<std::set<std::string>> keys;  // per open object: its keys so far
    auto reject_duplicate_keys = [&](int, json::parse_event_t ev, json& parsed) {
        if (ev == json::parse_event_t::object_start) keys.emplace_back();
        else if (ev == json::parse_event_t::object_end) keys.pop_back();
        else if (ev == json::parse_event_t::key && !keys.back().insert(parsed.get<std::string>()).second)
            fail("scene ", source, ": the key '", parsed.get<std::string>(), "' appears twice in one object");
        return true;
    };
    try {
        j = json::parse(mark_nonfinite(text), reject_duplicate_keys);
    } catch (const json::exception& e) {
        fail("scene ", source, ": bad JSON: ", e.what());
    }
    Where top{source, ""};
    if (!j.is_object()) fail("scene ", source, ": expected a JSON object, got ", kind_of(j));
    only_keys(top, j, {"version", "description", "workspace", "obstacles"}, "the scene");

    Scene s;
    s.source = source;
    if (auto it = j.find("version"); it != j.end()) {
        if (!it->is_number_integer() || it->get<int64_t>() != kSceneVersion)
            top.fail_field("version", "= " + it->dump() + " is not supported (this build reads version " +
                                          std::to_string(kSceneVersion) + ")");
    }
    if (auto it = j.find("description"); it != j.end() && !it->is_string())
        top.fail_field("description", "must be a string, got " + kind_of(*it));
    if (auto it = j.find("workspace"); it != j.end()) {
        Where w{source, "workspace: "};
        if (!it->is_object()) fail("scene ", source, ": workspace must be an object with min and max, got ", kind_of(*it));
        only_keys(w, *it, {"min", "max"}, "the workspace");
        s.workspace.min = vec3(w, "min", required(w, *it, "min"));
        s.workspace.max = vec3(w, "max", required(w, *it, "max"));
        for (int k = 0; k < 3; ++k)
            if (!(s.workspace.min[k] < s.workspace.max[k]))
                w.fail_field("max[" + std::to_string(k) + "]", "must be greater than min[" + std::to_string(k) + "]");
        s.has_workspace = true;
    }
    if (auto it = j.find("obstacles"); it != j.end()) {
        if (!it->is_array()) top.fail_field("obstacles", "must be a list, got " + kind_of(*it));
        std::map<std::string, size_t> names;
        for (size_t i = 0; i < it->size(); ++i) s.obstacles.push_back(parse_obstacle(source, (*it)[i], i, names));
    }
    return s;
}

Scene load_scene(const std::string& path) { return parse_scene(read_text_file(path, "scene"), path); }

}  // namespace tp::shield
