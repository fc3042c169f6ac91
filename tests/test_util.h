// Small helpers shared by the tests: paths, temporary folders, running the CLI.
#pragma once
#include <string>
#include <vector>

#include <gtest/gtest.h>

namespace tp_test {

std::string source_dir();              // the checkout (every test input lives in it: tests/data/...)
std::string cli();                     // build/bin/thinkproprio

// ---- float checks that fail on NaN / Inf
// The largest |got[i] - want[i]|; NaN when any difference is NaN or infinite (a non-finite value on either side),
// so that a check written `within(d, tol)` fails. Sizes must agree (checked by the caller).
double max_abs_diff(const float* got, const float* want, size_t n);
double max_abs_diff(const std::vector<float>& got, const std::vector<float>& want);
double max_abs_diff(const std::vector<double>& got, const std::vector<double>& want);
double max_abs(const std::vector<float>& v);  // NaN when any value is not finite
// `d <= tol` written so that a NaN d fails: use as EXPECT_TRUE(tp_test::within(d, tol)) << ...
inline bool within(double d, double tol) { return d <= tol; }  // false for NaN (every comparison with NaN is false)
// std::max for accumulating an error: NaN when either side is NaN (std::max(0.0, NaN) is 0).
inline double max_nan(double m, double x) { return (m != m || x != x) ? m + x : (m < x ? x : m); }

// ---- skips
// Every prerequisite of the suite is installed by scripts/install-deps.sh (Debian packages, npm packages from the
// registry), so a test may skip for lack of one only outside CI: with the environment variable CI set (.ci/run sets
// it) the test fails instead. Either way one line "SKIPPED <test>: <what> did not run: <why>" is printed; ctest
// lists a skipped test as "Skipped", apart from the passes. tests/test_util_test.cpp checks both behaviours.
bool in_ci();
std::string skip_line(const std::string& what, const std::string& why);
bool python_has(const std::string& module);  // /usr/bin/python3 -c "import MODULE" works

}  // namespace tp_test

// Skips the current test (fails it under CI) for a missing prerequisite; only in a void test body.
#define TP_SKIP_TEST(what, why)                                                                                \
    do {                                                                                                       \
        const std::string tp_skip_line_ = tp_test::skip_line(what, why);                                       \
        if (tp_test::in_ci())                                                                                  \
            GTEST_FAIL() << tp_skip_line_ << " (CI is set: a prerequisite install-deps.sh installs is missing)"; \
        GTEST_SKIP() << tp_skip_line_; /* GoogleTest prints the line */                                        \
    } while (0)

namespace tp_test {

// A fresh folder under the build tree, removed at the end of the process (kept if THINKPROPRIO_KEEP_TMP is set).
std::string temp_dir(const std::string& tag);

struct RunResult {
    int exit_code = -1;
    std::string out;  // stdout
    std::string err;  // stderr
};
// Runs a shell command line, capturing stdout and stderr separately.
RunResult run(const std::string& command_line);
// The same for one command (the shell execs it), also reporting that process's peak resident set size in KiB
// (wait4's ru_maxrss, measured by the kernel).
RunResult run_measured(const std::string& command_line, long* peak_rss_kib);

std::string read_file(const std::string& path);
void write_file(const std::string& path, const std::string& contents);
bool file_exists(const std::string& path);
std::vector<std::string> list_dir(const std::string& path);

}  // namespace tp_test
