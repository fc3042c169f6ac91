// The fixed-step samplers (Euler, Heun, explicit midpoint, classic RK4), the dispatch to SUNDIALS, and the
// documented noise generator. Time runs backwards: a step goes from t to t - h with h = 1/N, z <- z - h * (...).
#include <chrono>
#include <cmath>

#include "base/error.h"
#include "runtime/samplers/counted_velocity.h"
#include "runtime/samplers/sampler.h"

namespace tp {
namespace {

uint64_t splitmix64(uint64_t& state) {
    uint64_t z = (state += 0x9E3779B97F4A7C15ull);
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
    return z ^ (z >> 31);
}

// An explicit Runge-Kutta table whose stage s depends only on stage s - 1 (true of Heun, midpoint and RK4):
// z_s = y - h a[s] k_{s-1}, k_s = v(z_s, t - c[s] h), y <- y - h sum_s b[s] k_s.
struct ChainTable {
    int stages;
    double a[4], b[4], c[4];
};
constexpr ChainTable kHeun = {2, {0, 1}, {0.5, 0.5}, {0, 1}};
constexpr ChainTable kMidpoint = {2, {0, 0.5}, {0, 1}, {0, 0.5}};
constexpr ChainTable kRk4 = {4, {0, 0.5, 0.5, 1}, {1.0 / 6, 1.0 / 3, 1.0 / 3, 1.0 / 6}, {0, 0.5, 0.5, 1}};

// FLOWER's loop (spec 4): t = i/N for i = N..1 in float, z <- z - (1/N) v, float arithmetic throughout.
void euler(int n_steps, CountedVelocity& vel, float* z, int dim, SamplerWorkspace& ws) {
    ws.k.resize(dim);
    const float dt = 1.0f / static_cast<float>(n_steps);
    for (int i = 0; i < n_steps; ++i) {
        const float t = static_cast<float>(n_steps - i) / static_cast<float>(n_steps);
        vel(z, t, ws.k.data());
        for (int j = 0; j < dim; ++j) z[j] -= dt * ws.k[j];
    }
}

void chain_rk(const ChainTable& tab, int n_steps, CountedVelocity& vel, float* z, int dim, SamplerWorkspace& ws) {
    ws.y.resize(dim);
    ws.k_sum.resize(dim);
    ws.k.resize(dim);
    ws.stage_z.resize(dim);
    for (int j = 0; j < dim; ++j) ws.y[j] = z[j];
    const double h = 1.0 / n_steps;
    for (int i = 0; i < n_steps; ++i) {
        const double t = static_cast<double>(n_steps - i) / n_steps;  // exact grid times; the last step ends at 0
        for (int j = 0; j < dim; ++j) ws.k_sum[j] = 0;
        for (int s = 0; s < tab.stages; ++s) {
            for (int j = 0; j < dim; ++j)
                ws.stage_z[j] = static_cast<float>(s == 0 ? ws.y[j] : ws.y[j] - h * tab.a[s] * ws.k[j]);
            const double ts = tab.c[s] == 0 ? t : (tab.c[s] == 1 ? static_cast<double>(n_steps - i - 1) / n_steps
                                                                  : static_cast<double>(2 * (n_steps - i) - 1) / (2.0 * n_steps));
            vel(ws.stage_z.data(), ts, ws.k.data());
            if (tab.b[s] != 0)
                for (int j = 0; j < dim; ++j) ws.k_sum[j] += tab.b[s] * ws.k[j];
        }
        for (int j = 0; j < dim; ++j) ws.y[j] -= h * ws.k_sum[j];
    }
    for (int j = 0; j < dim; ++j) z[j] = static_cast<float>(ws.y[j]);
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

void sample_flow(const SamplerSpec& spec, VelocityRef velocity, float* z, int dim, SamplerWorkspace& ws,
                 SamplerStats& stats, std::vector<std::vector<float>>* velocities) {
    const auto t0 = std::chrono::steady_clock::now();
    stats = SamplerStats();
    if (velocities) velocities->clear();
    if (spec.method == SamplerMethod::ModelDefault)
        fail("sampler: internal error, the model's default spec was not resolved (resolve_sampler_spec)");
    if (spec.is_sundials()) {
        sample_flow_sundials(spec, velocity, z, dim, stats, velocities);
    } else {
        if (spec.steps < 1) fail("sampler ", sampler_spec_string(spec), ": need at least 1 step");
        CountedVelocity vel{velocity, dim, spec, stats, velocities};
        switch (spec.method) {
            case SamplerMethod::Euler: euler(spec.steps, vel, z, dim, ws); break;
            case SamplerMethod::Heun: chain_rk(kHeun, spec.steps, vel, z, dim, ws); break;
            case SamplerMethod::Midpoint: chain_rk(kMidpoint, spec.steps, vel, z, dim, ws); break;
            default: chain_rk(kRk4, spec.steps, vel, z, dim, ws); break;
        }
        stats.steps = spec.steps;
    }
    stats.wall_ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
}

}  // namespace tp
