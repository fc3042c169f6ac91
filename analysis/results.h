// Results files: what `thinkproprio replay` writes and `overlay` / `selection-stats` read. JSON Lines, one object per
// step with `run --json`'s fields plus the step's identity (docs/episodes.md, "Results files"). The field list lives
// here once: `run --json` and `replay` both print policy_result_json.
#pragma once
#include <cstdint>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "runtime/config.h"
#include "runtime/policy.h"

namespace tp {

// run --json's object: actions, actions_preclamp, kept {lang, prop, union}, token_ids, proprio_ids,
// n_encoder_tokens, sampler (the spec that ran), nfe, sampler_stats (sampler_stats_json),
// timings_ms {preprocess, vision, selector, encoder, action, sampler, total}.
nlohmann::json policy_result_json(const PolicyResult& r, const ModelConfig& c);
// {nfe, steps, failed_steps, jacobian_evals, solver_nfe}; the wall time is timings_ms.sampler (a results line's
// fields other than timings_ms are the same in every run of a step)
nlohmann::json sampler_stats_json(const SamplerStats& s);

// The fields a results line adds to policy_result_json's (also what --resume compares).
struct StepIdentity {
    std::string episode;      // episode folder name
    std::string model;        // model file name (no folder)
    int step = 0, n_steps = 0;
    uint64_t seed = 0;        // the step's noise seed (episode_step_seed)
    std::string instruction;  // the step's instruction
    int n_visual_tokens = 0;  // N_v (both views)
    int image_size = 0;       // side of the model input images
};

// One results line: identity fields, then policy_result_json's. One line, no newline.
std::string results_line(const StepIdentity& id, const PolicyResult& r, const ModelConfig& c);

// What the analysis tools read back from a line.
struct StepRecord {
    StepIdentity id;
    std::string sampler;  // the spec that ran (canonical, "euler:4"); "" in files written before samplers existed
    std::vector<int> kept_lang, kept_prop, kept;  // sorted, unique, in [0, n_visual_tokens)
};

// Parses and checks one line (fields present and typed, kept indices in range, union = lang | prop; "sampler", when
// present, a string); errors name file:line and the field.
StepRecord parse_results_line(const std::string& line, const std::string& file, int line_no);

struct ResultsFile {
    std::string path;
    std::vector<StepRecord> steps;  // in file order
    bool truncated_last_line = false;  // the file ended in a partial line (an interrupted replay), which was skipped
};
// Reads every complete line; a last line without '\n' is skipped (and flagged) when allow_partial_last, else an error.
ResultsFile read_results(const std::string& path, bool allow_partial_last = false);

// One episode's steps 0 .. n_steps - 1 in order, from a results file that must hold exactly those (one episode, one
// model, one N_v, one sampler); errors say which step is missing or repeated.
std::vector<StepRecord> complete_episode(const ResultsFile& f);

// Grid side g of a view given N_v = 2 (1 + g * g); an error when N_v has another form.
int visual_grid_from_count(int n_visual_tokens, const std::string& what);

}  // namespace tp
