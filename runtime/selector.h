// ThinkProprio's two-branch vote-based visual-token selector and global context token (spec 9.4, 9.5).
// Inference form: every visual token (row) votes for the visual token (column) its guided query matches best;
// a token is kept when at least one row of either branch votes for it.
//
// Fused and certified (docs/selector-bound.md): each branch's guide-visual products P = G' H^T [N_g, N_v] once, then
// per block of rows both branches' logits (double), softmax weights and vote scores s = E P (f32 kernels,
// kernels/selector_kernels.h), without storing the N_v x N_v score matrix or forming the guided queries. A row's f32 vote is kept only when its top-two score margin exceeds twice a rigorous
// bound on the f32 error plus the double reference's own error; otherwise that row is recomputed by the scalar double
// reference. So the votes equal the double reference's on every input, for every ISA and thread count.
#pragma once
#include <vector>

#include "kernels/kernels.h"
#include "kernels/selector_kernels.h"
#include "runtime/model.h"

namespace tp {

// One branch's guidance: n normalised guide rows [n, D] (f32) and its query_norm weight [D] (null = weight 1).
struct SelectorBranch {
    const float* guide = nullptr;
    int n = 0;
    const float* query_norm = nullptr;
};

struct SelectorVoteOptions {
    bool fallback = true;           // false: keep every f32 vote, certified or not (tests show why it is needed)
    bool keep_diagnostics = false;  // fill SelectorVotes::diag (tests)
    const SelectorKernels* kernels = nullptr;  // null = the active ISA's
};

struct SelectorVotes {
    std::vector<int> argmax[2];     // per visual row, the column it votes for (branch 0 = lang, 1 = prop)
    std::vector<char> fallback[2];  // per row: 1 = not certified, recomputed by the double reference
    int fallback_rows[2] = {0, 0};
    struct Diagnostics {            // per branch, with keep_diagnostics (and a branch with guide rows)
        std::vector<float> scores;  // [Nv, Nv] f32 scores s[i, j] = sum_k E_ik (G'_k . H_j) (the certified units)
        std::vector<double> bound;  // [Nv] E32 + E64 + underflow terms: |s - exact| <= bound for every column
        std::vector<double> margin; // [Nv] f32 top-two margin
        std::vector<double> scale;  // [Nv] Z_i: exact s = Z_i * (q_i . (w_q * h_j)), q_i the softmax-weighted query
    } diag[2];

    // scratch, reused across calls
    std::vector<double> hd, hnorm, gd[2], gnorm[2], gwnorm[2], gqnorm[2], gabs[2], work;
    std::vector<float> hf, gq[2], gh[2], fwork;  // gh[b] = P_b = G'_b H^T [Ng, Nv]
};

// The fused certified votes. Hv: [Nv, D] visual tokens; visual_norm: [D] or null.
void selector_votes(const float* Hv, int Nv, int D, const float* visual_norm, const SelectorBranch branch[2],
                    SelectorVotes& out, ThreadPool* pool, const SelectorVoteOptions& opt = SelectorVoteOptions());

// The scalar double reference of spec 9.4 (every row in double; the fallback of selector_votes runs its row code).
void selector_votes_ref(const float* Hv, int Nv, int D, const float* visual_norm, const SelectorBranch branch[2],
                        std::vector<int> argmax[2]);

// The error bound of one row's f32 scores (docs/selector-bound.md), in the units of SelectorVotes::Diagnostics.
struct SelectorBoundTerms {
    int64_t D = 0, n_guide = 0;
    int64_t scores_depth = 0, weighted_sum_depth = 0;  // of the kernels that computed the row
    double hmax = 0;      // max_j ||H_j||_2 (f32 visual rows), rounded up
    double r = 0;         // R = sum_k e_k ||g_k * w_q||_2, rounded up
    double g_norm_sum = 0;// sum_k ||G'_k||_2 (f32 weighted guide rows)
    double g_abs_max = 0; // max |g_k[d]| over the branch's guide rows
    double delta = 0;     // bound on the absolute error of the softmax arguments
};
double selector_score_error_bound(const SelectorBoundTerms& t);

struct SelectorResult {
    std::vector<int> lang_argmax, prop_argmax;  // per visual row, the column it votes for
    std::vector<int> kept_lang, kept_prop, kept; // ascending indices into the N_v visual tokens; kept = union
    int lang_only = 0, prop_only = 0, both = 0;
    int fallback_rows = 0;                       // rows (both branches) recomputed in double this call
    std::vector<float> ctx;                      // global context token [D]

    // scratch, reused across calls
    SelectorVotes votes;
    std::vector<float> lang_guide, mean;
    std::vector<double> mean_acc;
    std::vector<char> voted_lang, voted_prop;
};

// rms(G) * w row-wise, computed in double and rounded to f32: the guide rows of a branch. The converter's
// pre.prop_guide table is made with this same function.
void selector_guide_rows(const float* G, int n, int D, const float* w, double eps, float* out);

// Hv: [Nv, D] visual tokens; Hl: [L, D] prompt embeddings; prop_guide: [d_q, D] proprio guide rows (already
// normalised, from selector_guide_rows or the pre.prop_guide table).
void selector_select(const Model& m, const float* Hv, int Nv, const float* Hl, int L, const float* prop_guide,
                     int n_prop, SelectorResult& out, ThreadPool* pool);

}  // namespace tp
