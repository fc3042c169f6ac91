#include "runtime/encoder.h"

#include <algorithm>
#include <cmath>
#include <cstring>

#include "base/error.h"

namespace tp {

namespace {

// One head: S = q_h K_h^T, a (causal) softmax per row, out_h = S V_h (rows of ldo floats). S: nq x nk scratch;
// mm: matmul_serial scratch for both products (attention_matmul_bytes).
void attend_head(const float* qh, int nq, int nk, int hd, const WeightRef& keys, const WeightRef& values_t,
                 bool causal, float* S, float* out_h, int ldo, void* mm) {
    matmul_serial(qh, nq, hd, keys, nullptr, S, nk, mm);
    for (int i = 0; i < nq; ++i) {
        float* row = S + static_cast<size_t>(i) * nk;
        const int visible = causal ? std::min(nk, i + 1) : nk;
        softmax_row(row, visible);
        for (int j = visible; j < nk; ++j) row[j] = 0.0f;  // masked keys get exactly zero weight
    }
    matmul_serial(S, nq, nk, values_t, nullptr, out_h, ldo, mm);
}

size_t attention_matmul_bytes(int nq, int nk, int hd) {
    return std::max(matmul_serial_scratch_bytes(nq, WeightRef{GGMLType::F32, nullptr, nk, hd}),
                    matmul_serial_scratch_bytes(nq, WeightRef{GGMLType::F32, nullptr, hd, nk}));
}

void gather_head_q(const float* q, int nq, int W, int h, int hd, float* qh) {
    for (int i = 0; i < nq; ++i)
        std::memcpy(qh + static_cast<size_t>(i) * hd, q + static_cast<size_t>(i) * W + h * hd, sizeof(float) * hd);
}

// Gathers head h's keys [nk, hd] and values transposed [hd, nk] contiguous.
void gather_head_kv(const float* k, const float* v, int nk, int W, int h, int hd, float* kh, float* vt) {
    for (int j = 0; j < nk; ++j) {
        std::memcpy(kh + static_cast<size_t>(j) * hd, k + static_cast<size_t>(j) * W + h * hd, sizeof(float) * hd);
        for (int d = 0; d < hd; ++d) vt[static_cast<size_t>(d) * nk + j] = v[static_cast<size_t>(j) * W + h * hd + d];
    }
}

// Heads are independent, so running them on one thread changes no bit; below about 2^18 multiply-adds (the DiT's
// 10-row self-attention: 16 heads x 2 x 10 x 10 x 64) a parallel region costs more than it saves.
bool attention_in_parallel(ThreadPool* pool, int heads, int nq, int nk, int hd) {
    return pool && 2.0 * heads * static_cast<double>(nq) * nk * hd >= double(1 << 18);
}

}  // namespace

void multi_head_attention(const float* q, const float* k, const float* v, int nq, int nk, int heads, int hd,
                          bool causal, float* out, std::vector<float>& workspace, ThreadPool* pool) {
    const int W = heads * hd;
    const int n_workers = pool ? pool->size() : 1;
    // Per worker: scores nq x nk, and the head's q, k (rows) and v^T gathered contiguous for the matmul kernel.
    const size_t per_worker = static_cast<size_t>(nq) * nk + static_cast<size_t>(nq) * hd + 2 * static_cast<size_t>(nk) * hd;
    const size_t stride = size_workspaces(workspace, n_workers, per_worker, attention_matmul_bytes(nq, nk, hd));
    auto task = [&](int64_t begin, int64_t end, int worker) {
        float* S = tp::workspace(workspace, stride, worker);
        void* mm = workspace_matmul_scratch(S, per_worker);
        float* qh = S + static_cast<size_t>(nq) * nk;
        float* kh = qh + static_cast<size_t>(nq) * hd;
        float* vt = kh + static_cast<size_t>(nk) * hd;
        for (int64_t h = begin; h < end; ++h) {
            gather_head_q(q, nq, W, int(h), hd, qh);
            gather_head_kv(k, v, nk, W, int(h), hd, kh, vt);
            attend_head(qh, nq, nk, hd, WeightRef{GGMLType::F32, kh, nk, hd}, WeightRef{GGMLType::F32, vt, hd, nk},
                        causal, S, out + h * hd, W, mm);
        }
    };
    if (attention_in_parallel(pool, heads, nq, nk, hd))
        pool->parallel_for(heads, task);
    else
        task(0, heads, 0);
}

void pack_head_kv(const float* k, const float* v, int nk, int heads, int hd, PackedHeadKV* kv,
                  std::vector<float>& gather) {
    const int W = heads * hd;
    gather.resize(2 * static_cast<size_t>(nk) * hd);
    float* kh = gather.data();
    float* vt = kh + static_cast<size_t>(nk) * hd;
    for (int h = 0; h < heads; ++h) {
        gather_head_kv(k, v, nk, W, h, hd, kh, vt);
        pack_weights_into(WeightRef{GGMLType::F32, kh, nk, hd}, kv[h].keys, nullptr);
        pack_weights_into(WeightRef{GGMLType::F32, vt, hd, nk}, kv[h].values_t, nullptr);
    }
}

void multi_head_attention_packed(const float* q, int nq, const PackedHeadKV* kv, int nk, int heads, int hd, float* out,
                                 std::vector<float>& workspace, ThreadPool* pool) {
    const int W = heads * hd;
    const int n_workers = pool ? pool->size() : 1;
    const size_t per_worker = static_cast<size_t>(nq) * nk + static_cast<size_t>(nq) * hd;
    const size_t stride = size_workspaces(workspace, n_workers, per_worker, attention_matmul_bytes(nq, nk, hd));
    auto task = [&](int64_t begin, int64_t end, int worker) {
        float* S = tp::workspace(workspace, stride, worker);
        void* mm = workspace_matmul_scratch(S, per_worker);
        float* qh = S + static_cast<size_t>(nq) * nk;
        for (int64_t h = begin; h < end; ++h) {
            const PackedWeights* K = kv[h].keys.get();
            const PackedWeights* Vt = kv[h].values_t.get();
            if (!K || !Vt || K->rows() != nk || K->cols() != hd || Vt->rows() != hd || Vt->cols() != nk)
                fail("attention: head ", h, "'s packed keys / values do not match ", nk, " keys of ", hd);
            gather_head_q(q, nq, W, int(h), hd, qh);
            attend_head(qh, nq, nk, hd, WeightRef{GGMLType::F32, nullptr, nk, hd, K},
                        WeightRef{GGMLType::F32, nullptr, hd, nk, Vt}, false, S, out + h * hd, W, mm);
        }
    };
    if (attention_in_parallel(pool, heads, nq, nk, hd))
        pool->parallel_for(heads, task);
    else
        task(0, heads, 0);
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
    s.attn_out.resize(nd);
    s.branch.resize(nd);
    s.hidden.resize(static_cast<size_t>(N) * F);
    const float scale = 1.0f / std::sqrt(static_cast<float>(hd));
    for (const EncoderLayerWeights& L : m.text.layers) {
        linear(x, N, L.q_w, &L.q_b, s.q.data(), pool);
        for (size_t i = 0; i < nd; ++i) s.q[i] *= scale;  // HF BART scales q after the projection (bias included)
        linear(x, N, L.k_w, &L.k_b, s.k.data(), pool);
        linear(x, N, L.v_w, &L.v_b, s.v.data(), pool);
        multi_head_attention(s.q.data(), s.k.data(), s.v.data(), N, N, heads, hd, false, s.attn_out.data(),
                             s.attn_workspace, pool);
        linear(s.attn_out.data(), N, L.out_w, &L.out_b, s.branch.data(), pool);
        add_inplace(x, s.branch.data(), static_cast<int64_t>(nd));
        layer_norm(x, N, D, L.attn_norm_w.f32(), L.attn_norm_b.f32(), c.eps_ln);
        linear(x, N, L.up_w, &L.up_b, s.hidden.data(), pool);
        gelu_erf(s.hidden.data(), static_cast<int64_t>(N) * F);
        linear(s.hidden.data(), N, L.down_w, &L.down_b, s.branch.data(), pool);
        add_inplace(x, s.branch.data(), static_cast<int64_t>(nd));
        layer_norm(x, N, D, L.ffn_norm_w.f32(), L.ffn_norm_b.f32(), c.eps_ln);
    }
}

}  // namespace tp
