#include "runtime/encoder.h"

#include <cmath>

#include "formats/error.h"

namespace tp {

void multi_head_attention(const float* q, const float* k, const float* v, int nq, int nk, int heads, int hd,
                          bool causal, float* out, std::vector<float>& scores, ThreadPool* pool) {
    const int W = heads * hd;
    const int n_workers = pool ? pool->size() : 1;
    scores.resize(static_cast<size_t>(n_workers) * nk);
    auto task = [&](int64_t begin, int64_t end, int worker) {
        float* srow = &scores[static_cast<size_t>(worker) * nk];
        for (int64_t t = begin; t < end; ++t) {
            const int h = static_cast<int>(t / nq), i = static_cast<int>(t % nq);
            const float* qi = q + static_cast<size_t>(i) * W + h * hd;
            const int nkeys = causal ? std::min(nk, i + 1) : nk;
            for (int j = 0; j < nkeys; ++j) {
                const float* kj = k + static_cast<size_t>(j) * W + h * hd;
                float acc = 0.0f;
                for (int d = 0; d < hd; ++d) acc += qi[d] * kj[d];
                srow[j] = acc;
            }
            softmax_row(srow, nkeys);
            float* oi = out + static_cast<size_t>(i) * W + h * hd;
            for (int d = 0; d < hd; ++d) oi[d] = 0.0f;
            for (int j = 0; j < nkeys; ++j) {
                const float p = srow[j];
                const float* vj = v + static_cast<size_t>(j) * W + h * hd;
                for (int d = 0; d < hd; ++d) oi[d] += p * vj[d];
            }
        }
    };
    const int64_t n_tasks = static_cast<int64_t>(heads) * nq;
    if (pool)
        pool->parallel_for(n_tasks, task);
    else
        task(0, n_tasks, 0);
}

void encoder_forward(const Model& m, float* x, int N, EncoderScratch& s, ThreadPool* pool) {
    const ModelConfig& c = m.config();
    const int D = c.text_d, heads = c.text_heads, hd = D / heads, F = c.text_ffn;
    if (N > c.max_positions) fail("encoder: sequence of ", N, " tokens exceeds max_positions ", c.max_positions);
    const float* pos = m.text.pos_embd.f32();
    for (int p = 0; p < N; ++p)
        add_inplace(x + static_cast<size_t>(p) * D, pos + static_cast<size_t>(p + c.pos_offset) * D, D);
    layer_norm(x, N, D, m.text.embd_norm_w.f32(), m.text.embd_norm_b.f32(), c.eps_ln);
    const size_t nd = static_cast<size_t>(N) * D;
    s.q.resize(nd);
    s.k.resize(nd);
    s.v.resize(nd);
    s.attn.resize(nd);
    s.t0.resize(nd);
    s.hidden.resize(static_cast<size_t>(N) * F);
    const float scale = 1.0f / std::sqrt(static_cast<float>(hd));
    for (const EncoderLayerWeights& L : m.text.layers) {
        linear(x, N, L.q_w, &L.q_b, s.q.data(), pool);
        for (size_t i = 0; i < nd; ++i) s.q[i] *= scale;  // HF BART scales q after the projection (bias included)
        linear(x, N, L.k_w, &L.k_b, s.k.data(), pool);
        linear(x, N, L.v_w, &L.v_b, s.v.data(), pool);
        multi_head_attention(s.q.data(), s.k.data(), s.v.data(), N, N, heads, hd, false, s.attn.data(), s.scores, pool);
        linear(s.attn.data(), N, L.out_w, &L.out_b, s.t0.data(), pool);
        add_inplace(x, s.t0.data(), static_cast<int64_t>(nd));
        layer_norm(x, N, D, L.attn_norm_w.f32(), L.attn_norm_b.f32(), c.eps_ln);
        linear(x, N, L.up_w, &L.up_b, s.hidden.data(), pool);
        gelu_erf(s.hidden.data(), static_cast<int64_t>(N) * F);
        linear(s.hidden.data(), N, L.down_w, &L.down_b, s.t0.data(), pool);
        add_inplace(x, s.t0.data(), static_cast<int64_t>(nd));
        layer_norm(x, N, D, L.ffn_norm_w.f32(), L.ffn_norm_b.f32(), c.eps_ln);
    }
}

}  // namespace tp
