#include "tests/test_util.h"

#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <limits>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <fcntl.h>
#include <sys/resource.h>
#include <sys/wait.h>
#include <unistd.h>

namespace fs = std::filesystem;

namespace tp_test {

std::string source_dir() { return TP_SOURCE_DIR; }
std::string cli() { return TP_CLI; }

namespace {
template <typename T>
double max_abs_diff_of(const T* got, const T* want, size_t n) {
    double m = 0;
    for (size_t i = 0; i < n; ++i) {
        const double d = std::fabs(double(got[i]) - double(want[i]));
        if (!std::isfinite(d)) return std::numeric_limits<double>::quiet_NaN();
        if (d > m) m = d;
    }
    return m;
}
}  // namespace

double max_abs_diff(const float* got, const float* want, size_t n) { return max_abs_diff_of(got, want, n); }
double max_abs_diff(const std::vector<float>& got, const std::vector<float>& want) {
    if (got.size() != want.size()) return std::numeric_limits<double>::quiet_NaN();
    return max_abs_diff_of(got.data(), want.data(), got.size());
}
double max_abs_diff(const std::vector<double>& got, const std::vector<double>& want) {
    if (got.size() != want.size()) return std::numeric_limits<double>::quiet_NaN();
    return max_abs_diff_of(got.data(), want.data(), got.size());
}
double max_abs(const std::vector<float>& v) {
    double m = 0;
    for (float x : v) {
        if (!std::isfinite(x)) return std::numeric_limits<double>::quiet_NaN();
        m = std::max(m, std::fabs(double(x)));
    }
    return m;
}

bool in_ci() {
    const char* ci = std::getenv("CI");
    return ci && *ci && std::string(ci) != "0" && std::string(ci) != "false";
}

std::string skip_line(const std::string& what, const std::string& why) {
    const auto* info = ::testing::UnitTest::GetInstance()->current_test_info();
    const std::string name = info ? std::string(info->test_suite_name()) + "." + info->name() : "?";
    return "SKIPPED " + name + ": " + what + " did not run: " + why;
}

bool python_has(const std::string& module) {
    return run("/usr/bin/python3 -c 'import " + module + "'").exit_code == 0;
}

namespace {
struct TempRoot {
    std::vector<std::string> dirs;
    ~TempRoot() {
        if (std::getenv("THINKPROPRIO_KEEP_TMP")) return;
        for (auto& d : dirs) {
            std::error_code ec;
            fs::remove_all(d, ec);
        }
    }
};
TempRoot& temp_root() {
    static TempRoot r;
    return r;
}
}  // namespace

std::string temp_dir(const std::string& tag) {
    fs::path base = fs::path(TP_BINARY_DIR) / "test-tmp";
    fs::create_directories(base);
    std::string tmpl = (base / (tag + ".XXXXXX")).string();
    std::vector<char> buf(tmpl.begin(), tmpl.end());
    buf.push_back('\0');
    if (!mkdtemp(buf.data())) throw std::runtime_error("mkdtemp failed for " + tmpl);
    temp_root().dirs.push_back(buf.data());
    return buf.data();
}

RunResult run(const std::string& command_line) {
    std::string dir = temp_dir("run");
    std::string out = dir + "/stdout", err = dir + "/stderr";
    std::string cmd = "(" + command_line + ") >" + out + " 2>" + err + " </dev/null";
    int status = std::system(cmd.c_str());
    RunResult r;
    r.exit_code = WIFEXITED(status) ? WEXITSTATUS(status) : 128 + WTERMSIG(status);
    r.out = read_file(out);
    r.err = read_file(err);
    return r;
}

RunResult run_measured(const std::string& command_line, long* peak_rss_kib) {
    std::string dir = temp_dir("run");
    const std::string out = dir + "/stdout", err = dir + "/stderr", cmd = "exec " + command_line;
    const pid_t pid = ::fork();
    if (pid < 0) throw std::runtime_error("fork failed");
    if (pid == 0) {
        const int in = ::open("/dev/null", O_RDONLY), o = ::open(out.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644),
                  e = ::open(err.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
        if (in < 0 || o < 0 || e < 0) ::_exit(126);
        ::dup2(in, 0);
        ::dup2(o, 1);
        ::dup2(e, 2);
        ::execl("/bin/sh", "sh", "-c", cmd.c_str(), static_cast<char*>(nullptr));
        ::_exit(127);
    }
    int status = 0;
    struct rusage ru {};
    if (::wait4(pid, &status, 0, &ru) != pid) throw std::runtime_error("wait4 failed");
    RunResult r;
    r.exit_code = WIFEXITED(status) ? WEXITSTATUS(status) : 128 + WTERMSIG(status);
    r.out = read_file(out);
    r.err = read_file(err);
    *peak_rss_kib = ru.ru_maxrss;
    return r;
}

std::string read_file(const std::string& path) {
    std::ifstream f(path, std::ios::binary);
    std::stringstream ss;
    ss << f.rdbuf();
    return ss.str();
}

void write_file(const std::string& path, const std::string& contents) {
    std::ofstream f(path, std::ios::binary);
    f << contents;
}

bool file_exists(const std::string& path) { return fs::exists(path); }

std::vector<std::string> list_dir(const std::string& path) {
    std::vector<std::string> names;
    for (auto& e : fs::directory_iterator(path)) names.push_back(e.path().filename().string());
    return names;
}

}  // namespace tp_test
