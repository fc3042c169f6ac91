#include "converter/name_table.h"

#include <cctype>
#include <sstream>

#include "base/error.h"

namespace tp {

const char* role_name(TensorRole r) {
    switch (r) {
        case TensorRole::Matrix: return "matrix";
        case TensorRole::Embed: return "embedding";
        case TensorRole::Vector: return "vector";
        case TensorRole::Conv: return "conv";
        case TensorRole::Table: return "table";
    }
    return "?";
}

namespace {
constexpr IndexRange N = IndexRange::None, S = IndexRange::Stage, SB = IndexRange::StageBlock,
                     TL = IndexRange::TextLayer, DL = IndexRange::DitLayer;
constexpr TensorRole MAT = TensorRole::Matrix, EMB = TensorRole::Embed, VEC = TensorRole::Vector,
                     CONV = TensorRole::Conv, TAB = TensorRole::Table;
constexpr unsigned OPT = kOptional, TPM = kThinkProprio, TR = kTranspose;

#define VT "vlm.vision_tower."
#define ENC "vlm.language_model.model.encoder."
// The DaViT sub-block rules, for `blk` (sp / ch), `sub` (spatial_block / channel_block), `attn` (window / channel).
#define DAVIT_SUB(blk, sub, attn)                                                                                 \
    {"v.blk.{s}.{j}." blk ".dw1.weight", VT "blocks.{s}.{j}." sub ".conv1.fn.dw.weight", SB, CONV, "Vs,1,3,3", 0}, \
    {"v.blk.{s}.{j}." blk ".dw1.bias", VT "blocks.{s}.{j}." sub ".conv1.fn.dw.bias", SB, VEC, "Vs", 0},            \
    {"v.blk.{s}.{j}." blk ".attn_norm.weight", VT "blocks.{s}.{j}." sub "." attn ".norm.weight", SB, VEC, "Vs", 0}, \
    {"v.blk.{s}.{j}." blk ".attn_norm.bias", VT "blocks.{s}.{j}." sub "." attn ".norm.bias", SB, VEC, "Vs", 0},     \
    {"v.blk.{s}.{j}." blk ".attn_qkv.weight", VT "blocks.{s}.{j}." sub "." attn ".fn.qkv.weight", SB, MAT, "3Vs,Vs", 0}, \
    {"v.blk.{s}.{j}." blk ".attn_qkv.bias", VT "blocks.{s}.{j}." sub "." attn ".fn.qkv.bias", SB, VEC, "3Vs", 0},  \
    {"v.blk.{s}.{j}." blk ".attn_out.weight", VT "blocks.{s}.{j}." sub "." attn ".fn.proj.weight", SB, MAT, "Vs,Vs", 0}, \
    {"v.blk.{s}.{j}." blk ".attn_out.bias", VT "blocks.{s}.{j}." sub "." attn ".fn.proj.bias", SB, VEC, "Vs", 0},  \
    {"v.blk.{s}.{j}." blk ".dw2.weight", VT "blocks.{s}.{j}." sub ".conv2.fn.dw.weight", SB, CONV, "Vs,1,3,3", 0}, \
    {"v.blk.{s}.{j}." blk ".dw2.bias", VT "blocks.{s}.{j}." sub ".conv2.fn.dw.bias", SB, VEC, "Vs", 0},            \
    {"v.blk.{s}.{j}." blk ".ffn_norm.weight", VT "blocks.{s}.{j}." sub ".ffn.norm.weight", SB, VEC, "Vs", 0},      \
    {"v.blk.{s}.{j}." blk ".ffn_norm.bias", VT "blocks.{s}.{j}." sub ".ffn.norm.bias", SB, VEC, "Vs", 0},          \
    {"v.blk.{s}.{j}." blk ".ffn_up.weight", VT "blocks.{s}.{j}." sub ".ffn.fn.net.fc1.weight", SB, MAT, "Ms,Vs", 0}, \
    {"v.blk.{s}.{j}." blk ".ffn_up.bias", VT "blocks.{s}.{j}." sub ".ffn.fn.net.fc1.bias", SB, VEC, "Ms", 0},      \
    {"v.blk.{s}.{j}." blk ".ffn_down.weight", VT "blocks.{s}.{j}." sub ".ffn.fn.net.fc2.weight", SB, MAT, "Vs,Ms", 0}, \
    {"v.blk.{s}.{j}." blk ".ffn_down.bias", VT "blocks.{s}.{j}." sub ".ffn.fn.net.fc2.bias", SB, VEC, "Vs", 0}

}  // namespace

const std::vector<NameRule>& name_rules() {
    static const std::vector<NameRule> rules = {
        // ---- vision tower (DaViT) ----
        {"v.conv.{s}.weight", VT "convs.{s}.proj.weight", S, CONV, "Vs,Vin,K,K", 0},
        {"v.conv.{s}.bias", VT "convs.{s}.proj.bias", S, VEC, "Vs", 0},
        {"v.conv.{s}.norm.weight", VT "convs.{s}.norm.weight", S, VEC, "Vn", 0},
        {"v.conv.{s}.norm.bias", VT "convs.{s}.norm.bias", S, VEC, "Vn", 0},
        DAVIT_SUB("sp", "spatial_block", "window_attn"),
        DAVIT_SUB("ch", "channel_block", "channel_attn"),
        // ---- image projection ----
        {"v.proj.weight", "vlm.image_projection", N, MAT, "Vl,D", TR},
        {"v.proj_norm.weight", "vlm.image_proj_norm.weight", N, VEC, "D", 0},
        {"v.proj_norm.bias", "vlm.image_proj_norm.bias", N, VEC, "D", 0},
        {"v.pos_row", "vlm.image_pos_embed.row_embeddings.weight", N, TAB, "PR,Vl/2", 0},
        {"v.pos_col", "vlm.image_pos_embed.column_embeddings.weight", N, TAB, "PR,Vl/2", 0},
        {"v.temporal", "vlm.visual_temporal_embed.pos_idx_to_embed", N, TAB, "TM,Vl", OPT},
        // ---- text encoder ----
        {"t.tok_embd", "vlm.language_model.model.shared.weight", N, EMB, "R,D", 0},
        {"t.flow_embd", "prompt_embeds", N, TAB, "1,1,D", OPT},
        {"t.pos_embd", ENC "embed_positions.weight", N, TAB, "P,D", 0},
        {"t.embd_norm.weight", ENC "layernorm_embedding.weight", N, VEC, "D", 0},
        {"t.embd_norm.bias", ENC "layernorm_embedding.bias", N, VEC, "D", 0},
        {"t.blk.{b}.attn_q.weight", ENC "layers.{b}.self_attn.q_proj.weight", TL, MAT, "D,D", 0},
        {"t.blk.{b}.attn_q.bias", ENC "layers.{b}.self_attn.q_proj.bias", TL, VEC, "D", 0},
        {"t.blk.{b}.attn_k.weight", ENC "layers.{b}.self_attn.k_proj.weight", TL, MAT, "D,D", 0},
        {"t.blk.{b}.attn_k.bias", ENC "layers.{b}.self_attn.k_proj.bias", TL, VEC, "D", 0},
        {"t.blk.{b}.attn_v.weight", ENC "layers.{b}.self_attn.v_proj.weight", TL, MAT, "D,D", 0},
        {"t.blk.{b}.attn_v.bias", ENC "layers.{b}.self_attn.v_proj.bias", TL, VEC, "D", 0},
        {"t.blk.{b}.attn_out.weight", ENC "layers.{b}.self_attn.out_proj.weight", TL, MAT, "D,D", 0},
        {"t.blk.{b}.attn_out.bias", ENC "layers.{b}.self_attn.out_proj.bias", TL, VEC, "D", 0},
        {"t.blk.{b}.attn_norm.weight", ENC "layers.{b}.self_attn_layer_norm.weight", TL, VEC, "D", 0},
        {"t.blk.{b}.attn_norm.bias", ENC "layers.{b}.self_attn_layer_norm.bias", TL, VEC, "D", 0},
        {"t.blk.{b}.ffn_up.weight", ENC "layers.{b}.fc1.weight", TL, MAT, "F,D", 0},
        {"t.blk.{b}.ffn_up.bias", ENC "layers.{b}.fc1.bias", TL, VEC, "F", 0},
        {"t.blk.{b}.ffn_down.weight", ENC "layers.{b}.fc2.weight", TL, MAT, "D,F", 0},
        {"t.blk.{b}.ffn_down.bias", ENC "layers.{b}.fc2.bias", TL, VEC, "D", 0},
        {"t.blk.{b}.ffn_norm.weight", ENC "layers.{b}.final_layer_norm.weight", TL, VEC, "D", 0},
        {"t.blk.{b}.ffn_norm.bias", ENC "layers.{b}.final_layer_norm.bias", TL, VEC, "D", 0},
        // ---- ThinkProprio selector (spec 9.9) ----
        {"s.visual_norm.weight", "selector.visual_norm.weight", N, VEC, "D", TPM | OPT},
        {"s.lang.guide_norm.weight", "selector.lang.guide_norm.weight", N, VEC, "D", TPM | OPT},
        {"s.lang.query_norm.weight", "selector.lang.query_norm.weight", N, VEC, "D", TPM | OPT},
        {"s.prop.guide_norm.weight", "selector.prop.guide_norm.weight", N, VEC, "D", TPM | OPT},
        {"s.prop.query_norm.weight", "selector.prop.query_norm.weight", N, VEC, "D", TPM | OPT},
        {"s.ctx_proj.weight", "selector.ctx_proj.weight", N, MAT, "D,D", TPM},
        {"s.ctx_proj.bias", "selector.ctx_proj.bias", N, VEC, "D", TPM | OPT},
        // ---- action head (FLOWER flow transformer) ----
        {"a.cond_norm.weight", "cond_norm.weight", N, VEC, "D", 0},
        {"a.cond_proj.weight", "cond_linear.weight", N, MAT, "E,D", 0},
        {"a.t_embd.fc1.weight", "t_embedder.mlp.0.weight", N, MAT, "E,FE", 0},
        {"a.t_embd.fc1.bias", "t_embedder.mlp.0.bias", N, VEC, "E", 0},
        {"a.t_embd.fc2.weight", "t_embedder.mlp.2.weight", N, MAT, "E,E", 0},
        {"a.t_embd.fc2.bias", "t_embedder.mlp.2.bias", N, VEC, "E", 0},
        {"a.f_embd.fc1.weight", "frequency_embedder.mlp.0.weight", N, MAT, "E,FE", 0},
        {"a.f_embd.fc1.bias", "frequency_embedder.mlp.0.bias", N, VEC, "E", 0},
        {"a.f_embd.fc2.weight", "frequency_embedder.mlp.2.weight", N, MAT, "E,E", 0},
        {"a.f_embd.fc2.bias", "frequency_embedder.mlp.2.bias", N, VEC, "E", 0},
        {"a.adaln_global.weight", "adaln.{a}.modCX.1.weight", N, MAT, "9E,E", 0},
        {"a.act_enc.fc1.weight", "action_encoders.{a}.fc1.weight", N, MAT, "E,A", 0},
        {"a.act_enc.fc1.bias", "action_encoders.{a}.fc1.bias", N, VEC, "E", 0},
        {"a.act_enc.fc2.weight", "action_encoders.{a}.fc2.weight", N, MAT, "E,E", 0},
        {"a.act_enc.fc2.bias", "action_encoders.{a}.fc2.bias", N, VEC, "E", 0},
        {"a.act_dec.weight", "action_decoders.{a}.weight", N, MAT, "A,E", 0},
        {"a.act_dec.bias", "action_decoders.{a}.bias", N, VEC, "A", 0},
        {"a.blk.{b}.norm1.weight", "dit.{b}.norm1.weight", DL, VEC, "E", 0},
        {"a.blk.{b}.norm2.weight", "dit.{b}.norm2.weight", DL, VEC, "E", 0},
        {"a.blk.{b}.norm3.weight", "dit.{b}.norm3.weight", DL, VEC, "E", 0},
        {"a.blk.{b}.sa_qkv.weight", "dit.{b}.self_attn.qkv.weight", DL, MAT, "3E,E", 0},
        {"a.blk.{b}.sa_out.weight", "dit.{b}.self_attn.proj.weight", DL, MAT, "E,E", 0},
        {"a.blk.{b}.sa_q_norm.weight", "dit.{b}.self_attn.q_norm.weight", DL, VEC, "hd", 0},
        {"a.blk.{b}.sa_k_norm.weight", "dit.{b}.self_attn.k_norm.weight", DL, VEC, "hd", 0},
        {"a.blk.{b}.rope_cos", "dit.{b}.self_attn.cos", DL, TAB, "Q,hd/2", OPT},
        {"a.blk.{b}.rope_sin", "dit.{b}.self_attn.sin", DL, TAB, "Q,hd/2", OPT},
        {"a.blk.{b}.ca_q.weight", "dit.{b}.cross_attn.q_proj.weight", DL, MAT, "E,E", 0},
        {"a.blk.{b}.ca_k.weight", "dit.{b}.cross_attn.k_proj.weight", DL, MAT, "E,E", 0},
        {"a.blk.{b}.ca_v.weight", "dit.{b}.cross_attn.v_proj.weight", DL, MAT, "E,E", 0},
        {"a.blk.{b}.ca_out.weight", "dit.{b}.cross_attn.proj.weight", DL, MAT, "E,E", 0},
        {"a.blk.{b}.ca_q_norm.weight", "dit.{b}.cross_attn.q_norm.weight", DL, VEC, "hd", 0},
        {"a.blk.{b}.ca_k_norm.weight", "dit.{b}.cross_attn.k_norm.weight", DL, VEC, "hd", 0},
        {"a.blk.{b}.ffn_gate.weight", "dit.{b}.mlp.fc1.weight", DL, MAT, "H,E", 0},
        {"a.blk.{b}.ffn_up.weight", "dit.{b}.mlp.fc2.weight", DL, MAT, "H,E", 0},
        {"a.blk.{b}.ffn_down.weight", "dit.{b}.mlp.proj.weight", DL, MAT, "E,H", 0},
        {"a.blk.{b}.ada_down.weight", "dit.{b}.adaLN_modulation.1.weight", DL, MAT, "L,E", 0},
        {"a.blk.{b}.ada_down.bias", "dit.{b}.adaLN_modulation.1.bias", DL, VEC, "L", 0},
        {"a.blk.{b}.ada_up.weight", "dit.{b}.adaLN_modulation.2.weight", DL, MAT, "6E,L", 0},
        {"a.blk.{b}.ada_up.bias", "dit.{b}.adaLN_modulation.2.bias", DL, VEC, "6E", 0},
    };
    return rules;
}

const std::vector<Respelling>& historical_spellings() {
    static const std::vector<Respelling> r = {
        {"agent.", "", true},
        {"vlm.language_encoder.", "vlm.language_model.model.encoder.", true},
        {".mlp.c_fc1.", ".mlp.fc1.", false},
        {".mlp.c_fc2.", ".mlp.fc2.", false},
        {".mlp.c_proj.", ".mlp.proj.", false},
    };
    return r;
}

const std::vector<AliasRule>& alias_rules() {
    static const std::vector<AliasRule> r = {
        {ENC "embed_tokens.weight", "vlm.language_model.model.shared.weight", "embed_tokens alias"},
    };
    return r;
}

const std::vector<DropRule>& drop_rules() {
    static const std::vector<DropRule> r = {
        {"vlm.language_model.model.decoder.*", "decoder"},
        {"vlm.language_model.lm_head.*", "lm_head"},
        {"vlm.language_model.final_logits_bias", "final_logits_bias"},
        {"action_space_embedder.*", "action_space_embedder"},
        {"adaln.{w}.*", "unused action spaces"},
        {"action_encoders.{w}.*", "unused action spaces"},
        {"action_decoders.{w}.*", "unused action spaces"},
    };
    return r;
}

#undef DAVIT_SUB
#undef VT
#undef ENC

std::string canonical_source_name(const std::string& key) {
    std::string k = key;
    for (const Respelling& r : historical_spellings()) {
        const std::string from = r.from, to = r.to;
        if (r.prefix_only) {
            if (k.compare(0, from.size(), from) == 0) k = to + k.substr(from.size());
        } else {
            size_t pos = 0;
            while ((pos = k.find(from, pos)) != std::string::npos) {
                k.replace(pos, from.size(), to);
                pos += to.size();
            }
        }
    }
    return k;
}

bool match_name_pattern(const std::string& pattern, const std::string& name, const std::string& action,
                        std::map<char, int>* idx) {
    size_t p = 0, n = 0;
    while (p < pattern.size()) {
        if (pattern[p] == '*') return p + 1 == pattern.size();  // '*' only at the end: matches any rest
        if (pattern[p] == '{' && p + 2 < pattern.size() && pattern[p + 2] == '}') {
            char c = pattern[p + 1];
            p += 3;
            if (c == 'a') {
                if (name.compare(n, action.size(), action) != 0) return false;
                n += action.size();
            } else if (c == 'w') {
                size_t start = n;
                while (n < name.size() && name[n] != '.') ++n;
                if (n == start) return false;
            } else {
                size_t start = n;
                while (n < name.size() && std::isdigit(static_cast<unsigned char>(name[n]))) ++n;
                if (n == start || n - start > 6) return false;
                if (name[start] == '0' && n - start > 1) return false;  // no leading zeros
                if (idx) (*idx)[c] = std::stoi(name.substr(start, n - start));
            }
            continue;
        }
        if (n >= name.size() || name[n] != pattern[p]) return false;
        ++p;
        ++n;
    }
    return n == name.size();
}

namespace {

std::string subst(const std::string& pat, int s, int j, int b, const std::string& action) {
    std::string out;
    for (size_t i = 0; i < pat.size(); ++i) {
        if (pat[i] == '{' && i + 2 < pat.size() && pat[i + 2] == '}') {
            char c = pat[i + 1];
            if (c == 's') out += std::to_string(s);
            else if (c == 'j') out += std::to_string(j);
            else if (c == 'b') out += std::to_string(b);
            else if (c == 'a') out += action;
            else fail("name table: unknown placeholder {", c, "} in ", pat);
            i += 2;
        } else {
            out += pat[i];
        }
    }
    return out;
}

// Evaluates one symbolic dimension; `from` receives the config key it comes from.
int64_t eval_dim(const std::string& sym, const ModelConfig& c, int s, std::string* from) {
    auto sidx = [&](const char* key) { return std::string(key) + "[" + std::to_string(s) + "]"; };
    auto need_stage = [&]() {
        if (s < 0 || s >= c.n_stages()) fail("name table: symbol ", sym, " used outside a stage rule");
    };
    if (!sym.empty() && std::isdigit(static_cast<unsigned char>(sym[0])) &&
        sym.find_first_not_of("0123456789") == std::string::npos) {
        *from = "";
        return std::stoll(sym);
    }
    if (sym == "Vs") { need_stage(); *from = sidx("davit_dims"); return c.davit_dims[s]; }
    if (sym == "3Vs") { need_stage(); *from = "3*" + sidx("davit_dims"); return 3LL * c.davit_dims[s]; }
    if (sym == "Vin") {
        need_stage();
        if (s == 0) { *from = "3 image channels"; return 3; }
        *from = "davit_dims[" + std::to_string(s - 1) + "]";
        return c.davit_dims[s - 1];
    }
    if (sym == "Vn") {
        need_stage();
        if (c.patch_prenorm[s]) {
            if (s == 0) { *from = sidx("patch_prenorm") + "=true: 3 image channels"; return 3; }
            *from = sidx("patch_prenorm") + "=true: davit_dims[" + std::to_string(s - 1) + "]";
            return c.davit_dims[s - 1];
        }
        *from = sidx("patch_prenorm") + "=false: " + sidx("davit_dims");
        return c.davit_dims[s];
    }
    if (sym == "K") { need_stage(); *from = sidx("patch_size"); return c.patch_size[s]; }
    if (sym == "Ms") {
        need_stage();
        *from = "mlp_ratio*" + sidx("davit_dims");
        return static_cast<int64_t>(c.mlp_ratio * c.davit_dims[s]);
    }
    if (sym == "Vl") { *from = "davit_dims[last]"; return c.vision_dim(); }
    if (sym == "Vl/2") { *from = "davit_dims[last]/2"; return c.vision_dim() / 2; }
    if (sym == "D") { *from = "text_d"; return c.text_d; }
    if (sym == "F") { *from = "text_ffn"; return c.text_ffn; }
    if (sym == "R") { *from = "vocab_rows"; return c.vocab_rows; }
    if (sym == "P") { *from = "max_positions+pos_offset"; return int64_t(c.max_positions) + c.pos_offset; }
    if (sym == "PR") { *from = "pos_embed_rows"; return c.pos_embed_rows; }
    if (sym == "TM") { *from = "temporal_max"; return c.temporal_max; }
    if (sym == "E") { *from = "dit_dim"; return c.dit_dim; }
    if (sym == "3E") { *from = "3*dit_dim"; return 3LL * c.dit_dim; }
    if (sym == "6E") { *from = "6*dit_dim"; return 6LL * c.dit_dim; }
    if (sym == "9E") { *from = "9*dit_dim"; return 9LL * c.dit_dim; }
    if (sym == "L") { *from = "lora_dim"; return c.lora_dim; }
    if (sym == "H") { *from = "dit_mlp_hidden"; return c.dit_mlp_hidden; }
    if (sym == "hd") { *from = "dit_head_dim"; return c.dit_head_dim; }
    if (sym == "hd/2") { *from = "dit_head_dim/2"; return c.dit_head_dim / 2; }
    if (sym == "Q") { *from = "query_seq_len"; return c.query_seq_len; }
    if (sym == "FE") { *from = "freq_emb_size"; return c.freq_emb_size; }
    if (sym == "A") { *from = "action_dim"; return c.action_dim; }
    fail("name table: unknown shape symbol '", sym, "'");
}

void add_expanded(const NameRule& r, const ModelConfig& c, int s, int j, int b, std::vector<ExpectedTensor>* out) {
    ExpectedTensor e;
    e.gguf = subst(r.gguf, s, j, b, c.action_type);
    e.source = subst(r.source, s, j, b, c.action_type);
    e.rule = &r;
    e.s = s;
    e.j = j;
    e.b = b;
    e.required = !(r.flags & kOptional);
    std::stringstream ss(r.shape);
    std::string sym;
    while (std::getline(ss, sym, ',')) {
        std::string from;
        e.shape.push_back(eval_dim(sym, c, s, &from));
        e.dim_from.push_back(from);
    }
    if (e.gguf.size() > 63) fail("name table: GGUF name ", e.gguf, " is longer than 63 bytes");
    out->push_back(std::move(e));
}

}  // namespace

std::vector<ExpectedTensor> expected_tensors(const ModelConfig& c) {
    std::vector<ExpectedTensor> out;
    // Stage rules and block rules are interleaved per stage (conv, then its blocks), in table order within each.
    const auto& rules = name_rules();
    bool vision_done = false, text_done = false, dit_done = false;
    for (size_t i = 0; i < rules.size(); ++i) {
        const NameRule& r = rules[i];
        if (r.range == IndexRange::Stage || r.range == IndexRange::StageBlock) {
            if (vision_done) continue;
            vision_done = true;
            for (int s = 0; s < c.n_stages(); ++s) {
                for (const NameRule& q : rules)
                    if (q.range == IndexRange::Stage) add_expanded(q, c, s, -1, -1, &out);
                for (int j = 0; j < c.davit_depths[s]; ++j)
                    for (const NameRule& q : rules)
                        if (q.range == IndexRange::StageBlock) add_expanded(q, c, s, j, -1, &out);
            }
        } else if (r.range == IndexRange::TextLayer) {
            if (text_done) continue;
            text_done = true;
            for (int b = 0; b < c.text_layers; ++b)
                for (const NameRule& q : rules)
                    if (q.range == IndexRange::TextLayer) add_expanded(q, c, -1, -1, b, &out);
        } else if (r.range == IndexRange::DitLayer) {
            if (dit_done) continue;
            dit_done = true;
            for (int b = 0; b < c.dit_layers; ++b)
                for (const NameRule& q : rules)
                    if (q.range == IndexRange::DitLayer) add_expanded(q, c, -1, -1, b, &out);
        } else if (!((r.flags & kThinkProprio) && c.flower_mode)) {
            add_expanded(r, c, -1, -1, -1, &out);
        }
    }
    return out;
}

NameTable::NameTable(const ModelConfig& cfg) : cfg_(cfg), expected_(expected_tensors(cfg)) {
    for (size_t i = 0; i < expected_.size(); ++i) by_source_[expected_[i].source] = static_cast<int>(i);
}

NameMatch NameTable::classify(const std::string& key) const {
    NameMatch m;
    if (auto it = by_source_.find(key); it != by_source_.end()) {
        m.kind = NameMatch::Mapped;
        m.expected_index = it->second;
        return m;
    }
    for (const AliasRule& a : alias_rules()) {
        if (key == a.alias) {
            if (auto it = by_source_.find(a.canonical); it != by_source_.end()) {
                m.kind = NameMatch::Alias;
                m.expected_index = it->second;
                m.group = a.group;
                return m;
            }
        }
    }
    // A key of a known rule whose index lies outside the configured range: the config disagrees with the file.
    for (const NameRule& r : name_rules()) {
        std::map<char, int> idx;
        if (!match_name_pattern(r.source, key, cfg_.action_type, &idx)) continue;
        std::ostringstream os;
        switch (r.range) {
            case IndexRange::Stage:
            case IndexRange::StageBlock: {
                int s = idx['s'];
                if (s >= cfg_.n_stages()) {
                    os << "stage index " << s << " but davit_dims lists " << cfg_.n_stages() << " stages";
                } else if (r.range == IndexRange::StageBlock) {
                    os << "block index " << idx['j'] << " in stage " << s << " but davit_depths[" << s
                       << "] = " << cfg_.davit_depths[s];
                }
                break;
            }
            case IndexRange::TextLayer:
                os << "layer index " << idx['b'] << " but text_layers = " << cfg_.text_layers;
                break;
            case IndexRange::DitLayer:
                os << "block index " << idx['b'] << " but dit_layers = " << cfg_.dit_layers;
                break;
            case IndexRange::None:
                if (r.flags & kThinkProprio) os << "a ThinkProprio selector tensor but the config has flower_mode = true";
                break;
        }
        if (os.str().empty()) continue;
        m.kind = NameMatch::OutOfRange;
        m.detail = os.str();
        return m;
    }
    for (const DropRule& d : drop_rules()) {
        if (match_name_pattern(d.pattern, key, cfg_.action_type, nullptr)) {
            m.kind = NameMatch::Dropped;
            m.group = d.group;
            return m;
        }
    }
    m.kind = NameMatch::Unknown;
    return m;
}

std::string NameTable::gguf_name(const std::string& key) const {
    NameMatch m = classify(key);
    if (m.kind == NameMatch::Mapped || m.kind == NameMatch::Alias) return expected_[m.expected_index].gguf;
    return "";
}

}  // namespace tp
