// Florence-2 `_encode_image` (spec 1.3): 2-D learned positions, the cosine temporal row (T = 1), the mean token in
// front of the grid tokens, the image projection and its LayerNorm. 1 + h*w tokens of width text_d per view.
#pragma once
#include <vector>

#include "kernels/kernels.h"
#include "runtime/model.h"

namespace tp {

// feats: [h*w, C_last] DaViT output (modified in place). out: [(1 + h*w), D].
void image_tokens(const Model& m, float* feats, int h, int w, std::vector<float>& pooled, float* out,
                  ThreadPool* pool);

// Where visual token `index` (0 .. N_v - 1, as PolicyResult's kept indices count them) comes from. The policy
// concatenates the views static first; each view contributes 1 + grid * grid tokens: the spatial mean first
// (no patch of its own), then the grid row by row. A patch covers image pixels [col, col + 1) x [row, row + 1)
// times (image side / grid).
struct VisualTokenPosition {
    int view = 0;          // 0 static, 1 gripper
    bool is_mean = false;  // the spatial-mean token of the view
    int row = -1, col = -1;  // grid cell (-1 for the mean token)
};
inline int visual_tokens_per_view(int grid) { return 1 + grid * grid; }
inline VisualTokenPosition visual_token_position(int index, int grid) {
    VisualTokenPosition p;
    const int per_view = visual_tokens_per_view(grid);
    p.view = index / per_view;
    const int j = index % per_view;
    p.is_mean = j == 0;
    if (!p.is_mean) {
        p.row = (j - 1) / grid;
        p.col = (j - 1) % grid;
    }
    return p;
}

}  // namespace tp
