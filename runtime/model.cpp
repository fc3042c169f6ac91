#include "runtime/model.h"


#include "base/error.h"

namespace tp {
namespace {

// Looks tensors up by GGUF name and checks their PyTorch-order shape. Every failure names file and tensor.
struct TensorLoader {
    const GGUFReader& r;

    Tensor get(const std::string& name, const std::vector<int64_t>& shape, bool required = true) const {
        Tensor t;
        t.name = name;
        const GGUFTensorInfo* info = r.find_tensor(name);
        if (!info) {
            if (required) fail(r.path(), ": required tensor '", name, "' is missing");
            return t;
        }
        t.type = info->type;
        t.shape = info->torch_shape();
        t.data = info->data;
        if (!shape.empty() && t.shape != shape)
            fail(r.path(), ": tensor '", name, "' has shape ", shape_string(t.shape), ", expected ", shape_string(shape));
        return t;
    }
    Tensor get_f32(const std::string& name, const std::vector<int64_t>& shape, bool required = true) const {
        Tensor t = get(name, shape, required);
        if (t.present() && t.type != GGMLType::F32)
            fail(r.path(), ": tensor '", name, "' must be f32, file has ", ggml_type_name(t.type));
        return t;
    }
    // Linear weight [out, in] of any supported type; bias [out] f32.
    Tensor mat(const std::string& name, int64_t out, int64_t in) const {
        Tensor t = get(name, {out, in});
        if (!ggml_type_info(static_cast<uint32_t>(t.type)) ||
            !ggml_type_info(static_cast<uint32_t>(t.type))->implemented)
            fail(r.path(), ": tensor '", name, "' has unsupported type ", ggml_type_name(t.type));
        return t;
    }
};

}  // namespace

std::unique_ptr<Model> Model::partial(const ModelConfig& cfg) {
    auto m = std::unique_ptr<Model>(new Model());
    m->cfg_ = cfg;
    return m;
}

const std::string& Model::path() const {
    static const std::string none = "(tables)";
    return gguf_ ? gguf_->path() : none;
}

std::unique_ptr<Model> Model::load(const std::string& path) {
    auto m = std::unique_ptr<Model>(new Model());
    m->gguf_ = std::make_unique<GGUFReader>(path);
    const GGUFReader& r = *m->gguf_;
    const GGUFValue* arch = r.find("general.architecture");
    if (!arch || arch->type != GGUFType::STRING || arch->s != "thinkproprio")
        fail(path, ": general.architecture is not 'thinkproprio' (not a model converted by thinkproprio convert)");
    m->cfg_ = ModelConfig::from_gguf(r);
    const ModelConfig& c = m->cfg_;
    m->tokenizer_ = std::make_unique<Tokenizer>(TokenizerData::from_gguf(r));
    m->prompt_template_ = r.get_string("thinkproprio.prompt_template");
    if (m->prompt_template_.find("{instruction}") == std::string::npos)
        fail(path, ": thinkproprio.prompt_template has no {instruction} placeholder");
    if (const GGUFValue* v = r.find("thinkproprio.flow_token_id")) m->flow_token_id_ = static_cast<int>(v->u);

    TensorLoader L{r};
    auto S = [](const char* fmt, int a, int b = -1) {
        std::string s(fmt);
        auto put = [&](const char* key, int v) {
            size_t p = s.find(key);
            if (p != std::string::npos) s.replace(p, std::string(key).size(), std::to_string(v));
        };
        put("{s}", a);
        if (b >= 0) put("{j}", b);
        put("{b}", a);
        return s;
    };

    // ---- vision
    const int ns = c.n_stages();
    int in_ch = 3;
    for (int s = 0; s < ns; ++s) {
        DavitStage st;
        const int C = c.davit_dims[s], k = c.patch_size[s];
        st.conv_w = L.get(S("v.conv.{s}.weight", s), {C, in_ch, k, k});
        st.conv_b = L.get_f32(S("v.conv.{s}.bias", s), {C});
        const int norm_ch = c.patch_prenorm[s] ? in_ch : C;
        st.norm_w = L.get_f32(S("v.conv.{s}.norm.weight", s), {norm_ch});
        st.norm_b = L.get_f32(S("v.conv.{s}.norm.bias", s), {norm_ch});
        const int hidden = static_cast<int>(C * c.mlp_ratio);
        for (int j = 0; j < c.davit_depths[s]; ++j) {
            for (int kind = 0; kind < 2; ++kind) {
                const std::string p = S("v.blk.{s}.{j}.", s, j) + (kind == 0 ? "sp." : "ch.");
                DavitSubBlock b;
                b.dw1_w = L.get_f32(p + "dw1.weight", {C, 1, 3, 3});
                b.dw1_b = L.get_f32(p + "dw1.bias", {C});
                b.attn_norm_w = L.get_f32(p + "attn_norm.weight", {C});
                b.attn_norm_b = L.get_f32(p + "attn_norm.bias", {C});
                b.attn_qkv_w = L.mat(p + "attn_qkv.weight", 3 * C, C);
                b.attn_qkv_b = L.get_f32(p + "attn_qkv.bias", {3 * C});
                b.attn_out_w = L.mat(p + "attn_out.weight", C, C);
                b.attn_out_b = L.get_f32(p + "attn_out.bias", {C});
                b.dw2_w = L.get_f32(p + "dw2.weight", {C, 1, 3, 3});
                b.dw2_b = L.get_f32(p + "dw2.bias", {C});
                b.ffn_norm_w = L.get_f32(p + "ffn_norm.weight", {C});
                b.ffn_norm_b = L.get_f32(p + "ffn_norm.bias", {C});
                b.ffn_up_w = L.mat(p + "ffn_up.weight", hidden, C);
                b.ffn_up_b = L.get_f32(p + "ffn_up.bias", {hidden});
                b.ffn_down_w = L.mat(p + "ffn_down.weight", C, hidden);
                b.ffn_down_b = L.get_f32(p + "ffn_down.bias", {C});
                (kind == 0 ? st.spatial : st.channel).push_back(std::move(b));
            }
        }
        m->vision.stages.push_back(std::move(st));
        in_ch = C;
    }
    const int CV = c.vision_dim(), D = c.text_d;
    m->vision.pos_row = L.get_f32("v.pos_row", {c.pos_embed_rows, CV / 2});
    m->vision.pos_col = L.get_f32("v.pos_col", {c.pos_embed_rows, CV / 2});
    m->vision.temporal = L.get_f32("v.temporal", {c.temporal_max, CV});
    m->vision.proj_w = L.mat("v.proj.weight", D, CV);
    m->vision.proj_norm_w = L.get_f32("v.proj_norm.weight", {D});
    m->vision.proj_norm_b = L.get_f32("v.proj_norm.bias", {D});

    // ---- text encoder
    m->text.tok_embd = L.get("t.tok_embd", {c.vocab_rows, D});
    m->text.flow_embd = L.get_f32("t.flow_embd", {1, 1, D}, false);
    m->text.pos_embd = L.get_f32("t.pos_embd", {c.max_positions + c.pos_offset, D});
    m->text.embd_norm_w = L.get_f32("t.embd_norm.weight", {D});
    m->text.embd_norm_b = L.get_f32("t.embd_norm.bias", {D});
    for (int b = 0; b < c.text_layers; ++b) {
        const std::string p = "t.blk." + std::to_string(b) + ".";
        EncoderLayerWeights e;
        e.q_w = L.mat(p + "attn_q.weight", D, D);
        e.q_b = L.get_f32(p + "attn_q.bias", {D});
        e.k_w = L.mat(p + "attn_k.weight", D, D);
        e.k_b = L.get_f32(p + "attn_k.bias", {D});
        e.v_w = L.mat(p + "attn_v.weight", D, D);
        e.v_b = L.get_f32(p + "attn_v.bias", {D});
        e.out_w = L.mat(p + "attn_out.weight", D, D);
        e.out_b = L.get_f32(p + "attn_out.bias", {D});
        e.attn_norm_w = L.get_f32(p + "attn_norm.weight", {D});
        e.attn_norm_b = L.get_f32(p + "attn_norm.bias", {D});
        e.up_w = L.mat(p + "ffn_up.weight", c.text_ffn, D);
        e.up_b = L.get_f32(p + "ffn_up.bias", {c.text_ffn});
        e.down_w = L.mat(p + "ffn_down.weight", D, c.text_ffn);
        e.down_b = L.get_f32(p + "ffn_down.bias", {D});
        e.ffn_norm_w = L.get_f32(p + "ffn_norm.weight", {D});
        e.ffn_norm_b = L.get_f32(p + "ffn_norm.bias", {D});
        m->text.layers.push_back(std::move(e));
    }

    // ---- selector (ThinkProprio only)
    if (!c.flower_mode) {
        SelectorWeights& s = m->selector;
        s.visual_norm = L.get_f32("s.visual_norm.weight", {D}, false);
        s.lang_guide_norm = L.get_f32("s.lang.guide_norm.weight", {D}, false);
        s.lang_query_norm = L.get_f32("s.lang.query_norm.weight", {D}, false);
        s.prop_guide_norm = L.get_f32("s.prop.guide_norm.weight", {D}, false);
        s.prop_query_norm = L.get_f32("s.prop.query_norm.weight", {D}, false);
        s.ctx_proj_w = L.mat("s.ctx_proj.weight", D, D);
        s.ctx_proj_b = L.get_f32("s.ctx_proj.bias", {D}, false);
        s.prop_guide_table = L.get_f32("pre.prop_guide", {c.n_bins, D}, false);
    }

    // ---- action head
    const int A = c.dit_dim, hd = c.dit_head_dim, F = c.freq_emb_size, H = c.dit_mlp_hidden, R = c.lora_dim;
    ActionWeights& a = m->action;
    a.cond_norm = L.get_f32("a.cond_norm.weight", {D});
    a.cond_proj = L.mat("a.cond_proj.weight", A, D);
    a.t_fc1_w = L.mat("a.t_embd.fc1.weight", A, F);
    a.t_fc1_b = L.get_f32("a.t_embd.fc1.bias", {A});
    a.t_fc2_w = L.mat("a.t_embd.fc2.weight", A, A);
    a.t_fc2_b = L.get_f32("a.t_embd.fc2.bias", {A});
    a.f_fc1_w = L.mat("a.f_embd.fc1.weight", A, F);
    a.f_fc1_b = L.get_f32("a.f_embd.fc1.bias", {A});
    a.f_fc2_w = L.mat("a.f_embd.fc2.weight", A, A);
    a.f_fc2_b = L.get_f32("a.f_embd.fc2.bias", {A});
    a.adaln_global = L.mat("a.adaln_global.weight", 9 * A, A);
    a.enc_fc1_w = L.mat("a.act_enc.fc1.weight", A, c.action_dim);
    a.enc_fc1_b = L.get_f32("a.act_enc.fc1.bias", {A});
    a.enc_fc2_w = L.mat("a.act_enc.fc2.weight", A, A);
    a.enc_fc2_b = L.get_f32("a.act_enc.fc2.bias", {A});
    a.dec_w = L.mat("a.act_dec.weight", c.action_dim, A);
    a.dec_b = L.get_f32("a.act_dec.bias", {c.action_dim});
    if (const GGUFValue* g = r.find("thinkproprio.precomputed.t_grid")) {
        for (const GGUFValue& e : g->array) a.t_grid.push_back(static_cast<float>(e.f));
    }
    const int T = static_cast<int>(a.t_grid.size());
    if (T > 0) {
        a.pre_freq_cond = L.get_f32("pre.freq_cond", {A});
        a.pre_cond = L.get_f32("pre.cond", {T, A});
    }
    for (int b = 0; b < c.dit_layers; ++b) {
        const std::string p = "a.blk." + std::to_string(b) + ".";
        DitBlockWeights k;
        k.norm1 = L.get_f32(p + "norm1.weight", {A});
        k.norm2 = L.get_f32(p + "norm2.weight", {A});
        k.norm3 = L.get_f32(p + "norm3.weight", {A});
        k.sa_qkv = L.mat(p + "sa_qkv.weight", 3 * A, A);
        k.sa_out = L.mat(p + "sa_out.weight", A, A);
        k.sa_q_norm = L.get_f32(p + "sa_q_norm.weight", {hd});
        k.sa_k_norm = L.get_f32(p + "sa_k_norm.weight", {hd});
        k.rope_cos = L.get_f32(p + "rope_cos", {c.query_seq_len, hd / 2});
        k.rope_sin = L.get_f32(p + "rope_sin", {c.query_seq_len, hd / 2});
        k.ca_q = L.mat(p + "ca_q.weight", A, A);
        k.ca_k = L.mat(p + "ca_k.weight", A, A);
        k.ca_v = L.mat(p + "ca_v.weight", A, A);
        k.ca_out = L.mat(p + "ca_out.weight", A, A);
        k.ca_q_norm = L.get_f32(p + "ca_q_norm.weight", {hd});
        k.ca_k_norm = L.get_f32(p + "ca_k_norm.weight", {hd});
        k.ffn_gate = L.mat(p + "ffn_gate.weight", H, A);
        k.ffn_up = L.mat(p + "ffn_up.weight", H, A);
        k.ffn_down = L.mat(p + "ffn_down.weight", A, H);
        k.ada_down_w = L.mat(p + "ada_down.weight", R, A);
        k.ada_down_b = L.get_f32(p + "ada_down.bias", {R});
        k.ada_up_w = L.mat(p + "ada_up.weight", 6 * A, R);
        k.ada_up_b = L.get_f32(p + "ada_up.bias", {6 * A});
        if (T > 0) k.pre_mod = L.get_f32("pre.blk." + std::to_string(b) + ".mod", {T, 6 * A});
        a.blocks.push_back(std::move(k));
    }
    if (c.act_window > c.query_seq_len)
        fail(path, ": act_window ", c.act_window, " exceeds the RoPE table length ", c.query_seq_len);
    return m;
}

}  // namespace tp
