// DaViT vision tower (Florence-2), spec 1.2: per stage a patch convolution, then `depth` pairs of a spatial block
// (window attention) and a channel block (channel attention). Output: the stage-3 tokens, row-major over the grid.
#pragma once
#include <vector>

#include "kernels/kernels.h"
#include "runtime/model.h"

namespace tp {

// Buffers reused across calls (sized on first use; later calls of the same image size allocate nothing).
// Per-token buffers are [B * tokens, width], row-major.
struct DavitScratch {
    std::vector<float> tokens;       // the residual stream of the current stage [., C]
    std::vector<float> prev_tokens;  // the previous stage's tokens, input of this stage's patch convolution
    std::vector<float> col;          // im2col columns of the patch convolution
    std::vector<float> normed;       // a sublayer's LayerNorm output; attention then writes its head outputs here
    std::vector<float> branch;       // a sublayer's output before it is added to `tokens` (also the dwconv's)
    // qkv [., 3C] in the attention sublayers, the MLP's hidden layer [., mlp_ratio * C] in the MLP sublayers: the
    // two widest per-token buffers are never live at once, so they share one.
    std::vector<float> qkv_or_mlp_hidden;
    std::vector<float> attn_workspace;  // per worker: one task's scores, q / k / v / output slices, matmul scratch
};

// pixels: B images of 3 x H x W (CHW), CLIP-normalised, one after the other. The images share every matrix product
// (twice the rows per product for the two camera views); attention and convolutions stay per image.
// Writes out = [B, h * w, C_last] and the grid size.
void davit_forward(const Model& m, const float* pixels, int B, int H, int W, DavitScratch& s, ThreadPool* pool,
                   std::vector<float>& out, int& out_h, int& out_w);

// The side of the square token grid davit_forward gives for a size x size image (0 when it is too small); the
// visual tokens per view are 1 + grid^2 (image_tokens adds the pooled token).
int davit_grid_size(const ModelConfig& c, int size);

// y[B * Ho * Wo, Cout] = conv2d(x) of B inputs, each HWC (tokens) or CHW, through im2col and one matrix product.
void patch_embed(const float* x, int B, bool x_is_chw, int H, int W, int Cin, const Tensor& weight,
                 const Tensor& bias, int k, int stride, int pad, std::vector<float>& col, float* y, ThreadPool* pool);
// y = depthwise 3x3 conv (padding 1) of HWC tokens x, with bias.
void depthwise_conv3x3(const float* x, int H, int W, int C, const float* w, const float* b, float* y);

}  // namespace tp
