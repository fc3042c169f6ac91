#include "converter/output_check.h"

#include <unistd.h>

#include <cstring>
#include <filesystem>
#include <fstream>

#include "base/error.h"

namespace tp {

void check_convert_output(const std::string& output, const std::vector<std::pair<std::string, std::string>>& inputs,
                          bool force) {
    namespace fs = std::filesystem;
    std::error_code ec;
    fs::path parent = fs::path(output).parent_path();
    if (parent.empty()) parent = ".";
    if (!fs::is_directory(parent, ec) || ::access(parent.c_str(), W_OK) != 0)
        fail("--out ", output, ": folder ", parent.string(), " does not exist or is not writable");
    if (!fs::exists(fs::symlink_status(output, ec))) return;  // a new file
    // equivalent() compares device and inode after following links: the same file under any name
    for (const auto& [what, path] : inputs) {
        if (path.empty() || !fs::exists(path, ec)) continue;
        if (fs::equivalent(output, path, ec))
            fail("--out ", output, " is the same file as the ", what, " ", path,
                 " (writing it would destroy the input); choose another output path");
    }
    if (fs::is_directory(output, ec)) fail("--out ", output, " is a folder; give a file name");
    if (!fs::exists(output, ec)) return;  // a dangling symbolic link: rename replaces the link
    char magic[4] = {};
    std::ifstream f(output, std::ios::binary);
    const bool is_gguf = f.read(magic, 4) && std::memcmp(magic, "GGUF", 4) == 0;
    if (!is_gguf && !force)
        fail("--out ", output, " exists and is not a GGUF file; refusing to overwrite it (pass --force to replace "
             "it anyway)");
}

}  // namespace tp
