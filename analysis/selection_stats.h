// Selection statistics over replayed episodes (`thinkproprio selection-stats`, docs/selection-stats.md): how many
// visual tokens each branch keeps and from which source (the paper's token-source table), and how consistent the
// kept sets are across consecutive steps and across scenes with the same instruction, against the exact expected
// IoU of uniformly random sets with the same sizes (its consistency table).
#pragma once
#include <string>
#include <vector>

#include "analysis/results.h"

namespace tp {

// |A n B| / |A u B| of two sorted, duplicate-free index sets; two empty sets count as identical (1).
double iou(const std::vector<int>& a, const std::vector<int>& b);

// E[|A n B| / |A u B|] for A, B drawn independently and uniformly among the subsets of sizes a and b of an n-set:
// the overlap k is hypergeometric, P(k) = C(a, k) C(n - a, b - k) / C(n, b), so
//   E = sum_{k = max(0, a + b - n)}^{min(a, b)} P(k) k / (a + b - k)      (1 when a = b = 0).
// Exact in the sense of no sampling; evaluated in long double (relative error ~1e-15 for n up to thousands).
double random_iou_expected(int n, int a, int b);

struct Summary {
    int n = 0;  // number of values
    double mean = 0, std = 0, min = 0, max = 0;  // std: population (divide by n)
};
Summary summarize(const std::vector<double>& v);

enum SelectionSet { kLangBranch = 0, kPropBranch = 1, kUnion = 2, kNumSelectionSets = 3 };
const char* selection_set_name(SelectionSet s);  // "lang", "prop", "union"

// Kept tokens per step, over a set of steps.
struct TokenSources {
    Summary lang_branch, prop_branch;        // |L|, |P|
    Summary lang_only, prop_only, both, kept;  // |L \ P|, |P \ L|, |L n P|, |L u P|
};

// IoU over pairs of steps, per set, with the mean exact random IoU for the same pairs' sizes.
struct Consistency {
    int n_pairs = 0;
    Summary iou[kNumSelectionSets];
    double random_iou[kNumSelectionSets] = {0, 0, 0};  // mean over the pairs of random_iou_expected(N_v, |A|, |B|)
};

struct EpisodeSelection {
    std::string name, instruction;  // instruction: the episode's, or "(per step)" when it changes
    bool constant_instruction = true;
    int n_steps = 0;
    TokenSources sources;
    Consistency temporal;  // consecutive steps (t, t + 1)
};

struct SelectionStats {
    int n_visual_tokens = 0, n_episodes = 0, n_steps = 0;
    TokenSources sources;                 // all steps of all episodes
    Consistency temporal;                 // all consecutive pairs of all episodes
    Consistency cross_same_instruction;   // step-aligned pairs of episodes with the same instruction
    Consistency cross_other_instruction;  // step-aligned pairs of episodes with different instructions
    std::vector<EpisodeSelection> episodes;
    std::vector<std::string> notes;       // what was left out and why
};

// Step alignment by relative time of two episodes of na and nb steps: m = min(na, nb) pairs; pair i (0 .. m - 1) is
// at tau = i / (m - 1) (0 when m = 1) and takes step round(tau (na - 1)) of A and round(tau (nb - 1)) of B
// (round half away from zero). The shorter episode's steps are each used once.
std::vector<std::pair<int, int>> align_by_relative_time(int na, int nb);

// episodes: each one replay, steps 0 .. n - 1 in order (complete_episode). All must have the same N_v.
SelectionStats selection_stats(const std::vector<std::vector<StepRecord>>& episodes);

// Output: the two paper-style tables plus a per-episode table (text), one JSON object, or CSV rows
// `table,episode,row,set,n,mean,std,min,max,random_iou`.
std::string selection_stats_text(const SelectionStats& s);
nlohmann::ordered_json selection_stats_json(const SelectionStats& s);
std::string selection_stats_csv(const SelectionStats& s);

}  // namespace tp
