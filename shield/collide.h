// Narrow phase through libccd's MPR (Minkowski portal refinement): does the tool's convex set meet an obstacle, and
// how deep. Touching counts as meeting (closed sets; depth 0).
#pragma once
#include "shield/shape.h"

namespace tp::shield {

struct Contact {
    double depth = 0;  // moving the tool this far along `direction` leaves it at most touching the obstacle
    Vec3 direction;    // unit vector
    Vec3 position;     // a point of the contact region (MPR's), world frame
};

// MPR's boundary tolerance in metres: depths of face contacts come out exact to about this.
constexpr double kMprTolerance = 1e-9;

bool intersects(const ConvexSet& obstacle, const ConvexSet& tool);
// For a unit d: moving the tool by this much along d leaves it at most touching the obstacle (when > 0).
double separating_distance(const ConvexSet& obstacle, const ConvexSet& tool, Vec3 d);

// True (and *contact filled) when they meet. The depth is the smallest separating distance among MPR's direction
// and the six axis directions of the obstacle, of the tool and of the world, so it never understates the true
// penetration depth; it is exact for face contacts along those axes.
bool penetration(const ConvexSet& obstacle, const ConvexSet& tool, Contact* contact);

}  // namespace tp::shield
