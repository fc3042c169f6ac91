#include "shield/shape.h"

#include <algorithm>

namespace tp::shield {

const char* shape_type_name(ShapeType t) {
    switch (t) {
        case ShapeType::Box: return "box";
        case ShapeType::Sphere: return "sphere";
        case ShapeType::Cylinder: return "cylinder";
        case ShapeType::Capsule: return "capsule";
        case ShapeType::ConvexHull: return "convex_hull";
    }
    return "?";
}

Shape Shape::box(Vec3 h) {
    Shape s;
    s.type = ShapeType::Box;
    s.half_extents = h;
    return s;
}
Shape Shape::sphere(double r) {
    Shape s;
    s.type = ShapeType::Sphere;
    s.radius = r;
    return s;
}
Shape Shape::cylinder(double r, double half_height) {
    Shape s;
    s.type = ShapeType::Cylinder;
    s.radius = r;
    s.half_length = half_height;
    return s;
}
Shape Shape::capsule(double r, double half_length) {
    Shape s;
    s.type = ShapeType::Capsule;
    s.radius = r;
    s.half_length = half_length;
    return s;
}
Shape Shape::hull(std::vector<Vec3> points) {
    Shape s;
    s.type = ShapeType::ConvexHull;
    s.points = std::move(points);
    return s;
}

namespace {
double sign_half(double d, double h) { return d >= 0 ? h : -h; }

// r * d / |d|, or zero for d = 0 (any point of a ball is then a valid support point).
Vec3 along(Vec3 d, double r) {
    const double n = norm(d);
    return n > 0 ? (r / n) * d : Vec3{};
}
}  // namespace

Vec3 Shape::support(Vec3 d) const {
    switch (type) {
        case ShapeType::Box: return {sign_half(d.x, half_extents.x), sign_half(d.y, half_extents.y), sign_half(d.z, half_extents.z)};
        case ShapeType::Sphere: return along(d, radius);
        case ShapeType::Cylinder: {
            Vec3 radial = along(Vec3{d.x, d.y, 0}, radius);
            radial.z = sign_half(d.z, half_length);
            return radial;
        }
        case ShapeType::Capsule: return along(d, radius) + Vec3{0, 0, sign_half(d.z, half_length)};
        case ShapeType::ConvexHull: {
            size_t best = 0;
            double best_dot = dot(points[0], d);
            for (size_t i = 1; i < points.size(); ++i) {
                const double v = dot(points[i], d);
                if (v > best_dot) best_dot = v, best = i;
            }
            return points[best];
        }
    }
    return {};
}

double Shape::bounding_radius() const {
    switch (type) {
        case ShapeType::Box: return norm(half_extents);
        case ShapeType::Sphere: return radius;
        case ShapeType::Cylinder: return std::sqrt(radius * radius + half_length * half_length);
        case ShapeType::Capsule: return half_length + radius;
        case ShapeType::ConvexHull: {
            double r = 0;
            for (const Vec3& p : points) r = std::max(r, norm(p));
            return r;
        }
    }
    return 0;
}

Vec3 Shape::center() const {
    if (type != ShapeType::ConvexHull || points.empty()) return {};
    Vec3 c;
    for (const Vec3& p : points) c = c + p;
    return (1.0 / static_cast<double>(points.size())) * c;
}

namespace {
Vec3 placed_support(const Shape& s, const Pose& p, Vec3 d) {
    // Support in the local frame along R^T d, mapped back: the support of R S + t along d.
    return p.rotation * s.support(transpose_mul(p.rotation, d)) + p.position;
}
}  // namespace

Vec3 ConvexSet::support(Vec3 d) const {
    Vec3 best = placed_support(*shape, from, d);
    if (swept) {
        const Vec3 other = placed_support(*shape, to, d);
        if (dot(other, d) > dot(best, d)) best = other;
    }
    return inflate > 0 ? best + along(d, inflate) : best;
}

Vec3 ConvexSet::center() const {
    const Vec3 c0 = from.rotation * shape->center() + from.position;
    if (!swept) return c0;
    const Vec3 c1 = to.rotation * shape->center() + to.position;
    return 0.5 * (c0 + c1);
}

Aabb ConvexSet::aabb() const {
    Aabb box;
    for (int k = 0; k < 3; ++k) {
        Vec3 e;
        e[k] = 1;
        box.max[k] = support(e)[k];
        box.min[k] = support(-e)[k];
    }
    return box;
}

}  // namespace tp::shield
