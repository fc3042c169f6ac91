#include "shield/geometry.h"

#include <algorithm>

namespace tp::shield {

Mat3 operator*(const Mat3& a, const Mat3& b) {
    Mat3 r;
    for (int i = 0; i < 3; ++i)
        for (int j = 0; j < 3; ++j) r.m[i][j] = a.m[i][0] * b.m[0][j] + a.m[i][1] * b.m[1][j] + a.m[i][2] * b.m[2][j];
    return r;
}

Mat3 transpose(const Mat3& r) {
    Mat3 t;
    for (int i = 0; i < 3; ++i)
        for (int j = 0; j < 3; ++j) t.m[i][j] = r.m[j][i];
    return t;
}

Mat3 rotation_from_euler(Vec3 e) {
    const double ca = std::cos(e.x), sa = std::sin(e.x), cb = std::cos(e.y), sb = std::sin(e.y);
    const double cc = std::cos(e.z), sc = std::sin(e.z);
    Mat3 r;
    r.m[0][0] = cc * cb;
    r.m[0][1] = cc * sb * sa - sc * ca;
    r.m[0][2] = cc * sb * ca + sc * sa;
    r.m[1][0] = sc * cb;
    r.m[1][1] = sc * sb * sa + cc * ca;
    r.m[1][2] = sc * sb * ca - cc * sa;
    r.m[2][0] = -sb;
    r.m[2][1] = cb * sa;
    r.m[2][2] = cb * ca;
    return r;
}

Vec3 euler_from_rotation(const Mat3& r) {
    const double sb = std::clamp(-r.m[2][0], -1.0, 1.0);
    const double b = std::asin(sb);
    if (std::fabs(sb) > 1.0 - 1e-12) return {std::atan2(-r.m[1][2], r.m[1][1]), b, 0.0};  // gimbal lock: c = 0
    return {std::atan2(r.m[2][1], r.m[2][2]), b, std::atan2(r.m[1][0], r.m[0][0])};
}

double rotation_angle(const Mat3& a, const Mat3& b) {
    const Mat3 d = transpose(a) * b;
    // atan2 of (sin, cos) stays accurate for small angles, where acos((trace - 1) / 2) does not.
    const Vec3 axis{d.m[2][1] - d.m[1][2], d.m[0][2] - d.m[2][0], d.m[1][0] - d.m[0][1]};
    const double trace = d.m[0][0] + d.m[1][1] + d.m[2][2];
    return std::atan2(0.5 * norm(axis), 0.5 * (trace - 1.0));
}

}  // namespace tp::shield
