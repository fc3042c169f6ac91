#include "runtime/tensor_table.h"

#include <cctype>
#include <cmath>
#include <map>
#include <sstream>

#include "base/error.h"
#include "kernels/kernels.h"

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

bool role_allows_type(TensorRole r, GGMLType t) {
    if (r == TensorRole::Matrix || r == TensorRole::Embed) {
        const GGMLTypeInfo* info = ggml_type_info(static_cast<uint32_t>(t));
        return info && info->implemented;
    }
    return t == GGMLType::F32;
}

bool used_through_linear(const TensorRule& rule) {
    return rule.role == TensorRole::Matrix || std::string(rule.name) == "v.conv.{s}.weight";
}

const char* absent_text(Absent a) {
    switch (a) {
        case Absent::NotAllowed: return "required";
        case Absent::Ones: return "weight 1 (the stage skips the multiply)";
        case Absent::Zeros: return "bias 0 (nothing is added)";
        case Absent::FlowTokenRow: return "row thinkproprio.flow_token_id of t.tok_embd";
        case Absent::CosineTemporal:
            return "made by the loader: Florence's cosine table, even channel 2i sin(p * 1e4^(-2i/C)), odd cos";
        case Absent::RopeCos: return "made by the loader: cos(p * rope_theta^(-2i/hd))";
        case Absent::RopeSin: return "made by the loader: sin(p * rope_theta^(-2i/hd))";
        case Absent::ComputedAtRunTime: return "computed at run time by the stage that uses it";
    }
    return "?";
}

bool loader_makes_table(Absent a) {
    return a == Absent::CosineTemporal || a == Absent::RopeCos || a == Absent::RopeSin;
}

namespace {
constexpr IndexRange N = IndexRange::None, S = IndexRange::Stage, SB = IndexRange::StageBlock,
                     TL = IndexRange::TextLayer, DL = IndexRange::DitLayer;
constexpr TensorRole MAT = TensorRole::Matrix, EMB = TensorRole::Embed, VEC = TensorRole::Vector,
                     CONV = TensorRole::Conv, TAB = TensorRole::Table;
constexpr unsigned OPT = kOptional, TPM = kThinkProprio, PRE = kPrecomputed, TG = kTimeGrid, ERW = kEmbdRows;
constexpr Absent REQ = Absent::NotAllowed;

// The DaViT sub-block rules, for `blk` (sp = spatial block, ch = channel block).
#define DAVIT_SUB(blk)                                                               \
    {"v.blk.{s}.{j}." blk ".dw1.weight", SB, CONV, "Vs,1,3,3", 0, REQ},             \
    {"v.blk.{s}.{j}." blk ".dw1.bias", SB, VEC, "Vs", 0, REQ},                       \
    {"v.blk.{s}.{j}." blk ".attn_norm.weight", SB, VEC, "Vs", 0, REQ},               \
    {"v.blk.{s}.{j}." blk ".attn_norm.bias", SB, VEC, "Vs", 0, REQ},                 \
    {"v.blk.{s}.{j}." blk ".attn_qkv.weight", SB, MAT, "3Vs,Vs", 0, REQ},            \
    {"v.blk.{s}.{j}." blk ".attn_qkv.bias", SB, VEC, "3Vs", 0, REQ},                 \
    {"v.blk.{s}.{j}." blk ".attn_out.weight", SB, MAT, "Vs,Vs", 0, REQ},             \
    {"v.blk.{s}.{j}." blk ".attn_out.bias", SB, VEC, "Vs", 0, REQ},                  \
    {"v.blk.{s}.{j}." blk ".dw2.weight", SB, CONV, "Vs,1,3,3", 0, REQ},             \
    {"v.blk.{s}.{j}." blk ".dw2.bias", SB, VEC, "Vs", 0, REQ},                       \
    {"v.blk.{s}.{j}." blk ".ffn_norm.weight", SB, VEC, "Vs", 0, REQ},                \
    {"v.blk.{s}.{j}." blk ".ffn_norm.bias", SB, VEC, "Vs", 0, REQ},                  \
    {"v.blk.{s}.{j}." blk ".ffn_up.weight", SB, MAT, "Ms,Vs", 0, REQ},               \
    {"v.blk.{s}.{j}." blk ".ffn_up.bias", SB, VEC, "Ms", 0, REQ},                    \
    {"v.blk.{s}.{j}." blk ".ffn_down.weight", SB, MAT, "Vs,Ms", 0, REQ},             \
    {"v.blk.{s}.{j}." blk ".ffn_down.bias", SB, VEC, "Vs", 0, REQ}

}  // namespace

const std::vector<TensorRule>& tensor_rules() {
    static const std::vector<TensorRule> rules = {
        // ---- vision tower (DaViT) ----
        {"v.conv.{s}.weight", S, CONV, "Vs,Vin,K,K", 0, REQ},
        {"v.conv.{s}.bias", S, VEC, "Vs", 0, REQ},
        {"v.conv.{s}.norm.weight", S, VEC, "Vn", 0, REQ},
        {"v.conv.{s}.norm.bias", S, VEC, "Vn", 0, REQ},
        DAVIT_SUB("sp"),
        DAVIT_SUB("ch"),
        // ---- image projection ----
        {"v.proj.weight", N, MAT, "D,Vl", 0, REQ},
        {"v.proj_norm.weight", N, VEC, "D", 0, REQ},
        {"v.proj_norm.bias", N, VEC, "D", 0, REQ},
        {"v.pos_row", N, TAB, "PR,Vl/2", 0, REQ},
        {"v.pos_col", N, TAB, "PR,Vl/2", 0, REQ},
        {"v.temporal", N, TAB, "TM,Vl", OPT, Absent::CosineTemporal},
        // ---- text encoder ----
        {"t.tok_embd", N, EMB, "R,D", 0, REQ},
        {"t.flow_embd", N, TAB, "1,1,D", OPT, Absent::FlowTokenRow},
        {"t.pos_embd", N, TAB, "P,D", 0, REQ},
        {"t.embd_norm.weight", N, VEC, "D", 0, REQ},
        {"t.embd_norm.bias", N, VEC, "D", 0, REQ},
        {"t.blk.{b}.attn_q.weight", TL, MAT, "D,D", 0, REQ},
        {"t.blk.{b}.attn_q.bias", TL, VEC, "D", 0, REQ},
        {"t.blk.{b}.attn_k.weight", TL, MAT, "D,D", 0, REQ},
        {"t.blk.{b}.attn_k.bias", TL, VEC, "D", 0, REQ},
        {"t.blk.{b}.attn_v.weight", TL, MAT, "D,D", 0, REQ},
        {"t.blk.{b}.attn_v.bias", TL, VEC, "D", 0, REQ},
        {"t.blk.{b}.attn_out.weight", TL, MAT, "D,D", 0, REQ},
        {"t.blk.{b}.attn_out.bias", TL, VEC, "D", 0, REQ},
        {"t.blk.{b}.attn_norm.weight", TL, VEC, "D", 0, REQ},
        {"t.blk.{b}.attn_norm.bias", TL, VEC, "D", 0, REQ},
        {"t.blk.{b}.ffn_up.weight", TL, MAT, "F,D", 0, REQ},
        {"t.blk.{b}.ffn_up.bias", TL, VEC, "F", 0, REQ},
        {"t.blk.{b}.ffn_down.weight", TL, MAT, "D,F", 0, REQ},
        {"t.blk.{b}.ffn_down.bias", TL, VEC, "D", 0, REQ},
        {"t.blk.{b}.ffn_norm.weight", TL, VEC, "D", 0, REQ},
        {"t.blk.{b}.ffn_norm.bias", TL, VEC, "D", 0, REQ},
        // ---- ThinkProprio selector (spec 9.9) ----
        {"s.visual_norm.weight", N, VEC, "D", TPM | OPT, Absent::Ones},
        {"s.lang.guide_norm.weight", N, VEC, "D", TPM | OPT, Absent::Ones},
        {"s.lang.query_norm.weight", N, VEC, "D", TPM | OPT, Absent::Ones},
        {"s.prop.guide_norm.weight", N, VEC, "D", TPM | OPT, Absent::Ones},
        {"s.prop.query_norm.weight", N, VEC, "D", TPM | OPT, Absent::Ones},
        {"s.ctx_proj.weight", N, MAT, "D,D", TPM, REQ},
        {"s.ctx_proj.bias", N, VEC, "D", TPM | OPT, Absent::Zeros},
        // ---- action head (FLOWER flow transformer) ----
        {"a.cond_norm.weight", N, VEC, "D", 0, REQ},
        {"a.cond_proj.weight", N, MAT, "E,D", 0, REQ},
        {"a.t_embd.fc1.weight", N, MAT, "E,FE", 0, REQ},
        {"a.t_embd.fc1.bias", N, VEC, "E", 0, REQ},
        {"a.t_embd.fc2.weight", N, MAT, "E,E", 0, REQ},
        {"a.t_embd.fc2.bias", N, VEC, "E", 0, REQ},
        {"a.f_embd.fc1.weight", N, MAT, "E,FE", 0, REQ},
        {"a.f_embd.fc1.bias", N, VEC, "E", 0, REQ},
        {"a.f_embd.fc2.weight", N, MAT, "E,E", 0, REQ},
        {"a.f_embd.fc2.bias", N, VEC, "E", 0, REQ},
        {"a.adaln_global.weight", N, MAT, "9E,E", 0, REQ},
        {"a.act_enc.fc1.weight", N, MAT, "E,A", 0, REQ},
        {"a.act_enc.fc1.bias", N, VEC, "E", 0, REQ},
        {"a.act_enc.fc2.weight", N, MAT, "E,E", 0, REQ},
        {"a.act_enc.fc2.bias", N, VEC, "E", 0, REQ},
        {"a.act_dec.weight", N, MAT, "A,E", 0, REQ},
        {"a.act_dec.bias", N, VEC, "A", 0, REQ},
        {"a.blk.{b}.norm1.weight", DL, VEC, "E", 0, REQ},
        {"a.blk.{b}.norm2.weight", DL, VEC, "E", 0, REQ},
        {"a.blk.{b}.norm3.weight", DL, VEC, "E", 0, REQ},
        {"a.blk.{b}.sa_qkv.weight", DL, MAT, "3E,E", 0, REQ},
        {"a.blk.{b}.sa_out.weight", DL, MAT, "E,E", 0, REQ},
        {"a.blk.{b}.sa_q_norm.weight", DL, VEC, "hd", 0, REQ},
        {"a.blk.{b}.sa_k_norm.weight", DL, VEC, "hd", 0, REQ},
        {"a.blk.{b}.rope_cos", DL, TAB, "Q,hd/2", OPT, Absent::RopeCos},
        {"a.blk.{b}.rope_sin", DL, TAB, "Q,hd/2", OPT, Absent::RopeSin},
        {"a.blk.{b}.ca_q.weight", DL, MAT, "E,E", 0, REQ},
        {"a.blk.{b}.ca_k.weight", DL, MAT, "E,E", 0, REQ},
        {"a.blk.{b}.ca_v.weight", DL, MAT, "E,E", 0, REQ},
        {"a.blk.{b}.ca_out.weight", DL, MAT, "E,E", 0, REQ},
        {"a.blk.{b}.ca_q_norm.weight", DL, VEC, "hd", 0, REQ},
        {"a.blk.{b}.ca_k_norm.weight", DL, VEC, "hd", 0, REQ},
        {"a.blk.{b}.ffn_gate.weight", DL, MAT, "H,E", 0, REQ},
        {"a.blk.{b}.ffn_up.weight", DL, MAT, "H,E", 0, REQ},
        {"a.blk.{b}.ffn_down.weight", DL, MAT, "E,H", 0, REQ},
        {"a.blk.{b}.ada_down.weight", DL, MAT, "L,E", 0, REQ},
        {"a.blk.{b}.ada_down.bias", DL, VEC, "L", 0, REQ},
        {"a.blk.{b}.ada_up.weight", DL, MAT, "6E,L", 0, REQ},
        {"a.blk.{b}.ada_up.bias", DL, VEC, "6E", 0, REQ},
        // ---- precomputed by the converter (docs/gguf-layout.md "Precomputed tables") ----
        {"pre.freq_cond", N, TAB, "E", PRE | TG, REQ},
        {"pre.cond", N, TAB, "T,E", PRE | TG, REQ},
        {"pre.blk.{b}.mod", DL, TAB, "T,6E", PRE | TG, REQ},
        {"pre.prop_guide", N, TAB, "NB,D", TPM | PRE | OPT, Absent::ComputedAtRunTime},
        // f32 rows of the word embedding for the ids in thinkproprio.precomputed.embd_row_ids (the prompt template's,
        // the most frequent ones, the proprio bins', <Flow>): the runtime reads those ids from here, every other id
        // from t.tok_embd (docs/gguf-layout.md, "Exact embedding rows")
        {"pre.tok_embd_rows", N, TAB, "ER,D", PRE | ERW, REQ},
    };
    return rules;
}

#undef DAVIT_SUB

const TensorRule& tensor_rule(const std::string& pattern) {
    static const std::map<std::string, const TensorRule*> by_name = [] {
        std::map<std::string, const TensorRule*> m;
        for (const TensorRule& r : tensor_rules()) m[r.name] = &r;
        return m;
    }();
    auto it = by_name.find(pattern);
    if (it == by_name.end()) fail("tensor table: no rule named '", pattern, "' (runtime/tensor_table.cpp)");
    return *it->second;
}

bool uses_residual_activations(const ModelConfig& c, const std::string& name, GGMLType type) {
    if (type != GGMLType::Q8_0 && type != GGMLType::Q4_0) return false;
    const std::string last_stage = "v.blk." + std::to_string(c.n_stages() - 1) + ".";
    return name == "v.proj.weight" || name.rfind(last_stage, 0) == 0;
}

std::string kernel_layout(const ModelConfig& c, const std::string& name, GGMLType type) {
    std::string s = PackedWeights::layout_name(type);
    if (uses_residual_activations(c, name, type)) s += ", int8 x2 activations";
    return s;
}

std::string tensor_name(const std::string& pattern, int s, int j, int b) {
    std::string out;
    for (size_t i = 0; i < pattern.size(); ++i) {
        if (pattern[i] == '{' && i + 2 < pattern.size() && pattern[i + 2] == '}') {
            const char c = pattern[i + 1];
            const int v = c == 's' ? s : c == 'j' ? j : c == 'b' ? b : -2;
            if (v == -2) fail("tensor table: unknown placeholder {", c, "} in ", pattern);
            if (v < 0) fail("tensor table: ", pattern, " needs a value for {", c, "}");
            out += std::to_string(v);
            i += 2;
        } else {
            out += pattern[i];
        }
    }
    return out;
}

namespace {

// Evaluates one symbolic dimension; `from` receives the config key it comes from.
int64_t eval_dim(const std::string& sym, const ModelConfig& c, int s, int n_time_grid, int n_embd_rows,
                 std::string* from) {
    auto sidx = [&](const char* key) { return std::string(key) + "[" + std::to_string(s) + "]"; };
    auto need_stage = [&]() {
        if (s < 0 || s >= c.n_stages()) fail("tensor table: symbol ", sym, " used outside a stage rule");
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
    if (sym == "NB") { *from = "n_bins"; return c.n_bins; }
    if (sym == "T") { *from = "the length of thinkproprio.precomputed.t_grid"; return n_time_grid; }
    if (sym == "ER") { *from = "the length of thinkproprio.precomputed.embd_row_ids"; return n_embd_rows; }
    fail("tensor table: unknown shape symbol '", sym, "'");
}

void add_expanded(const TensorRule& r, const ModelConfig& c, int n_time_grid, int n_embd_rows, int s, int j, int b,
                  std::vector<ModelTensor>* out) {
    if ((r.flags & kThinkProprio) && c.flower_mode) return;
    if ((r.flags & kTimeGrid) && n_time_grid <= 0) return;
    if ((r.flags & kEmbdRows) && n_embd_rows <= 0) return;
    ModelTensor t;
    t.name = tensor_name(r.name, s, j, b);
    t.rule = &r;
    t.s = s;
    t.j = j;
    t.b = b;
    t.required = !(r.flags & kOptional);
    std::stringstream ss(r.shape);
    std::string sym;
    while (std::getline(ss, sym, ',')) {
        std::string from;
        t.shape.push_back(eval_dim(sym, c, s, n_time_grid, n_embd_rows, &from));
        t.dim_from.push_back(from);
    }
    if (t.name.size() > 63) fail("tensor table: GGUF name ", t.name, " is longer than 63 bytes");
    out->push_back(std::move(t));
}

}  // namespace

std::vector<ModelTensor> model_tensors(const ModelConfig& c, int n_time_grid, int n_embd_rows) {
    std::vector<ModelTensor> out;
    const auto& rules = tensor_rules();
    bool vision_done = false, text_done = false, dit_done = false;
    for (const TensorRule& r : rules) {
        if (r.range == IndexRange::Stage || r.range == IndexRange::StageBlock) {
            if (vision_done) continue;
            vision_done = true;
            for (int s = 0; s < c.n_stages(); ++s) {
                for (const TensorRule& q : rules)
                    if (q.range == IndexRange::Stage) add_expanded(q, c, n_time_grid, n_embd_rows, s, -1, -1, &out);
                for (int j = 0; j < c.davit_depths[s]; ++j)
                    for (const TensorRule& q : rules)
                        if (q.range == IndexRange::StageBlock) add_expanded(q, c, n_time_grid, n_embd_rows, s, j, -1, &out);
            }
        } else if (r.range == IndexRange::TextLayer) {
            if (text_done) continue;
            text_done = true;
            for (int b = 0; b < c.text_layers; ++b)
                for (const TensorRule& q : rules)
                    if (q.range == IndexRange::TextLayer) add_expanded(q, c, n_time_grid, n_embd_rows, -1, -1, b, &out);
        } else if (r.range == IndexRange::DitLayer) {
            if (dit_done) continue;
            dit_done = true;
            for (int b = 0; b < c.dit_layers; ++b)
                for (const TensorRule& q : rules)
                    if (q.range == IndexRange::DitLayer) add_expanded(q, c, n_time_grid, n_embd_rows, -1, -1, b, &out);
        } else {
            add_expanded(r, c, n_time_grid, n_embd_rows, -1, -1, -1, &out);
        }
    }
    return out;
}

std::string shape_mismatch(const ModelTensor& t, const std::vector<int64_t>& got) {
    if (got.size() != t.shape.size())
        return std::to_string(got.size()) + " dims instead of " + std::to_string(t.shape.size());
    for (size_t d = 0; d < t.shape.size(); ++d)
        if (got[d] != t.shape[d])
            return "dim " + std::to_string(d) + " is " + std::to_string(got[d]) + " but " +
                   (t.dim_from[d].empty() ? std::string("the layout") : "config " + t.dim_from[d]) + " gives " +
                   std::to_string(t.shape[d]);
    return "";
}

std::vector<float> absent_table_values(Absent a, const ModelConfig& c, const std::vector<int64_t>& shape) {
    if (shape.size() != 2) fail("tensor table: a default table needs 2 dims, got ", shape_string(shape));
    const int64_t rows = shape[0], cols = shape[1];
    std::vector<float> v(static_cast<size_t>(rows * cols));
    switch (a) {
        case Absent::RopeCos:
        case Absent::RopeSin: {
            // FLOWER's buffers: inv_i = 1 / theta^(float(2i) / float(hd)), angle = float(p) * inv_i, cosf / sinf.
            const float hd = static_cast<float>(c.dit_head_dim), theta = static_cast<float>(c.rope_theta);
            for (int64_t i = 0; i < cols; ++i) {
                const float e = static_cast<float>(2 * i) / hd;
                const float inv = 1.0f / std::pow(theta, e);
                for (int64_t p = 0; p < rows; ++p) {
                    const float angle = static_cast<float>(p) * inv;
                    v[p * cols + i] = a == Absent::RopeCos ? std::cos(angle) : std::sin(angle);
                }
            }
            return v;
        }
        case Absent::CosineTemporal: {
            // Florence's PositionalEmbeddingCosine1D: d_i = expf(float(-ln 1e4) * float(2i) / float(C)),
            // even channel 2i = sinf(float(p) * d_i), odd channel 2i + 1 = cosf(same).
            const float neg_log = static_cast<float>(-std::log(10000.0));
            for (int64_t i = 0; 2 * i < cols; ++i) {
                const float den = std::exp(neg_log * static_cast<float>(2 * i) / static_cast<float>(cols));
                for (int64_t p = 0; p < rows; ++p) {
                    const float f = static_cast<float>(p) * den;
                    v[p * cols + 2 * i] = std::sin(f);
                    if (2 * i + 1 < cols) v[p * cols + 2 * i + 1] = std::cos(f);
                }
            }
            return v;
        }
        default: fail("tensor table: '", absent_text(a), "' is not a table the loader makes");
    }
}

}  // namespace tp
