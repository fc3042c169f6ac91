#include "shield/collide.h"

#include <algorithm>

#include <ccd/ccd.h>

namespace tp::shield {
namespace {

void support_fn(const void* obj, const ccd_vec3_t* dir, ccd_vec3_t* out) {
    const Vec3 s = static_cast<const ConvexSet*>(obj)->support(Vec3{dir->v[0], dir->v[1], dir->v[2]});
    out->v[0] = s.x, out->v[1] = s.y, out->v[2] = s.z;
}

void center_fn(const void* obj, ccd_vec3_t* out) {
    const Vec3 c = static_cast<const ConvexSet*>(obj)->center();
    out->v[0] = c.x, out->v[1] = c.y, out->v[2] = c.z;
}

ccd_t make_ccd() {
    ccd_t ccd;
    CCD_INIT(&ccd);
    ccd.support1 = ccd.support2 = support_fn;
    ccd.center1 = ccd.center2 = center_fn;
    ccd.mpr_tolerance = kMprTolerance;
    return ccd;
}

}  // namespace

bool intersects(const ConvexSet& obstacle, const ConvexSet& tool) {
    static const ccd_t ccd = make_ccd();
    return ccdMPRIntersect(&obstacle, &tool, &ccd) == 1;
}

double separating_distance(const ConvexSet& obstacle, const ConvexSet& tool, Vec3 d) {
    return dot(obstacle.support(d), d) - dot(tool.support(-d), d);
}

bool penetration(const ConvexSet& obstacle, const ConvexSet& tool, Contact* contact) {
    static const ccd_t ccd = make_ccd();
    ccd_real_t depth = 0;
    ccd_vec3_t dir, pos;
    if (ccdMPRPenetration(&obstacle, &tool, &ccd, &depth, &dir, &pos) != 0) return false;
    contact->depth = depth;
    contact->direction = {dir.v[0], dir.v[1], dir.v[2]};
    contact->position = {pos.v[0], pos.v[1], pos.v[2]};
    // MPR searches along the line between the two centres, so when that line is not the way out (centres that
    // coincide, a tool deep in a thin wall) its depth can be far too large. Any unit d gives a separating move of
    // separating_distance(d); try the axes of both shapes and of the world and keep the shortest.
    const Mat3* frames[3] = {&obstacle.to.rotation, &tool.to.rotation, nullptr};
    for (const Mat3* r : frames)
        for (int k = 0; k < 3; ++k)
            for (double sign : {1.0, -1.0}) {
                Vec3 d;
                d[k] = sign;
                if (r) d = *r * d;
                const double h = std::max(0.0, separating_distance(obstacle, tool, d));
                if (h < contact->depth || (contact->depth == 0 && norm(contact->direction) == 0 && h == 0)) {
                    contact->depth = h;
                    contact->direction = d;
                }
            }
    return true;
}

}  // namespace tp::shield
