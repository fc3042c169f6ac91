// Small helpers shared by the tests: paths, temporary folders, running the CLI.
#pragma once
#include <string>
#include <vector>

namespace tp_test {

std::string source_dir();              // the checkout
std::string shared_dir();              // ../shared (may not exist)
bool shared_file_exists(const std::string& rel);  // e.g. "testdata/florence2/tokenizer.json"
std::string cli();                     // build/bin/thinkproprio

// A fresh folder under the build tree, removed at the end of the process (kept if THINKPROPRIO_KEEP_TMP is set).
std::string temp_dir(const std::string& tag);

struct RunResult {
    int exit_code = -1;
    std::string out;  // stdout
    std::string err;  // stderr
};
// Runs a shell command line, capturing stdout and stderr separately.
RunResult run(const std::string& command_line);

std::string read_file(const std::string& path);
void write_file(const std::string& path, const std::string& contents);
bool file_exists(const std::string& path);
std::vector<std::string> list_dir(const std::string& path);

}  // namespace tp_test
