#include "runtime/image_tokens.h"

#include "base/error.h"

namespace tp {

void image_tokens(const Model& m, float* feats, int h, int w, std::vector<float>& pooled, float* out,
                  ThreadPool* pool) {
    const ModelConfig& c = m.config();
    const int C = c.vision_dim(), half = C / 2, D = c.text_d;
    if (h != w) fail("image tokens: the DaViT grid is ", h, "x", w, "; Florence-2 needs a square grid (square image)");
    if (h > c.pos_embed_rows) fail("image tokens: grid ", h, " exceeds the ", c.pos_embed_rows, " position rows");
    const float* row = m.vision.pos_row.f32();
    const float* col = m.vision.pos_col.f32();
    const float* temporal = m.vision.temporal.f32();  // row 0 is the T = 1 temporal embedding
    const int n = h * w;
    for (int i = 0; i < h; ++i)
        for (int j = 0; j < w; ++j) {
            float* x = feats + static_cast<size_t>(i * w + j) * C;
            // pos[h_i, w_j] = concat(column_embeddings[w_j], row_embeddings[h_i])
            for (int k = 0; k < half; ++k) x[k] += col[static_cast<size_t>(j) * half + k];
            for (int k = 0; k < half; ++k) x[half + k] += row[static_cast<size_t>(i) * half + k];
            for (int k = 0; k < C; ++k) x[k] += temporal[k];
        }
    // token 0 = spatial mean, tokens 1..n = the grid
    pooled.resize(static_cast<size_t>(n + 1) * C);
    for (int k = 0; k < C; ++k) {
        double acc = 0.0;
        for (int t = 0; t < n; ++t) acc += feats[static_cast<size_t>(t) * C + k];
        pooled[k] = static_cast<float>(acc / n);
    }
    std::copy(feats, feats + static_cast<size_t>(n) * C, pooled.begin() + C);
    linear(pooled.data(), n + 1, m.vision.proj_w, nullptr, out, pool);
    layer_norm(out, n + 1, D, m.vision.proj_norm_w.f32(), m.vision.proj_norm_b.f32(), c.eps_ln);
}

}  // namespace tp
