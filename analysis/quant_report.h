// `thinkproprio quant-report`: how far a candidate model (a quantized conversion) is from a base model (f32) on
// recorded episodes, step by step, with the same observation and noise for both (docs/quant-report.md). The policy's
// hard decisions come first: the selector's kept sets (per branch and their union) and its per-row votes; then the
// actions (before and after clamping) and the deviation of each stage's output, so the user sees where the error
// enters: DaViT features (both views) -> visual tokens -> encoder input -> encoder output -> velocities -> actions.
// The encoder's input and output are compared only at steps whose kept sets agree (otherwise the two sequences hold
// different tokens); every other stage at every step.
#pragma once
#include <functional>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "analysis/deviation.h"
#include "analysis/episode.h"
#include "analysis/selection_stats.h"
#include "runtime/model.h"
#include "runtime/policy.h"

namespace tp {

// A clamped chunk that differs from the base's by more than this somewhere counts as a different action.
constexpr double kQuantActionTolerance = 0.05;

enum QuantStage {
    kStageDavit = 0,     // DaViT output grid, both views
    kStageVisual,        // visual tokens after the projection (both views, pooled token included)
    kStageEncoderInput,  // the encoder's input sequence (steps with equal kept sets)
    kStageEncoderOutput, // the encoder's output (the same steps)
    kStageVelocity,      // every velocity evaluation of the sampler, in call order
    kNumQuantStages
};
const char* quant_stage_name(QuantStage s);  // "davit", "visual_tokens", "encoder_input", "encoder_output", "velocity"

struct QuantReportOptions {
    int threads = 1;
    uint64_t seed_base = 0;  // step k's noise: episode_step_seed(seed_base, k), the same for both models
    PolicyOptions policy;    // image_size, sampler (keep_intermediates is set by quant_report)
};

// One step of one episode.
struct QuantStep {
    std::string episode;
    int step = 0;
    bool differs[kNumSelectionSets] = {false, false, false};  // kept set differs (lang, prop, union)
    int sym_diff[kNumSelectionSets] = {0, 0, 0};              // |A xor B| in tokens
    int n_kept_base = 0, n_kept_candidate = 0;
    int votes_changed[2] = {0, 0};  // selector rows (lang, prop) whose vote differs
    int n_rows[2] = {0, 0};         // selector rows per branch
    double action_max_pre = 0, action_max_clamped = 0;
    bool chunk_differs = false;     // action_max_clamped > kQuantActionTolerance
    bool compared[kNumQuantStages] = {};
    ArrayDifference stage[kNumQuantStages];
};

struct QuantReport {
    std::string base, candidate;  // model file names
    std::string sampler;          // the spec that ran (canonical)
    uint64_t seed_base = 0;
    int threads = 1, n_visual_tokens = 0;
    std::vector<std::string> episodes;  // names, in order
    std::vector<QuantStep> steps;       // every step of every episode, in order
    // totals over the steps
    int n_differs[kNumSelectionSets] = {0, 0, 0};
    long sum_sym_diff[kNumSelectionSets] = {0, 0, 0};
    long votes_changed[2] = {0, 0}, n_rows[2] = {0, 0};
    ActionDeviation actions;
    StageDeviation stages[kNumQuantStages];
};

// Runs both models over every step of every episode (call check_episode_for_model for each model first; the two
// models must agree on the image size, the action chunk's shape and the token ids of every step, else a tp::Error
// names the step). on_step (optional) is called after each step with the steps done so far and the total.
QuantReport quant_report(const Model& base, const std::string& base_name, const Model& candidate,
                         const std::string& candidate_name, const std::vector<Episode>& episodes,
                         const QuantReportOptions& opt, const std::function<void(int, int)>& on_step = {});

// The summary tables (kept sets, votes, actions, stages, per episode) as text; one JSON object (summary, episodes,
// steps); CSV with one row per step.
std::string quant_report_text(const QuantReport& r);
nlohmann::ordered_json quant_report_json(const QuantReport& r);
std::string quant_report_csv(const QuantReport& r);

}  // namespace tp
