// Episode folders (analysis/episode.cpp, docs/episodes.md). The input describes a folder, in sections separated by
// a NUL byte: proprio.txt, instruction.txt, the names in static/, the names in gripper/ (one per line; a name
// ending in '/' is a sub-folder). A missing section is a missing file or folder. The folder is written to $TMPDIR
// and read with read_episode without decoding the frames (check_images = false: the frame files are empty; image
// decoding is OpenCV's), then every step's bounds are checked the way the tools index them.
#include <unistd.h>

#include <cstdlib>
#include <filesystem>
#include <fstream>

#include "analysis/episode.h"
#include "base/error.h"

namespace {

namespace fs = std::filesystem;

void write_file(const fs::path& p, const std::string& bytes) {
    std::ofstream f(p, std::ios::binary);
    f.write(bytes.data(), static_cast<std::streamsize>(bytes.size()));
}

// The names of one view folder: at most 64, each 1..64 bytes, no '/' inside, not "." / "..".
void write_view(const fs::path& dir, const std::string& names) {
    fs::create_directory(dir);
    size_t pos = 0;
    for (int count = 0; pos <= names.size() && count < 64; ++count) {
        size_t nl = names.find('\n', pos);
        if (nl == std::string::npos) nl = names.size();
        std::string name = names.substr(pos, nl - pos);
        pos = nl + 1;
        const bool folder = !name.empty() && name.back() == '/';
        if (folder) name.pop_back();
        if (name.empty() || name.size() > 64 || name == "." || name == ".." || name.find('/') != std::string::npos)
            continue;
        std::error_code ec;
        if (folder) fs::create_directory(dir / name, ec);
        else write_file(dir / name, "");
    }
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
    static const fs::path root = [] {
        const char* t = std::getenv("TMPDIR");
        return fs::path(t && *t ? t : "/tmp") / ("tp-fuzz-episode-" + std::to_string(::getpid()));
    }();
    std::error_code ec;
    fs::remove_all(root, ec);
    fs::create_directories(root);

    const std::string input(reinterpret_cast<const char*>(data), size);
    std::vector<std::string> sections;
    for (size_t pos = 0; sections.size() < 4;) {
        const size_t nul = input.find('\0', pos);
        sections.push_back(input.substr(pos, nul == std::string::npos ? std::string::npos : nul - pos));
        if (nul == std::string::npos) break;
        pos = nul + 1;
    }
    write_file(root / "proprio.txt", sections[0]);
    if (sections.size() > 1) write_file(root / "instruction.txt", sections[1]);
    if (sections.size() > 2) write_view(root / "static", sections[2]);
    if (sections.size() > 3) write_view(root / "gripper", sections[3]);

    tp::EpisodeReadOptions opt;
    opt.check_images = false;
    try {
        const tp::Episode ep = tp::read_episode(root.string(), opt);
        // What the tools rely on: one instruction, one state of proprio_dim values and a frame per view per step.
        if (ep.instructions.size() != ep.proprio.size() || ep.static_frames.size() != ep.proprio.size() ||
            ep.gripper_frames.size() != ep.proprio.size())
            std::abort();
        for (const auto& q : ep.proprio)
            if (static_cast<int>(q.size()) != ep.proprio_dim()) std::abort();
    } catch (const tp::Error&) {
    }
    return 0;
}
