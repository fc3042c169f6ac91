// ThinkProprio's two-branch vote-based visual-token selector and global context token (spec 9.4, 9.5).
// Inference form: every visual token (row) votes for the visual token (column) its guided query matches best;
// a token is kept when at least one row of either branch votes for it. The N_v x N_v score matrix is never stored:
// each row's argmax is found on the fly. Computed in double (it is O(N_v^2 D), small next to the towers), so ties
// and near-ties resolve as in the float64 reference.
#pragma once
#include <vector>

#include "kernels/kernels.h"
#include "runtime/model.h"

namespace tp {

struct SelectorResult {
    std::vector<int> lang_argmax, prop_argmax;  // per visual row, the column it votes for
    std::vector<int> kept_lang, kept_prop, kept; // ascending indices into the N_v visual tokens; kept = union
    int lang_only = 0, prop_only = 0, both = 0;
    std::vector<float> ctx;                      // global context token [D]

    // scratch, reused across calls
    std::vector<double> hv, guide, rows;
    std::vector<float> lang_guide, mean;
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
