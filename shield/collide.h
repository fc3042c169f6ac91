// Narrow phase through libccd's MPR (Minkowski portal refinement): does the tool's convex set meet an obstacle, and
// how deep. Touching counts as meeting (closed sets; depth 0, direction 0).
#pragma once
#include "shield/shape.h"

namespace tp::shield {

struct Contact {
    double depth = 0;  // how far the tool must move along `direction` to only touch the obstacle (MPR estimate)
    Vec3 direction;    // unit vector, or zero when the two only touch
    Vec3 position;     // a point of the contact region, world frame
};

// MPR's boundary tolerance in metres: depths of face contacts come out exact to about this.
constexpr double kMprTolerance = 1e-9;

bool intersects(const ConvexSet& obstacle, const ConvexSet& tool);
// True (and *contact filled) when they meet.
bool penetration(const ConvexSet& obstacle, const ConvexSet& tool, Contact* contact);

}  // namespace tp::shield
