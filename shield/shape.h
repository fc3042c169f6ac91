// Convex shapes as support functions, and the convex sets the shield hands to libccd: one placed shape, or the
// convex hull of one shape at two poses (the volume swept by a step), optionally grown by a margin.
#pragma once
#include <string>
#include <vector>

#include "shield/geometry.h"

namespace tp::shield {

enum class ShapeType { Box, Sphere, Cylinder, Capsule, ConvexHull };
const char* shape_type_name(ShapeType t);  // "box", "sphere", "cylinder", "capsule", "convex_hull"

// A convex shape in its own frame, centred on the origin (a hull's points are wherever the scene puts them).
// Cylinders and capsules lie along the local z axis.
struct Shape {
    ShapeType type = ShapeType::Sphere;
    Vec3 half_extents;         // box
    double radius = 0;         // sphere, cylinder, capsule
    double half_length = 0;    // cylinder: half its height; capsule: half the distance between its cap centres
    std::vector<Vec3> points;  // convex hull

    static Shape box(Vec3 half_extents);
    static Shape sphere(double radius);
    static Shape cylinder(double radius, double half_height);
    static Shape capsule(double radius, double half_length);
    static Shape hull(std::vector<Vec3> points);

    // The point of the shape farthest along d (local frame; d need not be a unit vector).
    Vec3 support(Vec3 d) const;
    // max |p| over the shape: how far any of its points is from the local origin.
    double bounding_radius() const;
    // An interior point (local frame): the origin, or a hull's vertex centroid.
    Vec3 center() const;
};

// What one collision query sees: `shape` placed at `from` (and, when swept, the convex hull of it placed at `from`
// and at `to`), grown by `inflate` >= 0 in every direction.
struct ConvexSet {
    const Shape* shape = nullptr;
    Pose from, to;
    bool swept = false;
    double inflate = 0;

    Vec3 support(Vec3 d) const;  // world frame
    Vec3 center() const;         // an interior point, world frame
    Aabb aabb() const;           // exact for the set (six support queries)
};

}  // namespace tp::shield
