// The suite's own helpers: float checks fail on NaN / Inf, and a missing prerequisite skips with one line saying
// what did not run and why, or fails when CI is set (tests/test_util.h).
#include <cmath>
#include <cstdlib>
#include <limits>
#include <string>
#include <vector>

#include <unistd.h>

#include <gtest/gtest.h>

#include "tests/test_util.h"

namespace {

TEST(TestUtil, FloatChecksFailOnNonFiniteValues) {
    const float nan = std::numeric_limits<float>::quiet_NaN(), inf = std::numeric_limits<float>::infinity();
    EXPECT_FALSE(tp_test::within(std::nan(""), 1.0));
    EXPECT_TRUE(tp_test::within(0.5, 0.5));
    EXPECT_EQ(tp_test::max_abs_diff(std::vector<float>{1, -2}, std::vector<float>{1.5f, -2}), 0.5);
    EXPECT_TRUE(std::isnan(tp_test::max_abs_diff(std::vector<float>{0, nan}, std::vector<float>{0, 0})));
    EXPECT_TRUE(std::isnan(tp_test::max_abs_diff(std::vector<float>{0, 0}, std::vector<float>{nan, 0})));
    EXPECT_TRUE(std::isnan(tp_test::max_abs_diff(std::vector<float>{inf}, std::vector<float>{inf})));
    EXPECT_TRUE(std::isnan(tp_test::max_abs_diff(std::vector<float>{1}, std::vector<float>{1, 2})));  // sizes
    EXPECT_TRUE(std::isnan(tp_test::max_abs(std::vector<float>{1, -inf})));
    EXPECT_TRUE(std::isnan(tp_test::max_nan(0.0, std::nan(""))));
    EXPECT_TRUE(std::isnan(tp_test::max_nan(std::nan(""), 1.0)));
    EXPECT_EQ(tp_test::max_nan(1.0, 2.0), 2.0);
}

// Runs this very test again in a child process with TP_SKIP_PROBE set, where it meets a "missing prerequisite":
// without CI the child skips and prints the one line; with CI=true it fails.
TEST(TestUtil, MissingPrerequisiteSkipsWithOneLineAndFailsUnderCI) {
    if (std::getenv("TP_SKIP_PROBE")) TP_SKIP_TEST("the probe", "TP_SKIP_PROBE is set");
    const std::string self = "/proc/" + std::to_string(::getpid()) + "/exe";
    const std::string child = "TP_SKIP_PROBE=1 '" + self +
                              "' --gtest_filter=TestUtil.MissingPrerequisiteSkipsWithOneLineAndFailsUnderCI";
    const std::string line =
        "SKIPPED TestUtil.MissingPrerequisiteSkipsWithOneLineAndFailsUnderCI: the probe did not run: TP_SKIP_PROBE is set";
    tp_test::RunResult r = tp_test::run("env -u CI " + child);
    EXPECT_EQ(r.exit_code, 0) << r.out << r.err;
    EXPECT_NE(r.out.find(line), std::string::npos) << r.out;
    EXPECT_NE(r.out.find("[  SKIPPED ] 1 test"), std::string::npos) << r.out;
    r = tp_test::run("CI=true " + child);
    EXPECT_NE(r.exit_code, 0) << r.out << r.err;
    EXPECT_NE(r.out.find(line), std::string::npos) << r.out;
    EXPECT_NE(r.out.find("[  FAILED  ] 1 test"), std::string::npos) << r.out;
    r = tp_test::run("CI=false " + child);  // CI=false / CI=0 mean "not CI"
    EXPECT_EQ(r.exit_code, 0) << r.out << r.err;
}

}  // namespace
