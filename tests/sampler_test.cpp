// The samplers on analytic fields with known solutions, integrated backwards from t = 1 to t = 0 as the policy
// does: each fixed-step method shows its order, each adaptive solver meets its tolerance, BDF handles a stiff
// system, NFE counts are what the methods imply, SUNDIALS' own counts agree with ours, and bad specs are errors.
#include <cmath>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <string>
#include <vector>

#include <gtest/gtest.h>

#include "base/error.h"
#include "runtime/samplers/sampler.h"
#include "tests/test_expect.h"
#include "tests/test_util.h"
#include "tests/test_util.h"

namespace {

// dz/dt = A z + b(t) with the manufactured solution z*(t): b = z*' - A z*. A mixes a decaying rotation and a
// growing one, so both directions of time matter.
struct LinearField {
    static constexpr int kDim = 4;
    double A[kDim][kDim] = {{-1, 2, 0, 0}, {-2, -1, 0, 0}, {0, 0, 0.5, 1}, {0, 0, -1, 0.5}};
    static void exact(double t, double* z) {
        z[0] = std::sin(2 * t);
        z[1] = std::cos(3 * t);
        z[2] = std::exp(-t);
        z[3] = t * t * t - t;
    }
    static void exact_dot(double t, double* z) {
        z[0] = 2 * std::cos(2 * t);
        z[1] = -3 * std::sin(3 * t);
        z[2] = -std::exp(-t);
        z[3] = 3 * t * t - 1;
    }
    std::vector<double> times;  // every t the sampler asked for
    void operator()(const float* z, double t, float* v) {
        times.push_back(t);
        double zs[kDim], zd[kDim];
        exact(t, zs);
        exact_dot(t, zd);
        for (int i = 0; i < kDim; ++i) {
            double acc = zd[i];
            for (int j = 0; j < kDim; ++j) acc += A[i][j] * (static_cast<double>(z[j]) - zs[j]);
            v[i] = static_cast<float>(acc);
        }
    }
};

// Stiff in the direction the policy integrates: dz/dt = L (z - g(t)) + g'(t) with L's eigenvalues at 500 and
// 1000 +- 300i, so from t = 1 back to 0 every deviation from z = g decays like exp(-1000 |dt|).
struct StiffField {
    static constexpr int kDim = 3;
    double L[kDim][kDim] = {{500, 0, 0}, {0, 1000, 300}, {0, -300, 1000}};
    static void exact(double t, double* z) {
        z[0] = std::cos(t);
        z[1] = std::sin(2 * t);
        z[2] = t * t;
    }
    void operator()(const float* z, double t, float* v) {
        double g[kDim];
        exact(t, g);
        const double gd[kDim] = {-std::sin(t), 2 * std::cos(2 * t), 2 * t};
        for (int i = 0; i < kDim; ++i) {
            double acc = gd[i];
            for (int j = 0; j < kDim; ++j) acc += L[i][j] * (static_cast<double>(z[j]) - g[j]);
            v[i] = static_cast<float>(acc);
        }
    }
};

struct Outcome {
    double err = 0;  // max abs error at t = 0 against the exact solution
    tp::SamplerStats stats;
    std::vector<double> times;
};

template <class Field>
Outcome solve(const std::string& spec_text) {
    Field f;
    double z1[Field::kDim], z0[Field::kDim];
    Field::exact(1.0, z1);
    Field::exact(0.0, z0);
    std::vector<float> z(z1, z1 + Field::kDim);
    tp::SamplerWorkspace ws;
    Outcome o;
    tp::sample_flow(tp::parse_sampler_spec(spec_text), f, z.data(), Field::kDim, ws, o.stats);
    for (int i = 0; i < Field::kDim; ++i) o.err = tp_test::max_nan(o.err, std::fabs(z[i] - z0[i]));
    if constexpr (std::is_same_v<Field, LinearField>) o.times = f.times;
    return o;
}

// Least-squares slope of log(error) against log(N): -order.
double observed_order(const std::string& method, const std::vector<int>& steps) {
    double sx = 0, sy = 0, sxx = 0, sxy = 0;
    for (int n : steps) {
        const Outcome o = solve<LinearField>(method + ":" + std::to_string(n));
        const double x = std::log(double(n)), y = std::log(o.err);
        sx += x;
        sy += y;
        sxx += x * x;
        sxy += x * y;
        std::printf("  %s:%d  error %.3e  nfe %ld\n", method.c_str(), n, o.err, o.stats.nfe);
    }
    const double k = double(steps.size());
    return -(k * sxy - sx * sy) / (k * sxx - sx * sx);
}

TEST(SamplerSpec, ParsesEveryFormAndPrintsItCanonically) {
    EXPECT_EQ(tp::sampler_spec_string(tp::parse_sampler_spec("euler:4")), "euler:4");
    EXPECT_EQ(tp::sampler_spec_string(tp::parse_sampler_spec("rk4:256")), "rk4:256");
    EXPECT_EQ(tp::sampler_spec_string(tp::parse_sampler_spec("heun:3")), "heun:3");
    EXPECT_EQ(tp::sampler_spec_string(tp::parse_sampler_spec("midpoint:7")), "midpoint:7");
    EXPECT_EQ(tp::sampler_spec_string(tp::parse_sampler_spec("cvode-bdf:1e-10:1e-12")), "cvode-bdf:1e-10:1e-12");
    EXPECT_EQ(tp::sampler_spec_string(tp::parse_sampler_spec("cvode-adams:1e-6")), "cvode-adams:1e-6:1e-8");
    EXPECT_EQ(tp::sampler_spec_string(tp::parse_sampler_spec("arkode-erk:0.001")), "arkode-erk:0.001:1e-5");
    EXPECT_EQ(tp::sampler_spec_string(tp::parse_sampler_spec("arkode-fixed:ZONNEVELD_5_3_4:8")),
              "arkode-fixed:ZONNEVELD_5_3_4:8");
    EXPECT_EQ(tp::sampler_spec_string(tp::parse_sampler_spec("arkode-fixed:ARKODE_DORMAND_PRINCE_7_4_5:2")),
              "arkode-fixed:DORMAND_PRINCE_7_4_5:2");
    const tp::SamplerSpec s = tp::parse_sampler_spec("cvode-adams:1e-6:1e-9");
    EXPECT_EQ(s.method, tp::SamplerMethod::CvodeAdams);
    EXPECT_EQ(s.rtol, 1e-6);
    EXPECT_EQ(s.atol, 1e-9);
    EXPECT_TRUE(s.is_sundials());
    EXPECT_FALSE(tp::parse_sampler_spec("rk4:2").is_sundials());
    // the model's default resolves to euler with the model's step count
    EXPECT_EQ(tp::sampler_spec_string(tp::resolve_sampler_spec(tp::SamplerSpec(), 4)), "euler:4");
    EXPECT_EQ(tp::sampler_spec_string(tp::resolve_sampler_spec(tp::parse_sampler_spec("heun:2"), 4)), "heun:2");
}

TEST(SamplerSpec, BadSpecsAreErrorsNamingTheSpecAndWhatIsAllowed) {
    using tp_test::expect_error;
    auto parse = [](const char* s) { return [s] { tp::parse_sampler_spec(s); }; };
    expect_error(parse("rk5:4"), {"'rk5:4'", "unknown method 'rk5'", "allowed", "euler:N", "cvode-bdf:RTOL"});
    expect_error(parse("euler:0"), {"'euler:0'", "outside 1..100000", "allowed"});
    expect_error(parse("euler:abc"), {"'euler:abc'", "'abc' is not a whole number"});
    expect_error(parse("euler:-3"), {"'euler:-3'", "not a whole number"});
    expect_error(parse("euler:4.5"), {"not a whole number"});
    expect_error(parse("euler"), {"'euler'", "euler:N"});
    expect_error(parse("euler:4:2"), {"'euler:4:2'", "one field"});
    expect_error(parse("cvode-bdf:-1"), {"'cvode-bdf:-1'", "RTOL -1 must be > 0"});
    expect_error(parse("cvode-bdf:0"), {"RTOL 0 must be > 0"});
    expect_error(parse("cvode-bdf:2"), {"RTOL 2 must be < 1"});
    expect_error(parse("cvode-bdf:nan"), {"RTOL 'nan' is not a number"});
    expect_error(parse("cvode-bdf:1e-6:x"), {"ATOL 'x' is not a number"});
    expect_error(parse("cvode-bdf:1e-6:1e-8:3"), {"RTOL[:ATOL]"});
    expect_error(parse("arkode-erk"), {"'arkode-erk'", "RTOL[:ATOL]"});
    expect_error(parse("arkode-fixed:RK4:8"), {"unknown Butcher table 'RK4'", "ZONNEVELD_5_3_4"});
    expect_error(parse("arkode-fixed:ZONNEVELD_5_3_4"), {"arkode-fixed:TABLE:N"});
    expect_error(parse(""), {"no method name"});
    expect_error(parse("EULER:4"), {"unknown method 'EULER'"});
}

TEST(Sampler, EulerIsFlowersLoopInFloat) {
    // v(z, t) = z + t: z <- z - 0.25 (z + t) at t = 1, 0.75, 0.5, 0.25, each product and difference rounded to
    // float exactly as FLOWER's float32 loop rounds them
    std::vector<double> ts;
    auto field = [&](const float* z, double t, float* v) {
        v[0] = z[0] + static_cast<float>(t);
        ts.push_back(t);
    };
    float z = 1.0f;
    tp::SamplerWorkspace ws;
    tp::SamplerStats st;
    std::vector<std::vector<float>> recorded;
    tp::sample_flow(tp::parse_sampler_spec("euler:4"), field, &z, 1, ws, st, &recorded);
    float e = 1.0f;
    for (float t : {1.0f, 0.75f, 0.5f, 0.25f}) e = e - 0.25f * (e + t);
    EXPECT_EQ(z, e);
    EXPECT_EQ(ts, (std::vector<double>{1.0, 0.75, 0.5, 0.25}));
    EXPECT_EQ(st.nfe, 4);
    EXPECT_EQ(st.steps, 4);
    ASSERT_EQ(recorded.size(), 4u);
    EXPECT_EQ(recorded[0][0], 2.0f);
    EXPECT_GE(st.wall_ms, 0.0);
}

TEST(Sampler, FixedStepMethodsShowTheirOrder) {
    EXPECT_NEAR(observed_order("euler", {16, 32, 64, 128}), 1.0, 0.2);
    EXPECT_NEAR(observed_order("heun", {8, 16, 32, 64}), 2.0, 0.2);
    EXPECT_NEAR(observed_order("midpoint", {8, 16, 32, 64}), 2.0, 0.2);
    EXPECT_NEAR(observed_order("rk4", {4, 8, 16}), 4.0, 0.2);
}

TEST(Sampler, FixedStepNfeAndStageTimes) {
    struct Case {
        const char* method;
        int per_step;
    };
    for (const Case& c : {Case{"euler", 1}, Case{"heun", 2}, Case{"midpoint", 2}, Case{"rk4", 4}}) {
        for (int n : {1, 3, 8}) {
            const Outcome o = solve<LinearField>(std::string(c.method) + ":" + std::to_string(n));
            EXPECT_EQ(o.stats.nfe, c.per_step * n) << c.method << ":" << n;
            EXPECT_EQ(o.stats.steps, n);
            EXPECT_EQ(o.stats.failed_steps, 0);
            // backward in time: starts at t = 1, never leaves [0, 1]
            ASSERT_FALSE(o.times.empty());
            EXPECT_EQ(o.times.front(), 1.0);
            for (double t : o.times) {
                EXPECT_GE(t, 0.0);
                EXPECT_LE(t, 1.0);
            }
        }
    }
    // Heun's and RK4's last stage sits exactly at t = 0; the midpoint's last stage at 1 / (2N)
    EXPECT_EQ(solve<LinearField>("heun:4").times.back(), 0.0);
    EXPECT_EQ(solve<LinearField>("rk4:4").times.back(), 0.0);
    EXPECT_EQ(solve<LinearField>("midpoint:4").times.back(), 0.125);
    // RK4 stage times at 1, 7/8, 7/8, 3/4, ...: the grid points of FLOWER's 4-step table are hit exactly
    const std::vector<double> t = solve<LinearField>("rk4:4").times;
    ASSERT_EQ(t.size(), 16u);
    EXPECT_EQ(t[1], 0.875);
    EXPECT_EQ(t[3], 0.75);
    EXPECT_EQ(t[4], 0.75);
}

TEST(Sampler, ArkodeFixedTablesShowTheirOrderAndAvoidTheFsalBug) {
    // HEUN_EULER_2_1_2 is the table ERKStep 6.4.1 gets wrong (c_s = 1 but not FSAL): through ARKStep it must be
    // Heun's method exactly (up to the float rounding of stage inputs), with every stage evaluated.
    for (int n : {4, 8}) {
        const Outcome ark = solve<LinearField>("arkode-fixed:HEUN_EULER_2_1_2:" + std::to_string(n));
        const Outcome own = solve<LinearField>("heun:" + std::to_string(n));
        EXPECT_NEAR(ark.err, own.err, 1e-6) << n << " steps";
        EXPECT_EQ(ark.stats.nfe, ark.stats.solver_nfe);
        EXPECT_EQ(ark.stats.nfe, 2 * n + 1) << "2 stages per step plus ARKStep's initial evaluation; fewer means "
                                               "the FSAL bug";
        EXPECT_EQ(ark.stats.steps, n);
    }
    EXPECT_NEAR(observed_order("arkode-fixed:HEUN_EULER_2_1_2", {8, 16, 32}), 2.0, 0.2);
    EXPECT_NEAR(observed_order("arkode-fixed:KNOTH_WOLKE_3_3", {4, 8, 16}), 3.0, 0.2);
    EXPECT_NEAR(observed_order("arkode-fixed:ZONNEVELD_5_3_4", {4, 8, 16}), 4.0, 0.2);
    EXPECT_NEAR(observed_order("arkode-fixed:DORMAND_PRINCE_7_4_5", {2, 4, 8}), 5.0, 0.2);
    // every stage of every step is evaluated (no FSAL reuse through ARKStep), plus one initial evaluation
    EXPECT_EQ(solve<LinearField>("arkode-fixed:ZONNEVELD_5_3_4:4").stats.nfe, 5 * 4 + 1);
    EXPECT_EQ(solve<LinearField>("arkode-fixed:DORMAND_PRINCE_7_4_5:2").stats.nfe, 7 * 2 + 1);
}

TEST(Sampler, EveryArkodeTableRunsToTheExactSolution) {
    for (const std::string& name : tp::sampler_table_names()) {
        const Outcome o = solve<LinearField>("arkode-fixed:" + name + ":16");
        EXPECT_LT(o.err, 2e-2) << name;  // the order-2 Heun-Euler table is the least accurate (1.6e-2)
        EXPECT_EQ(o.stats.nfe, o.stats.solver_nfe) << name;
        EXPECT_EQ(o.stats.steps, 16) << name;
        std::printf("  arkode-fixed:%s:16  error %.3e  nfe %ld\n", name.c_str(), o.err, o.stats.nfe);
    }
}

TEST(Sampler, AdaptiveSolversMeetTheirTolerance) {
    for (const char* method : {"cvode-adams", "cvode-bdf", "arkode-erk"}) {
        double last_err = 1;
        for (double rtol : {1e-3, 1e-5, 1e-7}) {
            char spec[64];
            std::snprintf(spec, sizeof spec, "%s:%g", method, rtol);
            const Outcome o = solve<LinearField>(spec);
            std::printf("  %s  error %.3e  nfe %ld  steps %ld  failed %ld  jac %ld\n", spec, o.err, o.stats.nfe,
                        o.stats.steps, o.stats.failed_steps, o.stats.jacobian_evals);
            // The solvers control the local error per step; the global error at t = 0 stays within a small
            // multiple of RTOL (|z| <= 1.5 here; measured up to 15x, CVODE Adams at 1e-7), floored at the float32
            // rounding of the velocity's input.
            EXPECT_LT(o.err, 20 * rtol + 2e-7) << spec;
            EXPECT_LE(o.err, last_err) << spec << ": a tighter tolerance must not be less accurate";
            last_err = o.err;
            EXPECT_EQ(o.stats.nfe, o.stats.solver_nfe + o.stats.jacobian_evals * LinearField::kDim) << spec;
            EXPECT_GT(o.stats.steps, 0);
            if (std::string(method) != "cvode-bdf") {
                EXPECT_EQ(o.stats.jacobian_evals, 0);
            }
        }
    }
}

TEST(Sampler, BdfSolvesAStiffSystemCheaplyWhereExplicitMethodsCannot) {
    const Outcome bdf = solve<StiffField>("cvode-bdf:1e-6");
    const Outcome erk = solve<StiffField>("arkode-erk:1e-6");
    std::printf("  stiff: cvode-bdf:1e-6 error %.3e nfe %ld steps %ld jac %ld; arkode-erk:1e-6 error %.3e nfe %ld\n",
                bdf.err, bdf.stats.nfe, bdf.stats.steps, bdf.stats.jacobian_evals, erk.err, erk.stats.nfe);
    EXPECT_LT(bdf.err, 1e-5);
    EXPECT_GT(bdf.stats.jacobian_evals, 0);
    EXPECT_LT(bdf.stats.nfe * 3, erk.stats.nfe) << "BDF should need far fewer velocity evaluations";
    // explicit RK4 with too few steps is unstable on it: the state blows up until the velocity overflows
    bool unstable = false;
    try {
        unstable = solve<StiffField>("rk4:16").err > 1.0;
    } catch (const tp::Error& e) {
        unstable = std::string(e.what()).find("non-finite value") != std::string::npos;
    }
    EXPECT_TRUE(unstable);
}

TEST(Sampler, ErrorsInTheVelocityReachTheCallerThroughSundials) {
    auto throwing = [](const float*, double t, float* v) {
        if (t < 0.5) tp::fail("velocity refused t = ", t);
        v[0] = 1.0f;
    };
    auto nan_field = [](const float*, double, float* v) { v[0] = NAN; };
    for (const char* spec : {"euler:4", "rk4:4", "cvode-adams:1e-4", "cvode-bdf:1e-4", "arkode-erk:1e-4",
                             "arkode-fixed:ZONNEVELD_5_3_4:4"}) {
        float z = 0.5f;
        tp::SamplerWorkspace ws;
        tp::SamplerStats st;
        tp_test::expect_error([&] { tp::sample_flow(tp::parse_sampler_spec(spec), throwing, &z, 1, ws, st); },
                              {"velocity refused"});
        EXPECT_LT(st.nfe, 100) << spec << ": the solver must stop at the failed evaluation";
        z = 0.5f;
        tp_test::expect_error([&] { tp::sample_flow(tp::parse_sampler_spec(spec), nan_field, &z, 1, ws, st); },
                              {"non-finite value (nan) in the velocity at t = 1 (sampler ", "evaluation 0)"});
    }
}

TEST(Sampler, OnlyTheSundialsFileIncludesSundials) {
    // architecture: SUNDIALS stays inside runtime/samplers/sundials.cpp; everything else sees sampler.h only
    namespace fs = std::filesystem;
    const std::vector<std::string> headers = {"cvode/", "arkode/", "sundials/", "nvector/", "sunlinsol/",
                                              "sunmatrix/", "sunnonlinsol/"};
    int checked = 0, sundials_includes = 0;
    for (const char* folder : {"base", "formats", "kernels", "runtime", "converter", "analysis", "tools", "examples",
                               "include", "tests"}) {
        const fs::path root = fs::path(tp_test::source_dir()) / folder;
        if (!fs::exists(root)) continue;
        for (const auto& e : fs::recursive_directory_iterator(root)) {
            const std::string path = e.path().string();
            if (!e.is_regular_file() || path.find("node_modules") != std::string::npos) continue;
            const std::string ext = e.path().extension().string();
            if (ext != ".cpp" && ext != ".h" && ext != ".c") continue;
            ++checked;
            std::ifstream f(path);
            std::string line;
            while (std::getline(f, line)) {
                if (line.rfind("#include <", 0) != 0) continue;
                for (const auto& h : headers) {
                    if (line.compare(10, h.size(), h) != 0) continue;
                    ++sundials_includes;
                    EXPECT_NE(path.find("runtime/samplers/sundials.cpp"), std::string::npos)
                        << path << " includes SUNDIALS: " << line;
                }
            }
        }
    }
    EXPECT_GT(checked, 50);
    EXPECT_GT(sundials_includes, 5) << "the scan must see sundials.cpp's own includes";
}

}  // namespace
