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

}  // namespace tp
