// Episode folders: the one reader for every tool that runs a model over a recorded rollout (replay, overlay,
// selection-stats, samplers --episode, quant-report --episode). The layout and every rule below are in
// docs/episodes.md; tests/episode_test.cpp keeps them true.
//
//   DIR/instruction.txt   one line (the same instruction at every step) or one line per step
//   DIR/proprio.txt       one comma-separated robot state per line, one line per step; the line count is the step count
//   DIR/static/000000.png ...   static-camera frames, numbered from 0, one per step (.png / .jpg / .jpeg)
//   DIR/gripper/000000.png ...  gripper-camera frames, the same
//
// read_episode checks the whole folder before a tool writes anything: missing or extra frames, a bad or empty line,
// lines of different lengths, a non-finite value, an undecodable or non-square image are a tp::Error naming the file
// and the line (or the step's frame). It lives above the runtime (it uses its image decoder and Observation); the
// runtime itself knows nothing about episode files.
#pragma once
#include <cstdint>
#include <string>
#include <vector>

#include "runtime/image.h"
#include "runtime/model.h"
#include "runtime/policy.h"

namespace tp {

struct Episode {
    std::string dir;                                // the folder as given
    std::string name;                               // its last path component, e.g. "toy-5001"
    std::vector<std::string> instructions;          // one per step (copies of the single line when not per step)
    bool instruction_per_step = false;              // instruction.txt had one line per step (and more than one step)
    std::vector<std::vector<double>> proprio;       // one state per step, all of proprio_dim values
    std::vector<std::string> static_frames, gripper_frames;  // paths, one per step
    int image_size_static = 0, image_size_gripper = 0;  // side of the (square) frames; 0 when images were not checked

    int n_steps() const { return static_cast<int>(proprio.size()); }
    int proprio_dim() const { return proprio.empty() ? 0 : static_cast<int>(proprio[0].size()); }
};

struct EpisodeReadOptions {
    // Decode every frame once to check it is readable and square (about 0.3 ms per 224 px PNG). Off: only the
    // frame names are checked and load_episode_frame reports a bad image when it is reached.
    bool check_images = true;
};

// Reads and validates DIR (see the header comment). Throws tp::Error naming the file and line on any problem.
Episode read_episode(const std::string& dir, const EpisodeReadOptions& opt = {});

// The two decoded views of one step (square, as read_episode checked; checked again here).
struct EpisodeFrame {
    RgbImage static_view, gripper_view;
};
EpisodeFrame load_episode_frame(const Episode& ep, int step);

// The observation of one step for model m: views pointing into `frame` (which must outlive it), the step's
// instruction, its proprio (left empty for a FLOWER-mode model, which takes none) and the step's seed
// (episode_step_seed(seed_base, step)).
Observation episode_observation(const Episode& ep, int step, const EpisodeFrame& frame, const Model& m,
                                uint64_t seed_base = 0);

// The documented noise seed of a step: seed_base + step. Every episode tool draws a step's initial z from it, so
// replay, overlay and samplers --episode see the same noise at the same step.
inline uint64_t episode_step_seed(uint64_t seed_base, int step) { return seed_base + static_cast<uint64_t>(step); }

// Checks that the episode fits the model before anything runs: proprio_dim equals the model's d_q (ThinkProprio
// mode; FLOWER-mode models ignore proprio). The error names proprio.txt.
void check_episode_for_model(const Episode& ep, const Model& m);

}  // namespace tp
