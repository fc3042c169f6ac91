// The Florence-2 (BART-large-like) text encoder, spec 1.4: learned positions (row p + 2), layernorm_embedding,
// then post-LN layers: h = LN(h + SelfAttn(h)); h = LN(h + fc2(GELU(fc1(h)))). All tokens attend to all tokens.
#pragma once
#include <memory>
#include <vector>

#include "kernels/kernels.h"
#include "runtime/model.h"

namespace tp {

// encoder_forward's buffers (sized on first use, reused). [N, D] unless said otherwise.
struct EncoderScratch {
    std::vector<float> q, k, v;         // a layer's attention projections (q pre-scaled)
    std::vector<float> attn_out;        // the attention's head outputs, before its output projection
    std::vector<float> branch;          // a sublayer's output, before it is added to x
    std::vector<float> hidden;          // the MLP's hidden layer [N, text_ffn]
    std::vector<float> attn_workspace;  // multi_head_attention's per-worker scores and gathered head slices
};

// x: [N, D] input sequence (before positions); replaced by the encoder output.
void encoder_forward(const Model& m, float* x, int N, EncoderScratch& s, ThreadPool* pool);

// Multi-head softmax attention over rows: q [nq, heads*hd] (pre-scaled), k/v [nk, heads*hd], out [nq, heads*hd].
// causal: query i sees keys j <= i. Parallel over heads; deterministic for any thread count. workspace: per worker,
// the scores [nq, nk] and the head's q, k and v^T gathered contiguous (resized here).
void multi_head_attention(const float* q, const float* k, const float* v, int nq, int nk, int heads, int hd,
                          bool causal, float* out, std::vector<float>& workspace, ThreadPool* pool);

// Every head's keys and values already gathered and laid out in matmul's panels (pack_weights_into of the head's
// keys [nk, hd] and of its values transposed [hd, nk]), for keys / values used many times (the action head's
// cross-attention context, packed once per chunk).
struct PackedHeadKV {
    std::unique_ptr<PackedWeights> keys, values_t;
};
// Packs heads [0, heads) of k / v [nk, heads*hd] into kv[0 .. heads) (reusing their memory: allocation-free once
// grown). gather: scratch, resized here.
void pack_head_kv(const float* k, const float* v, int nk, int heads, int hd, PackedHeadKV* kv,
                  std::vector<float>& gather);
// multi_head_attention (not causal) over pre-packed keys / values: bitwise the same result.
void multi_head_attention_packed(const float* q, int nq, const PackedHeadKV* kv, int nk, int heads, int hd, float* out,
                                 std::vector<float>& workspace, ThreadPool* pool);

}  // namespace tp
