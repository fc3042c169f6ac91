// The SUNDIALS 6.4 samplers: CVODE (Adams, BDF) and ARKODE's ARKStep in explicit mode (adaptive, or a fixed-step
// built-in Butcher table). The only file of the project that includes SUNDIALS.
//
// Known wrong-result bugs of Debian's 6.4.1 this file avoids (../shared/docs/dependencies.md section 1):
//  - ERKStep treats every table with c_s = 1 as FSAL and reuses a stale stage (upstream issue #311): ERKStep is
//    never used; explicit RK goes through ARKStepCreate(f, NULL, ...), which computes every stage.
//  - With the default Hermite interpolant, the value returned at the stop time of some fixed-step runs is wrong
//    (low-order tables): the Lagrange interpolant is selected for every ARKStep run.
//  - Time runs backwards (t = 1 -> 0): fixed steps are negative.
//  - CVODE's default Newton solver needs a linear solver: Adams gets the fixed-point solver (non-stiff), BDF gets
//    Newton with a dense linear solver and our own difference-quotient Jacobian.
// tests/sampler_test.cpp checks every path against exact solutions and hand-computed RK values.
#include <arkode/arkode_arkstep.h>
#include <arkode/arkode_butcher_erk.h>
#include <cvode/cvode.h>
#include <cvode/cvode_ls.h>
#include <nvector/nvector_serial.h>
#include <sundials/sundials_context.h>
#include <sunlinsol/sunlinsol_dense.h>
#include <sunmatrix/sunmatrix_dense.h>
#include <sunnonlinsol/sunnonlinsol_fixedpoint.h>

#include <cfloat>
#include <cmath>
#include <exception>
#include <string>
#include <vector>

#include "base/error.h"
#include "runtime/samplers/counted_velocity.h"
#include "runtime/samplers/sampler.h"

namespace tp {
namespace {

// A solver may not take more steps than this; the tightest tolerances the tools use need a few hundred.
constexpr long kMaxSolverSteps = 200000;
// Steps between Jacobian refreshes of cvode-bdf (CVODE's default is 51).
constexpr long kJacobianEvalSteps = 1000;

// What the C callbacks need. Exceptions never cross SUNDIALS' C frames: they are caught, stored, and re-thrown
// after the solver returns.
struct Callback {
    CountedVelocity vel;
    int dim;
    std::vector<float> z, v, z_jac, v_jac;
    std::exception_ptr error;
    std::string solver_message;
};

int rhs(sunrealtype t, N_Vector y, N_Vector ydot, void* user) {
    Callback& cb = *static_cast<Callback*>(user);
    if (cb.error) return -1;  // CVODE's fixed-point path keeps retrying after a failed call; stay failed, uncounted
    const sunrealtype* yy = N_VGetArrayPointer(y);
    sunrealtype* out = N_VGetArrayPointer(ydot);
    for (int i = 0; i < cb.dim; ++i) {
        if (!std::isfinite(yy[i])) return 1;  // recoverable: the solver retries with a smaller step
        cb.z[i] = static_cast<float>(yy[i]);
    }
    try {
        cb.vel(cb.z.data(), t, cb.v.data());
    } catch (...) {
        cb.error = std::current_exception();
        return -1;
    }
    for (int i = 0; i < cb.dim; ++i) out[i] = cb.v[i];
    return 0;
}

// J[i][j] = (v(z + d_j e_j) - v(z))_i / d_j with d_j = sqrt(FLT_EPSILON) * max(|z_j|, 1): the velocity is
// computed in float32, so CVODE's own increment (sqrt of the double epsilon) would vanish in the rounding of z.
int jacobian(sunrealtype t, N_Vector y, N_Vector fy, SUNMatrix J, void* user, N_Vector, N_Vector, N_Vector) {
    Callback& cb = *static_cast<Callback*>(user);
    if (cb.error) return -1;
    const sunrealtype* yy = N_VGetArrayPointer(y);
    const sunrealtype* f0 = N_VGetArrayPointer(fy);
    for (int i = 0; i < cb.dim; ++i) cb.z_jac[i] = static_cast<float>(yy[i]);
    try {
        for (int j = 0; j < cb.dim; ++j) {
            const float zj = cb.z_jac[j];
            const double d = std::sqrt(static_cast<double>(FLT_EPSILON)) * std::max(1.0, std::fabs(double(zj)));
            cb.z_jac[j] = static_cast<float>(zj + d);
            const double step = double(cb.z_jac[j]) - double(zj);
            cb.vel(cb.z_jac.data(), t, cb.v_jac.data());
            cb.z_jac[j] = zj;
            sunrealtype* col = SUNDenseMatrix_Column(J, j);
            for (int i = 0; i < cb.dim; ++i) col[i] = (cb.v_jac[i] - f0[i]) / step;
        }
    } catch (...) {
        cb.error = std::current_exception();
        return -1;
    }
    return 0;
}

void error_handler(int, const char* module, const char* function, char* msg, void* user) {
    static_cast<Callback*>(user)->solver_message = std::string(module) + " " + function + ": " + msg;
}

// Owns every SUNDIALS object of one integration and frees them in reverse order.
struct Solver {
    SUNContext ctx = nullptr;
    N_Vector y = nullptr;
    SUNMatrix A = nullptr;
    SUNLinearSolver ls = nullptr;
    SUNNonlinearSolver nls = nullptr;
    void* cvode = nullptr;
    void* arkode = nullptr;
    ~Solver() {
        if (cvode) CVodeFree(&cvode);
        if (arkode) ARKStepFree(&arkode);
        if (nls) SUNNonlinSolFree(nls);
        if (ls) SUNLinSolFree(ls);
        if (A) SUNMatDestroy(A);
        if (y) N_VDestroy(y);
        if (ctx) SUNContext_Free(&ctx);
    }
};

struct FlagCheck {
    const SamplerSpec& spec;
    const Callback& cb;
    void operator()(int flag, const char* call) const {
        if (cb.error) std::rethrow_exception(cb.error);
        if (flag < 0)
            fail("sampler ", sampler_spec_string(spec), ": SUNDIALS ", call, " failed (flag ", flag, ")",
                 cb.solver_message.empty() ? "" : ": ", cb.solver_message);
    }
    void operator()(const void* p, const char* call) const {
        if (!p) fail("sampler ", sampler_spec_string(spec), ": SUNDIALS ", call, " returned NULL (out of memory?)");
    }
};

void run_cvode(const SamplerSpec& spec, Solver& s, Callback& cb, const FlagCheck& check, SamplerStats& stats) {
    const bool bdf = spec.method == SamplerMethod::CvodeBdf;
    s.cvode = CVodeCreate(bdf ? CV_BDF : CV_ADAMS, s.ctx);
    check(s.cvode, "CVodeCreate");
    check(CVodeSetErrHandlerFn(s.cvode, error_handler, &cb), "CVodeSetErrHandlerFn");
    check(CVodeInit(s.cvode, rhs, 1.0, s.y), "CVodeInit");
    check(CVodeSetUserData(s.cvode, &cb), "CVodeSetUserData");
    check(CVodeSStolerances(s.cvode, spec.rtol, spec.atol), "CVodeSStolerances");
    if (bdf) {
        s.A = SUNDenseMatrix(cb.dim, cb.dim, s.ctx);
        check(s.A, "SUNDenseMatrix");
        s.ls = SUNLinSol_Dense(s.y, s.A, s.ctx);
        check(s.ls, "SUNLinSol_Dense");
        check(CVodeSetLinearSolver(s.cvode, s.ls, s.A), "CVodeSetLinearSolver");
        check(CVodeSetJacFn(s.cvode, jacobian), "CVodeSetJacFn");
        // A Jacobian costs `dim` velocity evaluations. CVODE's default refreshes it every 51 steps, which on the
        // policy's field (not stiff, steps limited by the time embedding's wiggles) was half of all evaluations;
        // CVODE still refreshes it at once whenever Newton fails to converge.
        check(CVodeSetJacEvalFrequency(s.cvode, kJacobianEvalSteps), "CVodeSetJacEvalFrequency");
    } else {
        s.nls = SUNNonlinSol_FixedPoint(s.y, 0, s.ctx);
        check(s.nls, "SUNNonlinSol_FixedPoint");
        check(CVodeSetNonlinearSolver(s.cvode, s.nls), "CVodeSetNonlinearSolver");
    }
    check(CVodeSetMaxNumSteps(s.cvode, kMaxSolverSteps), "CVodeSetMaxNumSteps");
    check(CVodeSetStopTime(s.cvode, 0.0), "CVodeSetStopTime");
    // One step at a time, so that an error in the velocity ends the integration at the step it happened in.
    sunrealtype t = 1.0;
    while (t > 0.0) check(CVode(s.cvode, 0.0, s.y, &t, CV_ONE_STEP), "CVode");
    if (t != 0.0) fail("sampler ", sampler_spec_string(spec), ": CVODE stopped at t = ", t, " instead of 0");
    long steps = 0, err_fails = 0, conv_fails = 0, nfe = 0, jac = 0, nfe_ls = 0;
    CVodeGetNumSteps(s.cvode, &steps);
    CVodeGetNumErrTestFails(s.cvode, &err_fails);
    CVodeGetNumNonlinSolvConvFails(s.cvode, &conv_fails);
    CVodeGetNumRhsEvals(s.cvode, &nfe);
    if (bdf) {
        CVodeGetNumJacEvals(s.cvode, &jac);
        CVodeGetNumLinRhsEvals(s.cvode, &nfe_ls);  // 0 with our own Jacobian; its calls are in our count
    }
    stats.steps = steps;
    stats.failed_steps = err_fails + conv_fails;
    stats.jacobian_evals = jac;
    stats.solver_nfe = nfe + nfe_ls;
}

void run_arkode(const SamplerSpec& spec, Solver& s, Callback& cb, const FlagCheck& check, SamplerStats& stats) {
    s.arkode = ARKStepCreate(rhs, nullptr, 1.0, s.y, s.ctx);  // explicit only: the ERKStep FSAL bug stays out
    check(s.arkode, "ARKStepCreate");
    check(ARKStepSetErrHandlerFn(s.arkode, error_handler, &cb), "ARKStepSetErrHandlerFn");
    check(ARKStepSetUserData(s.arkode, &cb), "ARKStepSetUserData");
    check(ARKStepSetInterpolantType(s.arkode, ARK_INTERP_LAGRANGE), "ARKStepSetInterpolantType");
    if (spec.method == SamplerMethod::ArkodeFixed) {
        const std::string name = "ARKODE_" + spec.table;
        ARKodeButcherTable B = ARKodeButcherTable_LoadERKByName(name.c_str());
        if (!B) fail("sampler ", sampler_spec_string(spec), ": SUNDIALS has no explicit table ", name);
        const int flag = ARKStepSetTables(s.arkode, B->q, B->p, nullptr, B);  // ARKStep keeps its own copy
        ARKodeButcherTable_Free(B);
        check(flag, "ARKStepSetTables");
        check(ARKStepSetFixedStep(s.arkode, -1.0 / spec.steps), "ARKStepSetFixedStep");
        // Fixed steps never run out of budget: allow the N steps plus a round-off sliver before t = 0.
        check(ARKStepSetMaxNumSteps(s.arkode, spec.steps + 2), "ARKStepSetMaxNumSteps");
    } else {
        check(ARKStepSStolerances(s.arkode, spec.rtol, spec.atol), "ARKStepSStolerances");
        check(ARKStepSetMaxNumSteps(s.arkode, kMaxSolverSteps), "ARKStepSetMaxNumSteps");
    }
    check(ARKStepSetStopTime(s.arkode, 0.0), "ARKStepSetStopTime");
    sunrealtype t = 1.0;
    while (t > 0.0) check(ARKStepEvolve(s.arkode, 0.0, s.y, &t, ARK_ONE_STEP), "ARKStepEvolve");
    if (t != 0.0) fail("sampler ", sampler_spec_string(spec), ": ARKODE stopped at t = ", t, " instead of 0");
    long steps = 0, err_fails = 0, nfe_e = 0, nfe_i = 0;
    ARKStepGetNumSteps(s.arkode, &steps);
    ARKStepGetNumErrTestFails(s.arkode, &err_fails);
    ARKStepGetNumRhsEvals(s.arkode, &nfe_e, &nfe_i);
    stats.steps = steps;
    stats.failed_steps = err_fails;
    stats.solver_nfe = nfe_e + nfe_i;
}

}  // namespace

void sample_flow_sundials(const SamplerSpec& spec, VelocityRef velocity, float* z, int dim, SamplerStats& stats,
                          std::vector<std::vector<float>>* velocities) {
    Callback cb{CountedVelocity{velocity, dim, spec, stats, velocities}, dim, {}, {}, {}, {}, nullptr, {}};
    cb.z.resize(dim);
    cb.v.resize(dim);
    cb.z_jac.resize(dim);
    cb.v_jac.resize(dim);
    const FlagCheck check{spec, cb};
    Solver s;
    check(SUNContext_Create(nullptr, &s.ctx), "SUNContext_Create");
    s.y = N_VNew_Serial(dim, s.ctx);
    check(s.y, "N_VNew_Serial");
    sunrealtype* y = N_VGetArrayPointer(s.y);
    for (int i = 0; i < dim; ++i) y[i] = z[i];
    if (spec.method == SamplerMethod::CvodeAdams || spec.method == SamplerMethod::CvodeBdf)
        run_cvode(spec, s, cb, check, stats);
    else
        run_arkode(spec, s, cb, check, stats);
    for (int i = 0; i < dim; ++i) z[i] = static_cast<float>(y[i]);
}

}  // namespace tp
