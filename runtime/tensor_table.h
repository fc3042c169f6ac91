// The tensors of a converted model, as data: the one table of docs/gguf-layout.md (in the spirit of llama.cpp's
// tensor-name tables). Each rule gives the GGUF name pattern, the stored shape in symbols of the configuration, the
// storage role (which types it may have), when it must be present, and what the runtime uses when an optional one is
// absent. Read by Model::load (presence, shape, type, defaults), by the converter (converter/name_table.cpp maps each
// source spelling to one of these names) and by `thinkproprio inspect`.
//
// Name patterns: {s} DaViT stage, {j} block within the stage, {b} text-encoder layer or DiT block (see IndexRange).
//
// Shapes are symbolic, PyTorch order (outermost first), as stored in the file, comma separated; each symbol is a
// function of the config and the rule's stage, and names the config key it comes from (so a mismatch error can say
// which key is wrong):
//   Vs = davit_dims[s]   Vin = s == 0 ? 3 : davit_dims[s-1]   Vn = patch_prenorm[s] ? Vin : Vs   K = patch_size[s]
//   3Vs = 3*Vs   Ms = int(mlp_ratio*Vs)   Vl = davit_dims[last]   Vl/2
//   D = text_d   F = text_ffn   R = vocab_rows   P = max_positions + pos_offset   PR = pos_embed_rows   TM = temporal_max
//   E = dit_dim  3E 6E 9E   L = lora_dim   H = dit_mlp_hidden   hd = dit_head_dim   hd/2   Q = query_seq_len
//   FE = freq_emb_size   A = action_dim   NB = n_bins   T = length of thinkproprio.precomputed.t_grid
//   ER = length of thinkproprio.precomputed.embd_row_ids   and literals.
#pragma once
#include <cstdint>
#include <string>
#include <vector>

#include "formats/ggml_types.h"
#include "runtime/config.h"

namespace tp {

enum class TensorRole {
    Matrix,  // 2-D weight matrix, nn.Linear layout [out, in]: any type the kernels implement (converter: --type)
    Embed,   // the shared word embedding: any type the kernels implement (converter: --embed-type)
    Vector,  // 1-D norm weights and biases: f32
    Conv,    // 4-D conv weights: f32
    Table,   // small tables (position embeddings, temporal, RoPE cos/sin, prompt_embeds, pre.*): f32
};
const char* role_name(TensorRole r);
bool role_allows_type(TensorRole r, GGMLType t);

enum class IndexRange { None, Stage, StageBlock, TextLayer, DitLayer };

enum TensorRuleFlags : unsigned {
    kRequired = 0,
    kOptional = 1u << 0,      // may be absent: TensorRule::absent says what the runtime uses instead
    kThinkProprio = 1u << 1,  // only in ThinkProprio mode (flower_mode false); never expected in FLOWER mode
    kPrecomputed = 1u << 2,   // made by the converter from other tensors (converter/precompute.cpp), no source key
    kTimeGrid = 1u << 3,      // present exactly when the file has thinkproprio.precomputed.t_grid (uses symbol T)
    kEmbdRows = 1u << 4,      // present exactly when the file has thinkproprio.precomputed.embd_row_ids (symbol ER)
};

// What the runtime uses in place of an absent optional tensor.
enum class Absent {
    NotAllowed,         // required
    Ones,               // a norm weight: the stage multiplies by 1 (skips the multiply)
    Zeros,              // a bias: nothing is added
    FlowTokenRow,       // t.flow_embd: row thinkproprio.flow_token_id of t.tok_embd
    CosineTemporal,     // v.temporal: the loader makes Florence's PositionalEmbeddingCosine1D table
    RopeCos,            // a.blk.{b}.rope_cos / rope_sin: the loader makes cos / sin(p * rope_theta^(-2i/hd))
    RopeSin,
    ComputedAtRunTime,  // pre.*: the stage computes what the table holds
};
const char* absent_text(Absent a);  // one line, e.g. "computed by the loader: cos(p * rope_theta^(-2i/hd))"

struct TensorRule {
    const char* name;   // GGUF name pattern
    IndexRange range;
    TensorRole role;
    const char* shape;  // symbolic, as stored (PyTorch order)
    unsigned flags;
    Absent absent;      // NotAllowed unless kOptional
};

// The table, in the order tensors are written to the file (the pre.* tables last).
const std::vector<TensorRule>& tensor_rules();
// The rule with this name pattern (e.g. "a.blk.{b}.rope_cos"); throws tp::Error when there is none.
const TensorRule& tensor_rule(const std::string& pattern);
// The stages multiply this tensor through linear() (every Matrix, and the patch-embedding convolutions
// v.conv.{s}.weight as an im2col product), so Model::load lays it out in the kernels' panels (docs/gguf-layout.md,
// "Kernel panel layout").
bool used_through_linear(const TensorRule& rule);
// The matrices whose activations are quantised in two int8 passes when their weights are Q8_0 / Q4_0
// (kernels/kernels.h, WeightRef::residual_activations): the vision tower's last stage (v.blk.{last}.*) and the image
// projection (v.proj.weight), the layers nearest the selector's votes, where 8-bit activation error flipped the most
// kept tokens (README "Int8 activations and the kept set"). False for other types and names.
bool uses_residual_activations(const ModelConfig& c, const std::string& name, GGMLType type);
// The kernel layout of a matrix at load, as Model::kernel_layouts and `inspect` show it: the panel layout
// (PackedWeights::layout_name), plus ", int8 x2 activations" where uses_residual_activations.
std::string kernel_layout(const ModelConfig& c, const std::string& name, GGMLType type);
// The pattern with {s} / {j} / {b} replaced.
std::string tensor_name(const std::string& pattern, int s = -1, int j = -1, int b = -1);

// One tensor a configuration expects, with its concrete name and shape.
struct ModelTensor {
    std::string name;
    const TensorRule* rule = nullptr;
    int s = -1, j = -1, b = -1;
    std::vector<int64_t> shape;         // PyTorch order, as stored
    std::vector<std::string> dim_from;  // per dim: the config key(s) it comes from, e.g. "davit_dims[1]"; "" = literal
    bool required = true;
};

// The table expanded for a config: selector rules only when !cfg.flower_mode, kTimeGrid rules only when
// n_time_grid > 0 (then required), kEmbdRows rules only when n_embd_rows > 0 (then required). Vision rules are interleaved per stage (conv, then its blocks), text and DiT rules
// per layer, each in table order. Throws tp::Error for an impossible config (call cfg.validate first).
std::vector<ModelTensor> model_tensors(const ModelConfig& cfg, int n_time_grid, int n_embd_rows = 0);

// "dim 1 is 7 but config davit_dims[0] gives 8" for the first dim where `got` differs from t.shape ("3 dims instead
// of 4" when the rank differs); "" when they agree.
std::string shape_mismatch(const ModelTensor& t, const std::vector<int64_t>& got);

// The values the loader makes for an absent tensor whose default is a table (CosineTemporal, RopeCos, RopeSin), in
// float32 as FLOWER / Florence compute these buffers; `shape` as stored. Synth writes the same values as buffers.
std::vector<float> absent_table_values(Absent a, const ModelConfig& cfg, const std::vector<int64_t>& shape);
bool loader_makes_table(Absent a);  // CosineTemporal, RopeCos, RopeSin

}  // namespace tp
