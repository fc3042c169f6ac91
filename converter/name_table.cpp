#include "converter/name_table.h"

#include <cctype>
#include <sstream>
#include <utility>

#include "base/error.h"

namespace tp {

namespace {

struct Spelling {
    const char* gguf;    // a pattern of the runtime's tensor table (runtime/tensor_table.cpp)
    const char* source;  // its canonical FLOWER spelling
    unsigned flags;      // kTranspose or 0
};
constexpr unsigned TR = kTranspose;

#define VT "vlm.vision_tower."
#define ENC "vlm.language_model.model.encoder."
// The DaViT sub-block spellings, for `blk` (sp / ch), `sub` (spatial_block / channel_block), `attn` (window / channel).
#define DAVIT_SUB(blk, sub, attn)                                                                                      \
    {"v.blk.{s}.{j}." blk ".dw1.weight", VT "blocks.{s}.{j}." sub ".conv1.fn.dw.weight", 0},                           \
    {"v.blk.{s}.{j}." blk ".dw1.bias", VT "blocks.{s}.{j}." sub ".conv1.fn.dw.bias", 0},                               \
    {"v.blk.{s}.{j}." blk ".attn_norm.weight", VT "blocks.{s}.{j}." sub "." attn ".norm.weight", 0},                   \
    {"v.blk.{s}.{j}." blk ".attn_norm.bias", VT "blocks.{s}.{j}." sub "." attn ".norm.bias", 0},                       \
    {"v.blk.{s}.{j}." blk ".attn_qkv.weight", VT "blocks.{s}.{j}." sub "." attn ".fn.qkv.weight", 0},                  \
    {"v.blk.{s}.{j}." blk ".attn_qkv.bias", VT "blocks.{s}.{j}." sub "." attn ".fn.qkv.bias", 0},                      \
    {"v.blk.{s}.{j}." blk ".attn_out.weight", VT "blocks.{s}.{j}." sub "." attn ".fn.proj.weight", 0},                 \
    {"v.blk.{s}.{j}." blk ".attn_out.bias", VT "blocks.{s}.{j}." sub "." attn ".fn.proj.bias", 0},                     \
    {"v.blk.{s}.{j}." blk ".dw2.weight", VT "blocks.{s}.{j}." sub ".conv2.fn.dw.weight", 0},                           \
    {"v.blk.{s}.{j}." blk ".dw2.bias", VT "blocks.{s}.{j}." sub ".conv2.fn.dw.bias", 0},                               \
    {"v.blk.{s}.{j}." blk ".ffn_norm.weight", VT "blocks.{s}.{j}." sub ".ffn.norm.weight", 0},                         \
    {"v.blk.{s}.{j}." blk ".ffn_norm.bias", VT "blocks.{s}.{j}." sub ".ffn.norm.bias", 0},                             \
    {"v.blk.{s}.{j}." blk ".ffn_up.weight", VT "blocks.{s}.{j}." sub ".ffn.fn.net.fc1.weight", 0},                     \
    {"v.blk.{s}.{j}." blk ".ffn_up.bias", VT "blocks.{s}.{j}." sub ".ffn.fn.net.fc1.bias", 0},                         \
    {"v.blk.{s}.{j}." blk ".ffn_down.weight", VT "blocks.{s}.{j}." sub ".ffn.fn.net.fc2.weight", 0},                   \
    {"v.blk.{s}.{j}." blk ".ffn_down.bias", VT "blocks.{s}.{j}." sub ".ffn.fn.net.fc2.bias", 0}

// The source spelling of every tensor of the runtime's table that is not precomputed.
const std::vector<Spelling>& spellings() {
    static const std::vector<Spelling> list = {
        // ---- vision tower (DaViT) ----
        {"v.conv.{s}.weight", VT "convs.{s}.proj.weight", 0},
        {"v.conv.{s}.bias", VT "convs.{s}.proj.bias", 0},
        {"v.conv.{s}.norm.weight", VT "convs.{s}.norm.weight", 0},
        {"v.conv.{s}.norm.bias", VT "convs.{s}.norm.bias", 0},
        DAVIT_SUB("sp", "spatial_block", "window_attn"),
        DAVIT_SUB("ch", "channel_block", "channel_attn"),
        // ---- image projection ----
        {"v.proj.weight", "vlm.image_projection", TR},
        {"v.proj_norm.weight", "vlm.image_proj_norm.weight", 0},
        {"v.proj_norm.bias", "vlm.image_proj_norm.bias", 0},
        {"v.pos_row", "vlm.image_pos_embed.row_embeddings.weight", 0},
        {"v.pos_col", "vlm.image_pos_embed.column_embeddings.weight", 0},
        {"v.temporal", "vlm.visual_temporal_embed.pos_idx_to_embed", 0},
        // ---- text encoder ----
        {"t.tok_embd", "vlm.language_model.model.shared.weight", 0},
        {"t.flow_embd", "prompt_embeds", 0},
        {"t.pos_embd", ENC "embed_positions.weight", 0},
        {"t.embd_norm.weight", ENC "layernorm_embedding.weight", 0},
        {"t.embd_norm.bias", ENC "layernorm_embedding.bias", 0},
        {"t.blk.{b}.attn_q.weight", ENC "layers.{b}.self_attn.q_proj.weight", 0},
        {"t.blk.{b}.attn_q.bias", ENC "layers.{b}.self_attn.q_proj.bias", 0},
        {"t.blk.{b}.attn_k.weight", ENC "layers.{b}.self_attn.k_proj.weight", 0},
        {"t.blk.{b}.attn_k.bias", ENC "layers.{b}.self_attn.k_proj.bias", 0},
        {"t.blk.{b}.attn_v.weight", ENC "layers.{b}.self_attn.v_proj.weight", 0},
        {"t.blk.{b}.attn_v.bias", ENC "layers.{b}.self_attn.v_proj.bias", 0},
        {"t.blk.{b}.attn_out.weight", ENC "layers.{b}.self_attn.out_proj.weight", 0},
        {"t.blk.{b}.attn_out.bias", ENC "layers.{b}.self_attn.out_proj.bias", 0},
        {"t.blk.{b}.attn_norm.weight", ENC "layers.{b}.self_attn_layer_norm.weight", 0},
        {"t.blk.{b}.attn_norm.bias", ENC "layers.{b}.self_attn_layer_norm.bias", 0},
        {"t.blk.{b}.ffn_up.weight", ENC "layers.{b}.fc1.weight", 0},
        {"t.blk.{b}.ffn_up.bias", ENC "layers.{b}.fc1.bias", 0},
        {"t.blk.{b}.ffn_down.weight", ENC "layers.{b}.fc2.weight", 0},
        {"t.blk.{b}.ffn_down.bias", ENC "layers.{b}.fc2.bias", 0},
        {"t.blk.{b}.ffn_norm.weight", ENC "layers.{b}.final_layer_norm.weight", 0},
        {"t.blk.{b}.ffn_norm.bias", ENC "layers.{b}.final_layer_norm.bias", 0},
        // ---- ThinkProprio selector (spec 9.9) ----
        {"s.visual_norm.weight", "selector.visual_norm.weight", 0},
        {"s.lang.guide_norm.weight", "selector.lang.guide_norm.weight", 0},
        {"s.lang.query_norm.weight", "selector.lang.query_norm.weight", 0},
        {"s.prop.guide_norm.weight", "selector.prop.guide_norm.weight", 0},
        {"s.prop.query_norm.weight", "selector.prop.query_norm.weight", 0},
        {"s.ctx_proj.weight", "selector.ctx_proj.weight", 0},
        {"s.ctx_proj.bias", "selector.ctx_proj.bias", 0},
        // ---- action head (FLOWER flow transformer) ----
        {"a.cond_norm.weight", "cond_norm.weight", 0},
        {"a.cond_proj.weight", "cond_linear.weight", 0},
        {"a.t_embd.fc1.weight", "t_embedder.mlp.0.weight", 0},
        {"a.t_embd.fc1.bias", "t_embedder.mlp.0.bias", 0},
        {"a.t_embd.fc2.weight", "t_embedder.mlp.2.weight", 0},
        {"a.t_embd.fc2.bias", "t_embedder.mlp.2.bias", 0},
        {"a.f_embd.fc1.weight", "frequency_embedder.mlp.0.weight", 0},
        {"a.f_embd.fc1.bias", "frequency_embedder.mlp.0.bias", 0},
        {"a.f_embd.fc2.weight", "frequency_embedder.mlp.2.weight", 0},
        {"a.f_embd.fc2.bias", "frequency_embedder.mlp.2.bias", 0},
        {"a.adaln_global.weight", "adaln.{a}.modCX.1.weight", 0},
        {"a.act_enc.fc1.weight", "action_encoders.{a}.fc1.weight", 0},
        {"a.act_enc.fc1.bias", "action_encoders.{a}.fc1.bias", 0},
        {"a.act_enc.fc2.weight", "action_encoders.{a}.fc2.weight", 0},
        {"a.act_enc.fc2.bias", "action_encoders.{a}.fc2.bias", 0},
        {"a.act_dec.weight", "action_decoders.{a}.weight", 0},
        {"a.act_dec.bias", "action_decoders.{a}.bias", 0},
        {"a.blk.{b}.norm1.weight", "dit.{b}.norm1.weight", 0},
        {"a.blk.{b}.norm2.weight", "dit.{b}.norm2.weight", 0},
        {"a.blk.{b}.norm3.weight", "dit.{b}.norm3.weight", 0},
        {"a.blk.{b}.sa_qkv.weight", "dit.{b}.self_attn.qkv.weight", 0},
        {"a.blk.{b}.sa_out.weight", "dit.{b}.self_attn.proj.weight", 0},
        {"a.blk.{b}.sa_q_norm.weight", "dit.{b}.self_attn.q_norm.weight", 0},
        {"a.blk.{b}.sa_k_norm.weight", "dit.{b}.self_attn.k_norm.weight", 0},
        {"a.blk.{b}.rope_cos", "dit.{b}.self_attn.cos", 0},
        {"a.blk.{b}.rope_sin", "dit.{b}.self_attn.sin", 0},
        {"a.blk.{b}.ca_q.weight", "dit.{b}.cross_attn.q_proj.weight", 0},
        {"a.blk.{b}.ca_k.weight", "dit.{b}.cross_attn.k_proj.weight", 0},
        {"a.blk.{b}.ca_v.weight", "dit.{b}.cross_attn.v_proj.weight", 0},
        {"a.blk.{b}.ca_out.weight", "dit.{b}.cross_attn.proj.weight", 0},
        {"a.blk.{b}.ca_q_norm.weight", "dit.{b}.cross_attn.q_norm.weight", 0},
        {"a.blk.{b}.ca_k_norm.weight", "dit.{b}.cross_attn.k_norm.weight", 0},
        {"a.blk.{b}.ffn_gate.weight", "dit.{b}.mlp.fc1.weight", 0},
        {"a.blk.{b}.ffn_up.weight", "dit.{b}.mlp.fc2.weight", 0},
        {"a.blk.{b}.ffn_down.weight", "dit.{b}.mlp.proj.weight", 0},
        {"a.blk.{b}.ada_down.weight", "dit.{b}.adaLN_modulation.1.weight", 0},
        {"a.blk.{b}.ada_down.bias", "dit.{b}.adaLN_modulation.1.bias", 0},
        {"a.blk.{b}.ada_up.weight", "dit.{b}.adaLN_modulation.2.weight", 0},
        {"a.blk.{b}.ada_up.bias", "dit.{b}.adaLN_modulation.2.bias", 0},
    };
    return list;
}

}  // namespace

const std::vector<NameRule>& name_rules() {
    // The join, checked both ways: every spelling names a rule, every non-precomputed rule has one spelling.
    static const std::vector<NameRule> rules = [] {
        std::map<std::string, const Spelling*> by_gguf;
        for (const Spelling& sp : spellings())
            if (!by_gguf.emplace(sp.gguf, &sp).second) fail("name table: two source spellings for ", sp.gguf);
        std::vector<NameRule> out;
        for (const TensorRule& r : tensor_rules()) {
            if (r.flags & kPrecomputed) continue;
            auto it = by_gguf.find(r.name);
            if (it == by_gguf.end()) fail("name table: tensor ", r.name, " of the runtime's table has no source spelling");
            out.push_back(NameRule{&r, r.name, it->second->source, r.range, r.role, r.flags | it->second->flags});
            by_gguf.erase(it);
        }
        if (!by_gguf.empty())
            fail("name table: source spelling for ", by_gguf.begin()->first, ", which the runtime's table lacks");
        return out;
    }();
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

}  // namespace

std::vector<ExpectedTensor> expected_tensors(const ModelConfig& c) {
    std::map<const TensorRule*, const NameRule*> by_tensor;
    for (const NameRule& r : name_rules()) by_tensor[r.tensor] = &r;
    std::vector<ExpectedTensor> out;
    for (ModelTensor& t : model_tensors(c, 0)) {
        auto it = by_tensor.find(t.rule);
        if (it == by_tensor.end()) continue;  // precomputed: made by the converter, not read from the source
        const NameRule& r = *it->second;
        ExpectedTensor e;
        e.gguf = std::move(t.name);
        e.source = subst(r.source, t.s, t.j, t.b, c.action_type);
        e.rule = &r;
        e.s = t.s;
        e.j = t.j;
        e.b = t.b;
        e.shape = std::move(t.shape);
        e.dim_from = std::move(t.dim_from);
        if (r.flags & kTranspose) {
            std::swap(e.shape[0], e.shape[1]);
            std::swap(e.dim_from[0], e.dim_from[1]);
        }
        e.required = t.required;
        out.push_back(std::move(e));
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
