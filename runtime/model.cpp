#include "runtime/model.h"

#include <sys/mman.h>
#include <unistd.h>

#include <algorithm>
#include <cstdlib>
#include <cstring>
#include <map>
#include <thread>

#include "base/error.h"
#include "runtime/tensor_table.h"

namespace tp {
namespace {

// Drops the pages of [p, p + n) from this process (they stay in the page cache and come back on a later read):
// after packing, the file's copy of a matrix is not read again, so RSS holds each matrix once.
void release_pages(const void* p, size_t n) {
    const uintptr_t page = uintptr_t(sysconf(_SC_PAGESIZE));
    const uintptr_t b = (uintptr_t(p) + page - 1) & ~(page - 1), e = (uintptr_t(p) + n) & ~(page - 1);
    if (e > b) madvise(reinterpret_cast<void*>(b), e - b, MADV_DONTNEED);
}

// Maps [p, p + n) in one call before packing reads it (page by page first-touch faults cost about as much as the
// packing in a Firecracker VM). Advice only: older kernels without MADV_POPULATE_READ fault the pages in as usual.
void populate_pages(const void* p, size_t n) {
#ifdef MADV_POPULATE_READ
    const uintptr_t page = uintptr_t(sysconf(_SC_PAGESIZE));
    const uintptr_t b = uintptr_t(p) & ~(page - 1), e = (uintptr_t(p) + n + page - 1) & ~(page - 1);
    madvise(reinterpret_cast<void*>(b), e - b, MADV_POPULATE_READ);
#else
    (void)p;
    (void)n;
#endif
}

// THINKPROPRIO_PREPACK=0 keeps matrices in the file's row layout (matmul then packs per call), for comparisons.
bool prepack_enabled() {
    const char* v = std::getenv("THINKPROPRIO_PREPACK");
    return !v || std::strcmp(v, "0") != 0;
}

// Lays a matrix out in the kernels' panels (kernels/kernels.h, pack_weights) and releases the file's pages of it.
void pack_matrix(Tensor& t, ThreadPool& pool) {
    const WeightRef w = t.matrix();
    const size_t bytes = ggml_row_size(w.type, w.cols) * size_t(w.rows);
    populate_pages(t.data, bytes);
    std::unique_ptr<PackedWeights> p = pack_weights(w, &pool);
    if (p) {
        t.packed = std::move(p);
        release_pages(t.data, bytes);
    }
}

// The file's tensors checked against the tensor table (runtime/tensor_table.h) for this config, before any weight is
// bound: every required tensor present, every present one with the table's shape and a type its role allows.
// An absent optional tensor whose default is a table (RoPE, temporal) gets that table, made here and owned by the
// model; other absent ones stay absent and the stage that uses them applies the default. Errors name file and tensor.
class TensorBinder {
public:
    // pack_pool: pre-pack every matrix used through linear() (null: keep the file's rows). layouts: (name, kernel
    // panel layout) of each of those matrices, packed or not.
    TensorBinder(const GGUFReader& r, const ModelConfig& c, int n_time_grid, int n_embd_rows,
                 std::list<std::vector<float>>& made, ThreadPool* pack_pool,
                 std::vector<std::pair<std::string, std::string>>& layouts) {
        for (const ModelTensor& want : model_tensors(c, n_time_grid, n_embd_rows)) {
            Tensor t;
            t.name = want.name;
            t.shape = want.shape;
            const GGUFTensorInfo* info = r.find_tensor(want.name);
            if (!info) {
                if (want.required) fail(r.path(), ": required tensor '", want.name, "' is missing");
                if (loader_makes_table(want.rule->absent)) {
                    made.push_back(absent_table_values(want.rule->absent, c, want.shape));
                    t.data = made.back().data();
                }
                tensors_[want.name] = std::move(t);
                continue;
            }
            t.type = info->type;
            t.shape = info->torch_shape();
            t.data = info->data;
            if (t.shape != want.shape)
                fail(r.path(), ": tensor '", want.name, "' has shape ", shape_string(t.shape), ", expected ",
                     shape_string(want.shape), " (", shape_mismatch(want, t.shape), ")");
            if (!role_allows_type(want.rule->role, t.type)) {
                if (want.rule->role == TensorRole::Matrix || want.rule->role == TensorRole::Embed)
                    fail_as(ErrorKind::Unsupported, r.path(), ": tensor '", want.name, "' has unsupported type ", ggml_type_name(t.type));
                fail_as(ErrorKind::Unsupported, r.path(), ": tensor '", want.name, "' must be f32, file has ", ggml_type_name(t.type));
            }
            if (used_through_linear(*want.rule)) {
                t.residual_activations = uses_residual_activations(c, t.name, t.type);
                layouts.emplace_back(t.name, kernel_layout(c, t.name, t.type));
                if (pack_pool) pack_matrix(t, *pack_pool);
            }
            tensors_[want.name] = std::move(t);
        }
    }

    // The tensor of the table pattern `pattern` at the given indices (absent: data == nullptr).
    Tensor get(const char* pattern, int s = -1, int j = -1, int b = -1) const {
        const std::string name = tensor_name(tensor_rule(pattern).name, s, j, b);
        auto it = tensors_.find(name);
        if (it == tensors_.end()) fail("model: tensor ", name, " is not expected for this configuration");
        return it->second;
    }

private:
    std::map<std::string, Tensor> tensors_;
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

std::unique_ptr<Model> Model::load(const std::string& path, const ModelLoadOptions& opt) {
    auto m = std::unique_ptr<Model>(new Model());
    m->gguf_ = std::make_unique<GGUFReader>(path);
    const GGUFReader& r = *m->gguf_;
    if (opt.verify_checksums) r.check_tensor_checksums();  // before prepacking releases the file's pages
    const GGUFValue* arch = r.find("general.architecture");
    if (!arch || arch->type != GGUFType::STRING || arch->s != "thinkproprio")
        fail_as(ErrorKind::WrongFormat, path, ": general.architecture is not 'thinkproprio' (not a model converted by thinkproprio convert)");
    m->cfg_ = ModelConfig::from_gguf(r);
    const ModelConfig& c = m->cfg_;
    m->tokenizer_ = std::make_unique<Tokenizer>(Tokenizer::from_gguf(r));
    m->prompt_template_ = r.get_string("thinkproprio.prompt_template");
    if (m->prompt_template_.find("{instruction}") == std::string::npos)
        fail(path, ": thinkproprio.prompt_template has no {instruction} placeholder");
    if (const GGUFValue* v = r.find("thinkproprio.flow_token_id")) m->flow_token_id_ = static_cast<int>(v->u);

    ActionWeights& a = m->action;
    if (const GGUFValue* g = r.find("thinkproprio.precomputed.t_grid")) {
        for (const GGUFValue& e : g->array) a.t_grid.push_back(static_cast<float>(e.f));
    }
    const int T = static_cast<int>(a.t_grid.size());
    // Ids whose word-embedding rows pre.tok_embd_rows holds in f32 (docs/gguf-layout.md, "Exact embedding rows").
    std::vector<int64_t> embd_ids;
    if (r.find("thinkproprio.precomputed.embd_row_ids")) {
        embd_ids = r.get_i64_array("thinkproprio.precomputed.embd_row_ids");
        if (embd_ids.empty()) fail(path, ": thinkproprio.precomputed.embd_row_ids is empty");
        for (size_t i = 0; i < embd_ids.size(); ++i) {
            if (embd_ids[i] < 0 || embd_ids[i] >= c.vocab_rows)
                fail(path, ": thinkproprio.precomputed.embd_row_ids[", i, "] = ", embd_ids[i], " is outside [0, ",
                     c.vocab_rows, ")");
            if (i > 0 && embd_ids[i] <= embd_ids[i - 1])
                fail(path, ": thinkproprio.precomputed.embd_row_ids[", i, "] = ", embd_ids[i],
                     " does not follow ", embd_ids[i - 1], " (ids must be strictly increasing)");
        }
    }
    std::unique_ptr<ThreadPool> pack_pool;
    if (opt.prepack && prepack_enabled())
        pack_pool = std::make_unique<ThreadPool>(int(std::clamp(std::thread::hardware_concurrency(), 1u, 8u)));
    const TensorBinder L(r, c, T, static_cast<int>(embd_ids.size()), m->made_tables_, pack_pool.get(),
                         m->kernel_layouts_);

    // ---- vision
    for (int s = 0; s < c.n_stages(); ++s) {
        DavitStage st;
        st.conv_w = L.get("v.conv.{s}.weight", s);
        st.conv_b = L.get("v.conv.{s}.bias", s);
        st.norm_w = L.get("v.conv.{s}.norm.weight", s);
        st.norm_b = L.get("v.conv.{s}.norm.bias", s);
        for (int j = 0; j < c.davit_depths[s]; ++j) {
            for (int kind = 0; kind < 2; ++kind) {
                auto get = [&](const std::string& what) {
                    return L.get((std::string("v.blk.{s}.{j}.") + (kind == 0 ? "sp." : "ch.") + what).c_str(), s, j);
                };
                DavitSubBlock b;
                b.dw1_w = get("dw1.weight");
                b.dw1_b = get("dw1.bias");
                b.attn_norm_w = get("attn_norm.weight");
                b.attn_norm_b = get("attn_norm.bias");
                b.attn_qkv_w = get("attn_qkv.weight");
                b.attn_qkv_b = get("attn_qkv.bias");
                b.attn_out_w = get("attn_out.weight");
                b.attn_out_b = get("attn_out.bias");
                b.dw2_w = get("dw2.weight");
                b.dw2_b = get("dw2.bias");
                b.ffn_norm_w = get("ffn_norm.weight");
                b.ffn_norm_b = get("ffn_norm.bias");
                b.ffn_up_w = get("ffn_up.weight");
                b.ffn_up_b = get("ffn_up.bias");
                b.ffn_down_w = get("ffn_down.weight");
                b.ffn_down_b = get("ffn_down.bias");
                (kind == 0 ? st.spatial : st.channel).push_back(std::move(b));
            }
        }
        m->vision.stages.push_back(std::move(st));
    }
    m->vision.pos_row = L.get("v.pos_row");
    m->vision.pos_col = L.get("v.pos_col");
    m->vision.temporal = L.get("v.temporal");
    m->vision.proj_w = L.get("v.proj.weight");
    m->vision.proj_norm_w = L.get("v.proj_norm.weight");
    m->vision.proj_norm_b = L.get("v.proj_norm.bias");

    // ---- text encoder
    m->text.tok_embd = L.get("t.tok_embd");
    if (!embd_ids.empty()) {
        m->text.tok_embd_rows = L.get("pre.tok_embd_rows");
        m->text.tok_embd_row_of.assign(static_cast<size_t>(c.vocab_rows), -1);
        for (size_t i = 0; i < embd_ids.size(); ++i)
            m->text.tok_embd_row_of[static_cast<size_t>(embd_ids[i])] = static_cast<int32_t>(i);
    }
    m->text.flow_embd = L.get("t.flow_embd");
    m->text.pos_embd = L.get("t.pos_embd");
    m->text.embd_norm_w = L.get("t.embd_norm.weight");
    m->text.embd_norm_b = L.get("t.embd_norm.bias");
    for (int b = 0; b < c.text_layers; ++b) {
        EncoderLayerWeights e;
        e.q_w = L.get("t.blk.{b}.attn_q.weight", -1, -1, b);
        e.q_b = L.get("t.blk.{b}.attn_q.bias", -1, -1, b);
        e.k_w = L.get("t.blk.{b}.attn_k.weight", -1, -1, b);
        e.k_b = L.get("t.blk.{b}.attn_k.bias", -1, -1, b);
        e.v_w = L.get("t.blk.{b}.attn_v.weight", -1, -1, b);
        e.v_b = L.get("t.blk.{b}.attn_v.bias", -1, -1, b);
        e.out_w = L.get("t.blk.{b}.attn_out.weight", -1, -1, b);
        e.out_b = L.get("t.blk.{b}.attn_out.bias", -1, -1, b);
        e.attn_norm_w = L.get("t.blk.{b}.attn_norm.weight", -1, -1, b);
        e.attn_norm_b = L.get("t.blk.{b}.attn_norm.bias", -1, -1, b);
        e.up_w = L.get("t.blk.{b}.ffn_up.weight", -1, -1, b);
        e.up_b = L.get("t.blk.{b}.ffn_up.bias", -1, -1, b);
        e.down_w = L.get("t.blk.{b}.ffn_down.weight", -1, -1, b);
        e.down_b = L.get("t.blk.{b}.ffn_down.bias", -1, -1, b);
        e.ffn_norm_w = L.get("t.blk.{b}.ffn_norm.weight", -1, -1, b);
        e.ffn_norm_b = L.get("t.blk.{b}.ffn_norm.bias", -1, -1, b);
        m->text.layers.push_back(std::move(e));
    }

    // ---- selector (ThinkProprio only)
    if (!c.flower_mode) {
        SelectorWeights& s = m->selector;
        s.visual_norm = L.get("s.visual_norm.weight");
        s.lang_guide_norm = L.get("s.lang.guide_norm.weight");
        s.lang_query_norm = L.get("s.lang.query_norm.weight");
        s.prop_guide_norm = L.get("s.prop.guide_norm.weight");
        s.prop_query_norm = L.get("s.prop.query_norm.weight");
        s.ctx_proj_w = L.get("s.ctx_proj.weight");
        s.ctx_proj_b = L.get("s.ctx_proj.bias");
        s.prop_guide_table = L.get("pre.prop_guide");
    }

    // ---- action head
    a.cond_norm = L.get("a.cond_norm.weight");
    a.cond_proj = L.get("a.cond_proj.weight");
    a.t_fc1_w = L.get("a.t_embd.fc1.weight");
    a.t_fc1_b = L.get("a.t_embd.fc1.bias");
    a.t_fc2_w = L.get("a.t_embd.fc2.weight");
    a.t_fc2_b = L.get("a.t_embd.fc2.bias");
    a.f_fc1_w = L.get("a.f_embd.fc1.weight");
    a.f_fc1_b = L.get("a.f_embd.fc1.bias");
    a.f_fc2_w = L.get("a.f_embd.fc2.weight");
    a.f_fc2_b = L.get("a.f_embd.fc2.bias");
    a.adaln_global = L.get("a.adaln_global.weight");
    a.enc_fc1_w = L.get("a.act_enc.fc1.weight");
    a.enc_fc1_b = L.get("a.act_enc.fc1.bias");
    a.enc_fc2_w = L.get("a.act_enc.fc2.weight");
    a.enc_fc2_b = L.get("a.act_enc.fc2.bias");
    a.dec_w = L.get("a.act_dec.weight");
    a.dec_b = L.get("a.act_dec.bias");
    if (T > 0) {
        a.pre_freq_cond = L.get("pre.freq_cond");
        a.pre_cond = L.get("pre.cond");
    }
    for (int b = 0; b < c.dit_layers; ++b) {
        auto get = [&](const char* pattern) { return L.get(pattern, -1, -1, b); };
        DitBlockWeights k;
        k.norm1 = get("a.blk.{b}.norm1.weight");
        k.norm2 = get("a.blk.{b}.norm2.weight");
        k.norm3 = get("a.blk.{b}.norm3.weight");
        k.sa_qkv = get("a.blk.{b}.sa_qkv.weight");
        k.sa_out = get("a.blk.{b}.sa_out.weight");
        k.sa_q_norm = get("a.blk.{b}.sa_q_norm.weight");
        k.sa_k_norm = get("a.blk.{b}.sa_k_norm.weight");
        k.rope_cos = get("a.blk.{b}.rope_cos");
        k.rope_sin = get("a.blk.{b}.rope_sin");
        k.ca_q = get("a.blk.{b}.ca_q.weight");
        k.ca_k = get("a.blk.{b}.ca_k.weight");
        k.ca_v = get("a.blk.{b}.ca_v.weight");
        k.ca_out = get("a.blk.{b}.ca_out.weight");
        k.ca_q_norm = get("a.blk.{b}.ca_q_norm.weight");
        k.ca_k_norm = get("a.blk.{b}.ca_k_norm.weight");
        k.ffn_gate = get("a.blk.{b}.ffn_gate.weight");
        k.ffn_up = get("a.blk.{b}.ffn_up.weight");
        k.ffn_down = get("a.blk.{b}.ffn_down.weight");
        k.ada_down_w = get("a.blk.{b}.ada_down.weight");
        k.ada_down_b = get("a.blk.{b}.ada_down.bias");
        k.ada_up_w = get("a.blk.{b}.ada_up.weight");
        k.ada_up_b = get("a.blk.{b}.ada_up.bias");
        if (T > 0) k.pre_mod = get("pre.blk.{b}.mod");
        a.blocks.push_back(std::move(k));
    }
    if (c.act_window > c.query_seq_len)
        fail(path, ": act_window ", c.act_window, " exceeds the RoPE table length ", c.query_seq_len);
    return m;
}

void TextWeights::token_row(int64_t id, float* dst) const {
    if (id >= 0 && static_cast<size_t>(id) < tok_embd_row_of.size() && tok_embd_row_of[static_cast<size_t>(id)] >= 0)
        tok_embd_rows.row_f32(tok_embd_row_of[static_cast<size_t>(id)], dst);
    else
        tok_embd.row_f32(id, dst);
}

}  // namespace tp
