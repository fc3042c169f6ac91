// Samplers of the rectified flow (spec 4): integrate dz/dt = v(z, t) from t = 1 (noise) to t = 0 (actions).
// One interface for every method, chosen by a spec string:
//   fixed step, implemented here (fixed_step.cpp):  euler:N (FLOWER's default, euler:4), heun:N, midpoint:N, rk4:N
//   SUNDIALS 6.4 (sundials.cpp, the only file that includes or links SUNDIALS):
//     cvode-adams:RTOL[:ATOL]   CVODE Adams-Moulton with the fixed-point nonlinear solver
//     cvode-bdf:RTOL[:ATOL]     CVODE BDF with Newton iteration, a dense linear solver and a difference-quotient
//                               Jacobian sized for a float32 velocity
//     arkode-erk:RTOL[:ATOL]    adaptive explicit RK (ARKStep in explicit mode, default order-4 table)
//     arkode-fixed:TABLE:N      N fixed steps of a built-in explicit Butcher table (ARKStep in explicit mode)
// The velocity is the only model call; a sampler never allocates from the model's side (the caller's closure
// does the work). Every path is tested against exact solutions in tests/sampler_test.cpp.
#pragma once
#include <cstdint>
#include <string>
#include <vector>

#include "kernels/function_ref.h"

namespace tp {

// The documented noise generator behind `--seed`: SplitMix64 (Steele, Lea, Flood 2014) gives 64-bit words;
// u = (word >> 11) * 2^-53 in [0, 1); pairs (u1, u2) -> Box-Muller z0 = sqrt(-2 ln(1 - u1)) cos(2 pi u2),
// z1 = ... sin(2 pi u2), computed in double and rounded to float.
void gaussian_noise(uint64_t seed, float* out, int n);

enum class SamplerMethod { ModelDefault, Euler, Heun, Midpoint, Rk4, CvodeAdams, CvodeBdf, ArkodeErk, ArkodeFixed };

// A parsed spec. ModelDefault (the default-constructed value) means euler:num_sampling_steps of the model.
struct SamplerSpec {
    SamplerMethod method = SamplerMethod::ModelDefault;
    int steps = 0;             // fixed-step methods and arkode-fixed
    double rtol = 0, atol = 0; // adaptive methods (atol defaults to rtol * 1e-2)
    std::string table;         // arkode-fixed: a name from sampler_table_names(), without the ARKODE_ prefix

    bool is_sundials() const;
    bool operator==(const SamplerSpec& o) const;
};

// Parses "euler:4", "rk4:16", "cvode-bdf:1e-8", "cvode-adams:1e-6:1e-9", "arkode-fixed:ZONNEVELD_5_3_4:8".
// Anything else throws tp::Error naming the spec and what is allowed; nothing is replaced by a default.
SamplerSpec parse_sampler_spec(const std::string& text);
// The canonical text of a spec ("euler:4", "cvode-bdf:1e-08:1e-10"); ModelDefault gives "default".
std::string sampler_spec_string(const SamplerSpec& spec);
// ModelDefault -> euler:default_steps; any other spec is returned unchanged.
SamplerSpec resolve_sampler_spec(const SamplerSpec& spec, int default_steps);
// The explicit Butcher tables arkode-fixed accepts (SUNDIALS 6.4.1's built-in ERK tables).
const std::vector<std::string>& sampler_table_names();
// One line listing the accepted forms (for --help and error messages).
const char* sampler_spec_help();

struct SamplerStats {
    long nfe = 0;           // velocity evaluations, counted at the call (for SUNDIALS: equal to its own count)
    long steps = 0;         // accepted steps
    long failed_steps = 0;  // SUNDIALS: error-test plus nonlinear-convergence failures; fixed step: 0
    long jacobian_evals = 0;  // cvode-bdf: Jacobian evaluations (each costs `dim` velocity evaluations)
    long solver_nfe = 0;    // SUNDIALS' own count of its RHS calls (nfe = solver_nfe + jacobian_evals * dim)
    double wall_ms = 0;     // the whole integration, velocity evaluations included
};

// The velocity function v(z, t): z and v hold `dim` floats. A non-owning reference (a lambda converts to it
// without allocating, unlike std::function), so the default path keeps PolicyState's no-allocation contract.
using VelocityRef = FunctionRef<void(const float* z, double t, float* v)>;

// Buffers of the fixed-step methods, sized on first use and reused (owned by the per-run state).
struct SamplerWorkspace {
    std::vector<double> y, k_sum;           // state and the weighted sum of stages (heun / midpoint / rk4)
    std::vector<float> stage_z, k;          // the velocity's input and output
};

// Integrates z (dim floats, the state at t = 1) to t = 0 in place. velocities, when given, receives every
// velocity evaluation in call order (for euler:N, the N steps' v). Errors (a non-finite velocity, a solver failure)
// throw tp::Error naming the spec.
//   euler:N     t_i = (N - i) / N in float, z <- z - (1/N) v(z, t_i), all in float: FLOWER's loop, bit for bit.
//   heun / midpoint / rk4: the state and the stage combinations are kept in double; each stage's input is rounded
//               to float for the velocity. The last step ends exactly at t = 0.
void sample_flow(const SamplerSpec& spec, VelocityRef velocity, float* z, int dim, SamplerWorkspace& ws,
                 SamplerStats& stats, std::vector<std::vector<float>>* velocities = nullptr);

// The SUNDIALS paths (sundials.cpp); sample_flow dispatches here. They create and free the solver's memory per
// call, so unlike the fixed-step methods they allocate.
void sample_flow_sundials(const SamplerSpec& spec, VelocityRef velocity, float* z, int dim, SamplerStats& stats,
                          std::vector<std::vector<float>>* velocities);

}  // namespace tp
