// The loaded model: a typed, read-only view over a memory-mapped GGUF file, its configuration and tokenizer. Vectors
// and tables are used in place from the mapping; the matrices used through linear() are copied once at load into
// the kernels' panels (Tensor::packed; load's prepack below). Shared by every context; all per-run buffers live in
// PolicyState (runtime/policy.h).
#pragma once
#include <list>
#include <memory>
#include <string>
#include <vector>

#include "formats/gguf.h"
#include "runtime/config.h"
#include "runtime/ops.h"
#include "runtime/tokenizer.h"

namespace tp {

// One DaViT sub-block (spatial or channel): dwconv residual, attention, dwconv residual, MLP (spec 1.2).
struct DavitSubBlock {
    Tensor dw1_w, dw1_b, attn_norm_w, attn_norm_b, attn_qkv_w, attn_qkv_b, attn_out_w, attn_out_b;
    Tensor dw2_w, dw2_b, ffn_norm_w, ffn_norm_b, ffn_up_w, ffn_up_b, ffn_down_w, ffn_down_b;
};

struct DavitStage {
    Tensor conv_w, conv_b, norm_w, norm_b;  // patch conv and its LayerNorm (before the conv when prenorm)
    std::vector<DavitSubBlock> spatial, channel;  // depth entries each; run as spatial[j] then channel[j]
};

struct VisionWeights {
    std::vector<DavitStage> stages;
    Tensor pos_row, pos_col, temporal, proj_w, proj_norm_w, proj_norm_b;  // temporal: absent = made by the loader
};

struct EncoderLayerWeights {
    Tensor q_w, q_b, k_w, k_b, v_w, v_b, out_w, out_b, attn_norm_w, attn_norm_b;
    Tensor up_w, up_b, down_w, down_b, ffn_norm_w, ffn_norm_b;
};

struct TextWeights {
    Tensor tok_embd, flow_embd, pos_embd, embd_norm_w, embd_norm_b;  // flow_embd absent = row flow_token_id of tok_embd
    // pre.tok_embd_rows: f32 rows for the ids of thinkproprio.precomputed.embd_row_ids; row_of[id] is the id's row
    // there, or -1 (then t.tok_embd holds it). Empty when the file has no such table.
    Tensor tok_embd_rows;
    std::vector<int32_t> tok_embd_row_of;
    // The embedding row of token `id` as f32: from pre.tok_embd_rows when it holds the id, else from t.tok_embd.
    void token_row(int64_t id, float* dst) const;
    std::vector<EncoderLayerWeights> layers;
};

struct SelectorWeights {
    Tensor visual_norm, lang_guide_norm, lang_query_norm, prop_guide_norm, prop_query_norm;  // absent = weight 1
    Tensor ctx_proj_w, ctx_proj_b;  // ctx_proj_b absent = 0
    Tensor prop_guide_table;  // pre.prop_guide [n_bins, D]; absent = computed from tok_embd at run time
};

struct DitBlockWeights {
    Tensor norm1, norm2, norm3;
    Tensor sa_qkv, sa_out, sa_q_norm, sa_k_norm, rope_cos, rope_sin;  // rope_*: absent = made by the loader
    Tensor ca_q, ca_k, ca_v, ca_out, ca_q_norm, ca_k_norm;
    Tensor ffn_gate, ffn_up, ffn_down;
    Tensor ada_down_w, ada_down_b, ada_up_w, ada_up_b;
    Tensor pre_mod;  // pre.blk.{b}.mod [T, 6 * dim] for the precomputed time grid (absent = compute)
};

struct ActionWeights {
    Tensor cond_norm, cond_proj;
    Tensor t_fc1_w, t_fc1_b, t_fc2_w, t_fc2_b;
    Tensor f_fc1_w, f_fc1_b, f_fc2_w, f_fc2_b;
    Tensor adaln_global;
    Tensor enc_fc1_w, enc_fc1_b, enc_fc2_w, enc_fc2_b, dec_w, dec_b;
    std::vector<DitBlockWeights> blocks;
    // precomputed (absent = compute at run time)
    Tensor pre_freq_cond, pre_cond;
    std::vector<float> t_grid;
};

struct ModelLoadOptions {
    // Lay every matrix used through linear() out in the kernels' panels now (kernels/kernels.h, pack_weights), so no
    // matmul call re-packs; the file's pages of those matrices are then released. false (or env
    // THINKPROPRIO_PREPACK=0) keeps them in the file's row layout (matmul packs per call).
    bool prepack = true;
    // Recompute every tensor's CRC-32C and compare it with the file's (GGUFReader::check_tensor_checksums) before
    // anything is read: a changed byte anywhere fails the load (ErrorKind::Corrupt) naming the tensor. Reads the
    // whole file once (the CRC's speed: README, "Reliability"); a file without checksums is an error.
    bool verify_checksums = false;
};

class Model {
public:
    // Opens and validates the file against the tensor table (runtime/tensor_table.h): every required tensor is
    // present, every present one has the table's shape and a type its role allows; absent optional tensors take the
    // table's default. Errors name the file and the tensor or key.
    static std::unique_ptr<Model> load(const std::string& path, const ModelLoadOptions& opt = ModelLoadOptions());

    // A model with only a configuration and no file, whose public weight views the caller fills (the converter
    // uses it to compute the precomputed tables with the runtime's own code).
    static std::unique_ptr<Model> partial(const ModelConfig& cfg);

    const std::string& path() const;
    const ModelConfig& config() const { return cfg_; }
    const GGUFReader& gguf() const { return *gguf_; }
    const Tokenizer& tokenizer() const { return *tokenizer_; }
    const std::string& prompt_template() const { return prompt_template_; }
    bool has_selector() const { return !cfg_.flower_mode; }
    // (tensor name, kernel panel layout) of every matrix the runtime pre-packs at load, in load order; filled
    // whether or not this load packed them (`inspect` shows it).
    const std::vector<std::pair<std::string, std::string>>& kernel_layouts() const { return kernel_layouts_; }
    int flow_token_id() const { return flow_token_id_; }

    VisionWeights vision;
    TextWeights text;
    SelectorWeights selector;
    ActionWeights action;

private:
    std::unique_ptr<GGUFReader> gguf_;
    ModelConfig cfg_;
    std::unique_ptr<Tokenizer> tokenizer_;
    std::string prompt_template_;
    int flow_token_id_ = 51289;
    std::list<std::vector<float>> made_tables_;  // defaults of absent optional tables (RoPE, temporal); views point here
    std::vector<std::pair<std::string, std::string>> kernel_layouts_;
};

}  // namespace tp
