#include "runtime/action_head.h"

#include <cmath>
#include <cstring>

#include "base/error.h"
#include "kernels/vecops.h"
#include "runtime/encoder.h"

namespace tp {
namespace {

// [cos(args), sin(args)] over `half` frequencies.
void sinusoid(const float* freqs, int half, double t, bool args_in_f32, float* out) {
    for (int k = 0; k < half; ++k) {
        // t_embedder: frequencies are f32 tensors but t * f is evaluated at the reference's precision (double);
        // frequency_embedder: FLOWER forces the whole sinusoid to f32 (spec 9.10).
        const double arg = args_in_f32 ? static_cast<double>(static_cast<float>(t) * freqs[k]) : t * freqs[k];
        out[k] = static_cast<float>(std::cos(arg));
        out[half + k] = static_cast<float>(std::sin(arg));
    }
}

// Linear(F, A) -> SiLU -> Linear(A, A) on one row.
void embedder_mlp(const float* in, const Tensor& w1, const Tensor& b1, const Tensor& w2, const Tensor& b2, float* out,
                  ThreadPool* pool) {
    std::vector<float> h(w1.shape[0]);
    linear(in, 1, w1, &b1, h.data(), pool);
    silu(h.data(), static_cast<int64_t>(h.size()));
    linear(h.data(), 1, w2, &b2, out, pool);
}

constexpr double kLn0Eps = 1e-6;

}  // namespace

void frequency_condition(const Model& m, float* out, ThreadPool* pool) {
    const ModelConfig& c = m.config();
    const int half = c.freq_emb_size / 2;
    std::vector<float> freqs(half), emb(c.freq_emb_size);
    // torch: exp(-ln(1000) * arange(half, f32) / half), all f32
    const float neg_log = static_cast<float>(-std::log(1000.0));
    for (int k = 0; k < half; ++k) freqs[k] = std::exp((neg_log * static_cast<float>(k)) / static_cast<float>(half));
    sinusoid(freqs.data(), half, c.frequency_value, true, emb.data());
    embedder_mlp(emb.data(), m.action.f_fc1_w, m.action.f_fc1_b, m.action.f_fc2_w, m.action.f_fc2_b, out, pool);
    layer_norm0(out, c.dit_dim, kLn0Eps);
}

void compute_time_conditioning(const Model& m, double t, const float* freq_cond, TimeConditioning& out,
                               ThreadPool* pool) {
    const ModelConfig& c = m.config();
    const ActionWeights& a = m.action;
    const int A = c.dit_dim, half = c.freq_emb_size / 2;
    std::vector<float> freqs(half), emb(c.freq_emb_size);
    // torch: 1000 * exp(-ln(10000) * arange(half) / half), f32
    const float neg_log = static_cast<float>(-std::log(10000.0));
    for (int k = 0; k < half; ++k)
        freqs[k] = 1000.0f * std::exp((neg_log * static_cast<float>(k)) / static_cast<float>(half));
    sinusoid(freqs.data(), half, t, false, emb.data());
    out.cond.resize(A);
    embedder_mlp(emb.data(), a.t_fc1_w, a.t_fc1_b, a.t_fc2_w, a.t_fc2_b, out.cond.data(), pool);
    layer_norm0(out.cond.data(), A, kLn0Eps);
    for (int i = 0; i < A; ++i) out.cond[i] += freq_cond[i];  // + LN0(proprio = 0) = 0

    std::vector<float> act(out.cond);
    silu(act.data(), A);
    std::vector<float> global(9 * static_cast<size_t>(A));
    linear(act.data(), 1, a.adaln_global, nullptr, global.data(), pool);
    out.mods.resize(static_cast<size_t>(c.dit_layers) * 6 * A);
    std::vector<float> low(c.lora_dim);
    for (int b = 0; b < c.dit_layers; ++b) {
        const DitBlockWeights& k = a.blocks[b];
        float* mod = &out.mods[static_cast<size_t>(b) * 6 * A];
        linear(act.data(), 1, k.ada_down_w, &k.ada_down_b, low.data(), pool);
        linear(low.data(), 1, k.ada_up_w, &k.ada_up_b, mod, pool);
        for (int i = 0; i < 6 * A; ++i) mod[i] += global[i];  // only global chunks 0..5 are consumed
    }
}

void time_conditioning(const Model& m, double t, TimeConditioning& out, ThreadPool* pool) {
    const ModelConfig& c = m.config();
    const ActionWeights& a = m.action;
    const int A = c.dit_dim;
    for (size_t g = 0; g < a.t_grid.size(); ++g) {
        if (a.t_grid[g] != t) continue;
        out.cond.assign(a.pre_cond.f32() + g * A, a.pre_cond.f32() + (g + 1) * A);
        out.mods.resize(static_cast<size_t>(c.dit_layers) * 6 * A);
        for (int b = 0; b < c.dit_layers; ++b)
            std::memcpy(&out.mods[static_cast<size_t>(b) * 6 * A], a.blocks[b].pre_mod.f32() + g * 6 * A,
                        sizeof(float) * 6 * A);
        return;
    }
    std::vector<float> freq(A);
    if (a.pre_freq_cond.present())
        std::memcpy(freq.data(), a.pre_freq_cond.f32(), sizeof(float) * A);
    else
        frequency_condition(m, freq.data(), pool);
    compute_time_conditioning(m, t, freq.data(), out, pool);
}

void action_context(const Model& m, const float* features, int N, ActionContext& ctx, ThreadPool* pool) {
    const ModelConfig& c = m.config();
    const ActionWeights& a = m.action;
    const int D = c.text_d, A = c.dit_dim, hd = c.dit_head_dim, heads = c.dit_heads;
    ctx.n_tokens = N;
    std::vector<float>& normed = ctx.normed;
    normed.resize(static_cast<size_t>(N) * D);
    rms_norm_to(features, normed.data(), N, D, a.cond_norm.f32(), c.eps_rms);
    ctx.context.resize(static_cast<size_t>(N) * A);
    linear(normed.data(), N, a.cond_proj, nullptr, ctx.context.data(), pool);
    ctx.keys.resize(c.dit_layers);
    ctx.vals.resize(c.dit_layers);
    for (int b = 0; b < c.dit_layers; ++b) {
        const DitBlockWeights& k = a.blocks[b];
        ctx.keys[b].resize(static_cast<size_t>(N) * A);
        ctx.vals[b].resize(static_cast<size_t>(N) * A);
        linear(ctx.context.data(), N, k.ca_k, nullptr, ctx.keys[b].data(), pool);
        rms_norm_to(ctx.keys[b].data(), ctx.keys[b].data(), static_cast<int64_t>(N) * heads, hd, k.ca_k_norm.f32(),
                    c.eps_rms);
        linear(ctx.context.data(), N, k.ca_v, nullptr, ctx.vals[b].data(), pool);
    }
    // On the calling thread: packing is a small part of this stage, and a worker's first packing would grow its
    // thread-local scratch inside a later step (the allocation contract of runtime/policy.h).
    ctx.head_kv.resize(static_cast<size_t>(c.dit_layers) * heads);
    for (int b = 0; b < c.dit_layers; ++b)
        pack_head_kv(ctx.keys[b].data(), ctx.vals[b].data(), N, heads, hd, &ctx.head_kv[static_cast<size_t>(b) * heads],
                     ctx.gather);
}

void flow_velocity(const Model& m, const ActionContext& ctx, const TimeConditioning& tc, const float* z, float* v,
                   ActionScratch& s, ThreadPool* pool) {
    const ModelConfig& c = m.config();
    const ActionWeights& a = m.action;
    const int A = c.dit_dim, T = c.act_window, hd = c.dit_head_dim, heads = c.dit_heads, H = c.dit_mlp_hidden;
    const size_t TA = static_cast<size_t>(T) * A;
    s.x.resize(TA);
    s.normed.resize(TA);
    s.branch.resize(TA);
    s.enc_hidden.resize(TA);
    s.queries.resize(TA);
    s.keys.resize(TA);
    s.values.resize(TA);
    s.attn_out.resize(TA);
    s.qkv.resize(3 * TA);
    s.gate.resize(static_cast<size_t>(T) * H);
    s.up.resize(static_cast<size_t>(T) * H);

    // action encoder: fc1 -> GELU -> fc2
    linear(z, T, a.enc_fc1_w, &a.enc_fc1_b, s.enc_hidden.data(), pool);
    gelu_erf(s.enc_hidden.data(), static_cast<int64_t>(TA));
    linear(s.enc_hidden.data(), T, a.enc_fc2_w, &a.enc_fc2_b, s.x.data(), pool);

    const float scale = 1.0f / std::sqrt(static_cast<float>(hd));
    const int half = hd / 2;
    for (int b = 0; b < c.dit_layers; ++b) {
        const DitBlockWeights& k = a.blocks[b];
        const float* mod = &tc.mods[static_cast<size_t>(b) * 6 * A];
        const float *shift_msa = mod, *scale_msa = mod + A, *gate_msa = mod + 2 * A;
        const float *shift_mlp = mod + 3 * A, *scale_mlp = mod + 4 * A, *gate_mlp = mod + 5 * A;

        // a) causal self-attention with q/k RmsNorm and RoPE, modulated and gated
        rms_norm_to(s.x.data(), s.normed.data(), T, A, k.norm1.f32(), c.eps_rms);
        for (int t = 0; t < T; ++t)
            for (int i = 0; i < A; ++i)
                s.normed[t * A + i] = s.normed[t * A + i] * (1.0f + scale_msa[i]) + shift_msa[i];
        linear(s.normed.data(), T, k.sa_qkv, nullptr, s.qkv.data(), pool);
        // split into q, k, v [T, A]
        for (int t = 0; t < T; ++t) {
            std::memcpy(&s.queries[t * A], &s.qkv[static_cast<size_t>(t) * 3 * A], sizeof(float) * A);
            std::memcpy(&s.keys[t * A], &s.qkv[static_cast<size_t>(t) * 3 * A + A], sizeof(float) * A);
            std::memcpy(&s.values[t * A], &s.qkv[static_cast<size_t>(t) * 3 * A + 2 * A], sizeof(float) * A);
        }
        const int64_t head_rows = static_cast<int64_t>(T) * heads;  // [T, heads, hd] as rows of hd
        rms_norm_to(s.queries.data(), s.queries.data(), head_rows, hd, k.sa_q_norm.f32(), c.eps_rms);
        rms_norm_to(s.keys.data(), s.keys.data(), head_rows, hd, k.sa_k_norm.f32(), c.eps_rms);
        const float* cosb = k.rope_cos.f32();
        const float* sinb = k.rope_sin.f32();
        for (float* buf : {s.queries.data(), s.keys.data()}) {
            for (int t = 0; t < T; ++t)
                for (int hh = 0; hh < heads; ++hh) {
                    float* x = buf + static_cast<size_t>(t) * A + hh * hd;
                    for (int i = 0; i < half; ++i) {
                        const float cs = cosb[t * half + i], sn = sinb[t * half + i];
                        const float x1 = x[i], x2 = x[half + i];
                        x[i] = x1 * cs - x2 * sn;
                        x[half + i] = x2 * cs + x1 * sn;
                    }
                }
        }
        for (size_t i = 0; i < TA; ++i) s.queries[i] *= scale;
        multi_head_attention(s.queries.data(), s.keys.data(), s.values.data(), T, T, heads, hd, true,
                             s.attn_out.data(), s.attn_workspace, pool);
        linear(s.attn_out.data(), T, k.sa_out, nullptr, s.branch.data(), pool);
        for (int t = 0; t < T; ++t)
            for (int i = 0; i < A; ++i) s.x[t * A + i] += gate_msa[i] * s.branch[t * A + i];

        // b) cross-attention to the VLM context: no modulation, no gate, no RoPE, no mask
        rms_norm_to(s.x.data(), s.normed.data(), T, A, k.norm2.f32(), c.eps_rms);
        linear(s.normed.data(), T, k.ca_q, nullptr, s.queries.data(), pool);
        rms_norm_to(s.queries.data(), s.queries.data(), head_rows, hd, k.ca_q_norm.f32(), c.eps_rms);
        for (size_t i = 0; i < TA; ++i) s.queries[i] *= scale;
        multi_head_attention_packed(s.queries.data(), T, &ctx.head_kv[static_cast<size_t>(b) * heads], ctx.n_tokens,
                                    heads, hd, s.attn_out.data(), s.attn_workspace, pool);
        linear(s.attn_out.data(), T, k.ca_out, nullptr, s.branch.data(), pool);
        add_inplace(s.x.data(), s.branch.data(), static_cast<int64_t>(TA));

        // c) SwiGLU MLP, modulated and gated
        rms_norm_to(s.x.data(), s.normed.data(), T, A, k.norm3.f32(), c.eps_rms);
        for (int t = 0; t < T; ++t)
            for (int i = 0; i < A; ++i)
                s.normed[t * A + i] = s.normed[t * A + i] * (1.0f + scale_mlp[i]) + shift_mlp[i];
        // gate and up share their input: one parallel region for both (bitwise the two linear() calls)
        const MatmulTarget mlp_in[2] = {{k.ffn_gate.matrix(), nullptr, s.gate.data(), H},
                                        {k.ffn_up.matrix(), nullptr, s.up.data(), H}};
        matmul_multi(s.normed.data(), T, A, mlp_in, 2, pool);
        silu_mul_inplace(s.gate.data(), s.up.data(), static_cast<int64_t>(T) * H);
        linear(s.gate.data(), T, k.ffn_down, nullptr, s.branch.data(), pool);
        for (int t = 0; t < T; ++t)
            for (int i = 0; i < A; ++i) s.x[t * A + i] += gate_mlp[i] * s.branch[t * A + i];
    }
    linear(s.x.data(), T, a.dec_w, &a.dec_b, v, pool);
}

}  // namespace tp
