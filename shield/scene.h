// The shield's scene: an axis-aligned workspace box the tool must stay inside, and named convex obstacles, read
// from a JSON file (schema: docs/shield.md). Loading checks everything before anything is used: bad JSON, unknown
// keys or shape types, sizes <= 0, NaN / Inf, degenerate hulls and duplicate names are errors naming the file, the
// obstacle and the field.
#pragma once
#include <string>
#include <vector>

#include <nlohmann/json_fwd.hpp>

#include "shield/shape.h"

namespace tp::shield {

struct Obstacle {
    std::string name;
    Shape shape;
    Pose pose;
    Aabb aabb;  // of the placed shape, for the broad phase

    ConvexSet set() const { return ConvexSet{&shape, pose, pose, false, 0.0}; }
};

struct Scene {
    std::string source;  // file name, for messages
    bool has_workspace = false;
    Aabb workspace;
    std::vector<Obstacle> obstacles;
};

// Scene schema version this code reads ("version" in the file; optional).
constexpr int kSceneVersion = 1;

Scene parse_scene(const std::string& json_text, const std::string& source);
Scene load_scene(const std::string& path);

// Python's json module writes NaN, Infinity and -Infinity, which are not JSON. Rather than let the parser stop with
// "syntax error" at a byte offset, mark_nonfinite turns each such token outside strings into a marker string before
// parsing, and nonfinite_token(value) gives back "NaN", "Infinity" or "-Infinity" for a marker ("" for anything
// else), so a reader can name the field that holds one (scene files, check-path's chunk files).
std::string mark_nonfinite(const std::string& json_text);
std::string nonfinite_token(const nlohmann::json& value);

// Checks that a hull's points span a volume: at least 4 points, not all on one plane (relative to their extent).
// Returns an empty string when they do, else what is wrong.
std::string hull_degeneracy(const std::vector<Vec3>& points);

}  // namespace tp::shield
