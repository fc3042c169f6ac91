// The source -> GGUF tensor name mapping of docs/gguf-layout.md, as data: one table of rules with index placeholders,
// the historical spellings FLOWER's own loader accepts, the tensor aliases, and the patterns of keys that inference
// never uses (dropped, and reported by group). The converter only interprets these tables.
//
// Pattern syntax (source and GGUF names):
//   {s} DaViT stage, {j} block within the stage, {b} layer index (text-encoder layer or DiT block, see IndexRange)
//   {a} the configured action space (ModelConfig::action_type, e.g. eef_delta)
//   {w} any one name segment (no dots)      *  any rest of the name (drop patterns only, at the end)
//
// Shapes are symbolic, PyTorch order (outermost first), comma separated; each symbol is a function of the config and
// the rule's indices, and names the config key it comes from (so a mismatch error can say which key is wrong):
//   Vs = davit_dims[s]   Vin = s == 0 ? 3 : davit_dims[s-1]   Vn = patch_prenorm[s] ? Vin : Vs   K = patch_size[s]
//   3Vs = 3*Vs   Ms = int(mlp_ratio*Vs)   Vl = davit_dims[last]   Vl/2
//   D = text_d   F = text_ffn   R = vocab_rows   P = max_positions + pos_offset   PR = pos_embed_rows   TM = temporal_max
//   E = dit_dim  3E 6E 9E   L = lora_dim   H = dit_mlp_hidden   hd = dit_head_dim   hd/2   Q = query_seq_len
//   FE = freq_emb_size   A = action_dim   and integer literals.
#pragma once
#include <cstdint>
#include <map>
#include <string>
#include <vector>

#include "runtime/config.h"

namespace tp {

enum class TensorRole {
    Matrix,  // 2-D weight matrix (nn.Linear layout in the file): stored as --type
    Embed,   // the shared word embedding: stored as --embed-type
    Vector,  // 1-D norm weights and biases: always f32
    Conv,    // 4-D conv weights: always f32
    Table,   // small tables (position embeddings, temporal, RoPE cos/sin, prompt_embeds): always f32
};
const char* role_name(TensorRole r);

enum class IndexRange { None, Stage, StageBlock, TextLayer, DitLayer };

enum NameRuleFlags : unsigned {
    kRequired = 0,
    kOptional = 1u << 0,      // may be absent (runtime has a documented default)
    kThinkProprio = 1u << 1,  // only in ThinkProprio mode (flower_mode false)
    kTranspose = 1u << 2,     // source is x·W [in, out]; file stores [out, in]
};

struct NameRule {
    const char* gguf;
    const char* source;  // canonical FLOWER spelling
    IndexRange range;
    TensorRole role;
    const char* shape;   // symbolic source shape
    unsigned flags;
};

// The table, in the order tensors are written to the file.
const std::vector<NameRule>& name_rules();

// Historical spellings (FLOWER's loader): applied in order to every source key after the --map renames.
struct Respelling {
    const char* from;
    const char* to;
    bool prefix_only;  // true: only when the key starts with `from`; false: every occurrence of the substring
};
const std::vector<Respelling>& historical_spellings();

// Tied aliases: `alias` is used as `canonical` when the canonical key is absent; otherwise dropped in `group`.
struct AliasRule {
    const char* alias;
    const char* canonical;
    const char* group;
};
const std::vector<AliasRule>& alias_rules();

// Keys inference never uses, grouped for the report. Checked after the mapped rules, so the active action space
// (matched by a mapped rule) is never dropped.
struct DropRule {
    const char* pattern;
    const char* group;
};
const std::vector<DropRule>& drop_rules();

// Applies historical_spellings() to a key.
std::string canonical_source_name(const std::string& key);

// Matches `name` against a pattern (syntax above). idx receives the values of {s}/{j}/{b}; `action` is what {a}
// stands for.
bool match_name_pattern(const std::string& pattern, const std::string& name, const std::string& action,
                        std::map<char, int>* idx);

// One tensor the config expects, with its concrete names and shape.
struct ExpectedTensor {
    std::string gguf;
    std::string source;  // canonical source key
    const NameRule* rule = nullptr;
    int s = -1, j = -1, b = -1;
    std::vector<int64_t> shape;          // PyTorch order, of the SOURCE tensor
    std::vector<std::string> dim_from;   // per dim: which config key(s) it comes from, e.g. "davit_dims[1]"
    bool required = true;
};

// Expands the table for a config (selector rules only when !cfg.flower_mode). Throws tp::Error for an impossible
// config (call cfg.validate first).
std::vector<ExpectedTensor> expected_tensors(const ModelConfig& cfg);

// What a canonical source key is.
struct NameMatch {
    enum Kind { Mapped, Alias, Dropped, OutOfRange, Unknown } kind = Unknown;
    int expected_index = -1;   // Mapped / Alias: index into expected_tensors(cfg)
    std::string group;         // Dropped / Alias: the report group
    std::string detail;        // OutOfRange: which index exceeds which config key
};

// Classifies names against a precomputed expected_tensors(cfg) list.
class NameTable {
public:
    explicit NameTable(const ModelConfig& cfg);
    const std::vector<ExpectedTensor>& expected() const { return expected_; }
    NameMatch classify(const std::string& canonical_key) const;
    // The GGUF name of a canonical source key, "" if it does not map.
    std::string gguf_name(const std::string& canonical_key) const;

private:
    ModelConfig cfg_;
    std::vector<ExpectedTensor> expected_;
    std::map<std::string, int> by_source_;
};

}  // namespace tp
