#include "analysis/episode.h"

#include <algorithm>
#include <cctype>
#include <charconv>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <map>

#include "analysis/image_file.h"
#include "base/error.h"
#include "formats/text_file.h"

namespace tp {
namespace {

namespace fs = std::filesystem;

// The lines of a text file: split at '\n', a final '\n' ends the last line (it does not start an empty one), a
// trailing '\r' is dropped (CRLF files).
std::vector<std::string> read_lines(const std::string& path) {
    const std::string text = read_text_file(path, "episode file");
    std::vector<std::string> lines;
    size_t pos = 0;
    while (pos < text.size()) {
        size_t nl = text.find('\n', pos);
        std::string line = text.substr(pos, nl == std::string::npos ? std::string::npos : nl - pos);
        if (!line.empty() && line.back() == '\r') line.pop_back();
        lines.push_back(std::move(line));
        if (nl == std::string::npos) break;
        pos = nl + 1;
    }
    return lines;
}

std::string trim(const std::string& s) {
    size_t b = s.find_first_not_of(" \t"), e = s.find_last_not_of(" \t");
    return b == std::string::npos ? std::string() : s.substr(b, e - b + 1);
}

// One line of proprio.txt: comma-separated finite numbers (locale-independent; a leading '+' is allowed).
std::vector<double> parse_state(const std::string& line, const std::string& path, int line_no) {
    std::vector<double> out;
    if (trim(line).empty()) fail(path, ":", line_no, ": empty line (one comma-separated state per step)");
    size_t pos = 0;
    for (int index = 0;; ++index) {
        size_t comma = line.find(',', pos);
        std::string item = trim(line.substr(pos, comma == std::string::npos ? std::string::npos : comma - pos));
        const char* b = item.c_str();
        const char* e = b + item.size();
        if (b != e && *b == '+') ++b;
        double v = 0;
        auto [end, ec] = std::from_chars(b, e, v);
        if (item.empty() || ec != std::errc() || end != e)
            fail(path, ":", line_no, ": value at index ", index, " ('", item, "') is not a number");
        if (!std::isfinite(v)) fail(path, ":", line_no, ": value at index ", index, " ('", item, "') is not finite");
        out.push_back(v);
        if (comma == std::string::npos) break;
        pos = comma + 1;
    }
    return out;
}

bool frame_extension(std::string ext) {
    std::transform(ext.begin(), ext.end(), ext.begin(), [](unsigned char c) { return static_cast<char>(std::tolower(c)); });
    return ext == ".png" || ext == ".jpg" || ext == ".jpeg";
}

std::string frame_name(int step) {
    char buf[32];
    std::snprintf(buf, sizeof buf, "%06d.png", step);
    return buf;
}

// The frames of one view, indexed by step: names are <digits>.<png|jpg|jpeg>, numbered 0 .. n_steps - 1, each once.
std::vector<std::string> list_frames(const fs::path& view_dir, int n_steps, const std::string& proprio_path) {
    std::error_code ec;
    if (!fs::is_directory(view_dir, ec)) fail(view_dir.string(), ": missing folder (one frame per step)");
    std::map<long, std::string> by_index;
    for (const auto& entry : fs::directory_iterator(view_dir)) {
        const std::string name = entry.path().filename().string();
        if (!name.empty() && name[0] == '.') continue;  // hidden files (.DS_Store, editor swap files)
        const std::string stem = entry.path().stem().string();
        const bool digits = !stem.empty() && stem.size() <= 9 &&
                            std::all_of(stem.begin(), stem.end(), [](unsigned char c) { return std::isdigit(c); });
        if (!entry.is_regular_file() || !digits || !frame_extension(entry.path().extension().string()))
            fail(entry.path().string(), ": not a frame (frames are named 000000.png, 000001.png, ... one per step)");
        const long index = std::stol(stem);
        auto [it, inserted] = by_index.emplace(index, entry.path().string());
        if (!inserted) fail(entry.path().string(), ": a second frame for step ", index, " (", it->second, ")");
    }
    std::vector<std::string> frames(static_cast<size_t>(n_steps));
    for (int step = 0; step < n_steps; ++step) {
        auto it = by_index.find(step);
        if (it == by_index.end())
            fail((view_dir / frame_name(step)).string(), ": missing frame for step ", step, " (", proprio_path,
                 " line ", step + 1, "; ", n_steps, " steps)");
        frames[static_cast<size_t>(step)] = it->second;
    }
    if (static_cast<int>(by_index.size()) > n_steps) {
        auto extra = std::find_if(by_index.begin(), by_index.end(), [&](const auto& kv) { return kv.first >= n_steps; });
        fail(extra->second, ": extra frame for step ", extra->first, ", but ", proprio_path, " has ", n_steps,
             " lines (one per step)");
    }
    return frames;
}

RgbImage load_square(const std::string& path, int step) {
    RgbImage img = load_image(path);
    if (img.width != img.height)
        fail(path, ": ", img.width, " x ", img.height, " image (step ", step,
             ") is not square; Florence-2 needs a square token grid");
    return img;
}

}  // namespace

Episode read_episode(const std::string& dir, const EpisodeReadOptions& opt) {
    std::error_code ec;
    if (!fs::is_directory(dir, ec)) fail(dir, ": not an episode folder (missing or not a directory)");
    Episode ep;
    ep.dir = dir;
    fs::path root(dir);
    ep.name = (root.filename().empty() ? root.parent_path() : root).filename().string();

    const std::string proprio_path = (root / "proprio.txt").string();
    const auto proprio_lines = read_lines(proprio_path);
    if (proprio_lines.empty()) fail(proprio_path, ": empty (one comma-separated state per step)");
    for (size_t i = 0; i < proprio_lines.size(); ++i) {
        const int line_no = static_cast<int>(i) + 1;
        ep.proprio.push_back(parse_state(proprio_lines[i], proprio_path, line_no));
        if (ep.proprio.back().size() != ep.proprio[0].size())
            fail(proprio_path, ":", line_no, ": ", ep.proprio.back().size(), " values, but line 1 has ",
                 ep.proprio[0].size());
    }
    const int n = ep.n_steps();

    const std::string instruction_path = (root / "instruction.txt").string();
    auto instruction_lines = read_lines(instruction_path);
    if (instruction_lines.empty()) instruction_lines.push_back("");  // an empty file: the empty instruction
    if (instruction_lines.size() == 1) {
        ep.instructions.assign(static_cast<size_t>(n), instruction_lines[0]);
    } else if (static_cast<int>(instruction_lines.size()) == n) {
        ep.instructions = instruction_lines;
        ep.instruction_per_step = true;
    } else {
        fail(instruction_path, ": ", instruction_lines.size(), " lines; expected 1 (the same instruction at every step) or ",
             n, " (one per step, as ", proprio_path, ")");
    }

    ep.static_frames = list_frames(root / "static", n, proprio_path);
    ep.gripper_frames = list_frames(root / "gripper", n, proprio_path);
    if (opt.check_images)
        for (int step = 0; step < n; ++step) {
            const int s = load_square(ep.static_frames[static_cast<size_t>(step)], step).width;
            const int g = load_square(ep.gripper_frames[static_cast<size_t>(step)], step).width;
            if (step == 0) {
                ep.image_size_static = s;
                ep.image_size_gripper = g;
            }
        }
    return ep;
}

EpisodeFrame load_episode_frame(const Episode& ep, int step) {
    if (step < 0 || step >= ep.n_steps()) fail(ep.dir, ": step ", step, " out of range (", ep.n_steps(), " steps)");
    EpisodeFrame f;
    f.static_view = load_square(ep.static_frames[static_cast<size_t>(step)], step);
    f.gripper_view = load_square(ep.gripper_frames[static_cast<size_t>(step)], step);
    return f;
}

Observation episode_observation(const Episode& ep, int step, const EpisodeFrame& frame, const Model& m,
                                uint64_t seed_base) {
    if (step < 0 || step >= ep.n_steps()) fail(ep.dir, ": step ", step, " out of range (", ep.n_steps(), " steps)");
    Observation obs = observation_from_images(frame.static_view, frame.gripper_view);
    obs.instruction = ep.instructions[static_cast<size_t>(step)];
    if (m.has_selector()) obs.proprio = ep.proprio[static_cast<size_t>(step)];
    obs.seed = episode_step_seed(seed_base, step);
    return obs;
}

void check_episode_for_model(const Episode& ep, const Model& m) {
    if (!m.has_selector()) return;
    const int d_q = m.config().d_q;
    if (ep.proprio_dim() != d_q)
        fail((fs::path(ep.dir) / "proprio.txt").string(), ":1: ", ep.proprio_dim(), " values per line, but the model takes ",
             d_q, " (d_q)");
}

}  // namespace tp
