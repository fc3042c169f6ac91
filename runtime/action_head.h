// FLOWER's action head (spec 3): a flow transformer that predicts the velocity v(z, t) of a 10 x 7 action chunk,
// conditioned on the VLM features through cross-attention and on t through AdaLN modulation.
// Everything that depends only on the features (cross-attention keys / values) is built once per chunk in
// ActionContext; everything that depends only on t (time embedding, all modulation vectors) comes from the
// converter's precomputed tables when t is on the table's grid, else is computed with the same code.
#pragma once
#include <vector>

#include "kernels/kernels.h"
#include "runtime/encoder.h"
#include "runtime/model.h"

namespace tp {

// The t-only conditioning: c(t) [A] and, per block, the six modulation vectors (shift_msa, scale_msa, gate_msa,
// shift_mlp, scale_mlp, gate_mlp), each [A], already summed with the global AdaLN chunks.
struct TimeConditioning {
    std::vector<float> cond;  // [A]
    std::vector<float> mods;  // [layers, 6, A]
};

void frequency_condition(const Model& m, float* out /*A*/, ThreadPool* pool);  // LN0(frequency_embedder(3.0))
// Computes from the raw weights (ignores the precomputed tables). freq_cond: LN0(frequency_embedder(3.0)).
void compute_time_conditioning(const Model& m, double t, const float* freq_cond, TimeConditioning& out,
                               ThreadPool* pool);
// Uses the precomputed row when t equals a grid time exactly, else compute_time_conditioning. t is a double so
// that adaptive samplers condition on the time they ask for; a grid time (float) converts exactly.
void time_conditioning(const Model& m, double t, TimeConditioning& out, ThreadPool* pool);

struct ActionContext {
    int n_tokens = 0;
    std::vector<float> context;                 // cond_linear(RmsNorm(features)) [N, A]
    std::vector<std::vector<float>> keys, vals; // per block: RmsNorm_k(k_proj(context)) and v_proj(context) [N, A]
    // The same keys / values per block and head in matmul's panels [layers * heads] (runtime/encoder.h): every Euler
    // step's cross-attention reads them as they are, instead of gathering and packing each head's slices again.
    std::vector<PackedHeadKV> head_kv;
    std::vector<float> normed;                  // scratch: RmsNorm(features)
    std::vector<float> gather;                  // scratch: a head's slices before packing
};

void action_context(const Model& m, const float* features, int N, ActionContext& ctx, ThreadPool* pool);

// flow_velocity's buffers (sized on first use, reused by every later call). [T, A] unless said otherwise.
struct ActionScratch {
    std::vector<float> x;           // the residual stream
    std::vector<float> normed;      // a sublayer's input: RmsNorm(x), modulated where the block modulates
    std::vector<float> branch;      // a sublayer's output, before it is added (gated or not) to x
    std::vector<float> enc_hidden;  // the action encoder's hidden layer
    std::vector<float> qkv;         // self-attention's fused projection [T, 3A]
    std::vector<float> queries, keys, values;  // self-attention's (keys and values) and both attentions' queries
    std::vector<float> attn_out;    // an attention's head outputs, before its output projection
    std::vector<float> gate, up;    // the SwiGLU MLP's two projections [T, dit_mlp_hidden]
    std::vector<float> attn_workspace;  // multi_head_attention's per-worker scores and gathered head slices
};

// v = f(z, t): z and v are [act_window, action_dim].
void flow_velocity(const Model& m, const ActionContext& ctx, const TimeConditioning& tc, const float* z, float* v,
                   ActionScratch& s, ThreadPool* pool);

}  // namespace tp
