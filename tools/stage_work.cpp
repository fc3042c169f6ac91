#include "tools/stage_work.h"

#include "formats/ggml_types.h"

namespace tp_cli {
namespace {

struct MatrixBytes {
    double stored = 0, f32 = 0, values = 0;
    void add(const tp::Tensor& t) {
        if (!t.present()) return;
        const tp::WeightRef w = t.matrix();
        stored += static_cast<double>(w.rows) * static_cast<double>(tp::ggml_row_size(w.type, w.cols));
        f32 += 4.0 * static_cast<double>(w.rows) * static_cast<double>(w.cols);
        values += static_cast<double>(w.rows) * static_cast<double>(w.cols);
    }
};

void add_bytes(StageWork& s, const MatrixBytes& b) {
    s.weight_bytes += b.stored;
    s.weight_bytes_f32 += b.f32;
}

}  // namespace

StepWork step_work(const tp::Model& m, const tp::PolicyResult& r, int image_size) {
    const tp::ModelConfig& c = m.config();
    StepWork w;
    w.steps = c.num_sampling_steps;
    const double V = w.views;

    // Vision: per view, every stage's patch conv, and per depth unit a spatial and a channel block (spec 1.2): qkv of
    // the real tokens, window attention (every real query against the window's N positions, padding included),
    // channel attention (C / G wide per group), projections, MLPs (ratio from the tensors) and 4 depthwise 3x3 convs.
    MatrixBytes vb;
    int h = image_size, wd = image_size, cin = 3;
    for (int s = 0; s < c.n_stages(); ++s) {
        const tp::DavitStage& S = m.vision.stages[s];
        const int C = c.davit_dims[s], k = c.patch_size[s], st = c.patch_stride[s], p = c.patch_padding[s];
        h = (h + 2 * p - k) / st + 1;
        wd = (wd + 2 * p - k) / st + 1;
        const double T = static_cast<double>(h) * wd, Cd = C;
        w.vision.flop += V * 2 * T * Cd * cin * k * k;
        vb.add(S.conv_w);
        const double N = static_cast<double>(c.window_size) * c.window_size;
        for (int j = 0; j < c.davit_depths[s]; ++j) {
            for (const tp::DavitSubBlock* b : {&S.spatial[j], &S.channel[j]}) {
                const double hidden = static_cast<double>(b->ffn_up_w.shape[0]);
                w.vision.flop += V * (2 * T * Cd * 3 * Cd + 2 * T * Cd * Cd + 4 * T * Cd * hidden + 2 * 2 * T * Cd * 9);
                for (const tp::Tensor* t : {&b->attn_qkv_w, &b->attn_out_w, &b->ffn_up_w, &b->ffn_down_w}) vb.add(*t);
            }
            w.vision.flop += V * 4 * T * N * Cd;                   // window attention: Q K^T and P V
            w.vision.flop += V * 4 * T * Cd * Cd / c.davit_groups[s];  // channel attention
        }
        cin = C;
    }
    const double tokens_per_view = 1.0 + static_cast<double>(h) * wd;
    w.vision.flop += V * 2 * tokens_per_view * c.vision_dim() * c.text_d;
    vb.add(m.vision.proj_w);
    add_bytes(w.vision, vb);

    // Selector (spec 9.4 as runtime/selector.cpp computes it) and the context token's projection.
    const double D = c.text_d, Nv = r.n_visual_tokens;
    if (m.has_selector()) {
        const double Ng = static_cast<double>(r.token_ids.size() + r.proprio_ids.size());
        // logits (Nv x Ng x D), the guide-visual products P (Ng x Nv x D), the scores E P (Nv x Ng x Nv), the context
        // projection (D x D)
        w.selector.flop = 2 * Nv * Ng * D * 2 + 2 * Nv * Ng * Nv + 2 * D * D;
        MatrixBytes sb;
        sb.add(m.selector.ctx_proj_w);
        add_bytes(w.selector, sb);
    }

    // Encoder: N tokens through every layer: q, k, v, out projections, the MLP and attention.
    const double Ne = r.n_encoder_tokens;
    MatrixBytes eb;
    for (const tp::EncoderLayerWeights& L : m.text.layers) {
        const double F = static_cast<double>(L.up_w.shape[0]);
        w.encoder.flop += 8 * Ne * D * D + 4 * Ne * D * F + 4 * Ne * Ne * D;
        for (const tp::Tensor* t : {&L.q_w, &L.k_w, &L.v_w, &L.out_w, &L.up_w, &L.down_w}) eb.add(*t);
    }
    add_bytes(w.encoder, eb);

    // Action head: once per chunk the context (cond_linear) and every block's cross-attention K / V of the
    // context; per Euler step, for the act_window rows, every block's matrices and attention.
    const double Dd = c.dit_dim, M = c.act_window, Hm = c.dit_mlp_hidden, steps = w.steps;
    MatrixBytes once, per_step;
    once.add(m.action.cond_proj);
    w.action.flop += 2 * Ne * D * Dd;
    for (const tp::DitBlockWeights& b : m.action.blocks) {
        w.action.flop += 2 * 2 * Ne * Dd * Dd;
        once.add(b.ca_k);
        once.add(b.ca_v);
        w.action.flop += steps * (2 * M * Dd * 3 * Dd + 3 * 2 * M * Dd * Dd + 3 * 2 * M * Dd * Hm + 4 * M * M * Dd +
                                  4 * M * Ne * Dd);
        for (const tp::Tensor* t : {&b.sa_qkv, &b.sa_out, &b.ca_q, &b.ca_out, &b.ffn_gate, &b.ffn_up, &b.ffn_down})
            per_step.add(*t);
    }
    for (const tp::Tensor* t : {&m.action.enc_fc1_w, &m.action.enc_fc2_w, &m.action.dec_w}) per_step.add(*t);
    w.action.flop += steps * 2 * M * (2 * static_cast<double>(c.action_dim) * Dd + Dd * Dd);
    w.action.weight_bytes = once.stored + per_step.stored;
    w.action.weight_bytes_f32 = once.f32 + per_step.f32;
    w.action_once_bytes = once.stored;
    w.action_per_step_bytes = per_step.stored;
    w.action_once_bytes_f32 = once.f32;
    w.action_per_step_bytes_f32 = per_step.f32;
    w.action_streamed_bytes = once.stored + steps * per_step.stored;
    w.action_streamed_bytes_f32 = once.f32 + steps * per_step.f32;
    return w;
}

nlohmann::json to_json(const StepWork& w) {
    auto stage = [](const StageWork& s) {
        return nlohmann::json{{"flop", s.flop}, {"weight_bytes", s.weight_bytes}, {"weight_bytes_f32", s.weight_bytes_f32}};
    };
    return {{"vision", stage(w.vision)},
            {"selector", stage(w.selector)},
            {"encoder", stage(w.encoder)},
            {"action", stage(w.action)},
            {"action_once_bytes", w.action_once_bytes},
            {"action_per_step_bytes", w.action_per_step_bytes},
            {"action_once_bytes_f32", w.action_once_bytes_f32},
            {"action_per_step_bytes_f32", w.action_per_step_bytes_f32},
            {"action_streamed_bytes", w.action_streamed_bytes},
            {"action_streamed_bytes_f32", w.action_streamed_bytes_f32},
            {"views", w.views},
            {"euler_steps", w.steps}};
}

}  // namespace tp_cli
