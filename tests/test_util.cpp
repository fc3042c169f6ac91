#include "tests/test_util.h"

#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <sys/wait.h>
#include <unistd.h>

namespace fs = std::filesystem;

namespace tp_test {

std::string source_dir() { return TP_SOURCE_DIR; }
std::string shared_dir() { return TP_SHARED_DIR; }
bool shared_file_exists(const std::string& rel) { return fs::exists(fs::path(shared_dir()) / rel); }
std::string cli() { return TP_CLI; }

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
