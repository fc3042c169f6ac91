// Small 3-D geometry for the safety shield: vectors, rotation matrices, poses, axis-aligned boxes. Double precision
// throughout (libccd is built with CCD_DOUBLE). Euler angles follow CALVIN / pybullet: [a, b, c] about x, y, z,
// R = Rz(c) * Ry(b) * Rx(a) (pybullet's getQuaternionFromEuler).
#pragma once
#include <cmath>

namespace tp::shield {

struct Vec3 {
    double x = 0, y = 0, z = 0;
    double operator[](int i) const { return i == 0 ? x : i == 1 ? y : z; }
    double& operator[](int i) { return i == 0 ? x : i == 1 ? y : z; }
};

inline Vec3 operator+(Vec3 a, Vec3 b) { return {a.x + b.x, a.y + b.y, a.z + b.z}; }
inline Vec3 operator-(Vec3 a, Vec3 b) { return {a.x - b.x, a.y - b.y, a.z - b.z}; }
inline Vec3 operator-(Vec3 a) { return {-a.x, -a.y, -a.z}; }
inline Vec3 operator*(double s, Vec3 a) { return {s * a.x, s * a.y, s * a.z}; }
inline double dot(Vec3 a, Vec3 b) { return a.x * b.x + a.y * b.y + a.z * b.z; }
inline Vec3 cross(Vec3 a, Vec3 b) { return {a.y * b.z - a.z * b.y, a.z * b.x - a.x * b.z, a.x * b.y - a.y * b.x}; }
inline double norm(Vec3 a) { return std::sqrt(dot(a, a)); }

// Row-major 3 x 3 matrix; used only for rotations.
struct Mat3 {
    double m[3][3] = {{1, 0, 0}, {0, 1, 0}, {0, 0, 1}};
};

inline Vec3 operator*(const Mat3& r, Vec3 v) {
    return {r.m[0][0] * v.x + r.m[0][1] * v.y + r.m[0][2] * v.z, r.m[1][0] * v.x + r.m[1][1] * v.y + r.m[1][2] * v.z,
            r.m[2][0] * v.x + r.m[2][1] * v.y + r.m[2][2] * v.z};
}
// r^T v without forming the transpose.
inline Vec3 transpose_mul(const Mat3& r, Vec3 v) {
    return {r.m[0][0] * v.x + r.m[1][0] * v.y + r.m[2][0] * v.z, r.m[0][1] * v.x + r.m[1][1] * v.y + r.m[2][1] * v.z,
            r.m[0][2] * v.x + r.m[1][2] * v.y + r.m[2][2] * v.z};
}
Mat3 operator*(const Mat3& a, const Mat3& b);
Mat3 transpose(const Mat3& r);

// R = Rz(e.z) * Ry(e.y) * Rx(e.x).
Mat3 rotation_from_euler(Vec3 e);
// The inverse of rotation_from_euler, with e.y in [-pi/2, pi/2] (used to report poses).
Vec3 euler_from_rotation(const Mat3& r);
// Angle in [0, pi] of the rotation that takes a to b.
double rotation_angle(const Mat3& a, const Mat3& b);

// A rigid placement: world point = rotation * local point + position.
struct Pose {
    Vec3 position;
    Mat3 rotation;
};

struct Aabb {
    Vec3 min, max;
};

inline bool overlaps(const Aabb& a, const Aabb& b) {
    return a.min.x <= b.max.x && b.min.x <= a.max.x && a.min.y <= b.max.y && b.min.y <= a.max.y &&
           a.min.z <= b.max.z && b.min.z <= a.max.z;
}

}  // namespace tp::shield
