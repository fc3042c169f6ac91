// Rectified-flow sampling (spec 4, 9.8): dz/dt = v(z, t) integrated from t = 1 (noise) to t = 0 (actions).
#pragma once
#include <cstdint>
#include <functional>
#include <vector>

namespace tp {

// The documented noise generator behind `--seed`: SplitMix64 (Steele, Lea, Flood 2014) gives 64-bit words;
// u = (word >> 11) * 2^-53 in [0, 1); pairs (u1, u2) -> Box-Muller z0 = sqrt(-2 ln(1 - u1)) cos(2 pi u2),
// z1 = ... sin(2 pi u2), computed in double and rounded to float.
void gaussian_noise(uint64_t seed, float* out, int n);

using VelocityFn = std::function<void(const float* z, float t, float* v)>;

// Fixed-step Euler from t = 1 to 0 in n_steps: t_i = 1 - i / n, z <- z - (1/n) v(z, t_i). z is updated in place;
// velocities (optional) receives each step's v.
void euler_sample(const VelocityFn& velocity, float* z, int n, int n_steps, std::vector<std::vector<float>>* velocities);

}  // namespace tp
