#include "runtime/sampler.h"

#include <cmath>

#include "base/error.h"

namespace tp {

namespace {
uint64_t splitmix64(uint64_t& state) {
    uint64_t z = (state += 0x9E3779B97F4A7C15ull);
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
    return z ^ (z >> 31);
}
}  // namespace

void gaussian_noise(uint64_t seed, float* out, int n) {
    uint64_t state = seed;
    const double two_pi = 6.283185307179586476925286766559;
    for (int i = 0; i < n; i += 2) {
        const double u1 = static_cast<double>(splitmix64(state) >> 11) * 0x1.0p-53;
        const double u2 = static_cast<double>(splitmix64(state) >> 11) * 0x1.0p-53;
        const double r = std::sqrt(-2.0 * std::log(1.0 - u1));
        out[i] = static_cast<float>(r * std::cos(two_pi * u2));
        if (i + 1 < n) out[i + 1] = static_cast<float>(r * std::sin(two_pi * u2));
    }
}

void euler_sample(const VelocityFn& velocity, float* z, int n, int n_steps,
                  std::vector<std::vector<float>>* velocities) {
    if (n_steps < 1) fail("sampler: need at least 1 step, got ", n_steps);
    std::vector<float> v(n);
    const float dt = 1.0f / static_cast<float>(n_steps);
    if (velocities) velocities->clear();
    for (int i = 0; i < n_steps; ++i) {
        // t = i/n for i = n..1, as FLOWER's loop computes it
        const float t = static_cast<float>(n_steps - i) / static_cast<float>(n_steps);
        velocity(z, t, v.data());
        for (int k = 0; k < n; ++k) z[k] -= dt * v[k];
        if (velocities) velocities->push_back(v);
    }
}

}  // namespace tp
