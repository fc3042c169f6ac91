// The source -> GGUF tensor name mapping of docs/gguf-layout.md, as data: for each tensor of the runtime's table
// (runtime/tensor_table.h: GGUF name, stored shape, role, required / optional and the default when absent) its
// canonical FLOWER source spelling; the historical spellings FLOWER's own loader accepts, the tensor aliases, and the
// patterns of keys that inference never uses (dropped, and reported by group). The converter only interprets these
// tables.
//
// Source pattern syntax (GGUF patterns: runtime/tensor_table.h):
//   {s} DaViT stage, {j} block within the stage, {b} layer index (text-encoder layer or DiT block, see IndexRange)
//   {a} the configured action space (ModelConfig::action_type, e.g. eef_delta)
//   {w} any one name segment (no dots)      *  any rest of the name (drop patterns only, at the end)
//
// Source shapes are the runtime table's stored shapes, with the two dims swapped for kTranspose rules.
#pragma once
#include <cstdint>
#include <map>
#include <string>
#include <vector>

#include "runtime/config.h"
#include "runtime/tensor_table.h"

namespace tp {

constexpr unsigned kTranspose = 1u << 8;  // source is x·W [in, out]; the file stores [out, in]

// A rule of the runtime's tensor table joined with its canonical source spelling.
struct NameRule {
    const TensorRule* tensor;  // the runtime's rule
    const char* gguf;          // tensor->name
    const char* source;        // canonical FLOWER spelling
    IndexRange range;          // tensor->range
    TensorRole role;           // tensor->role
    unsigned flags;            // tensor->flags, | kTranspose when the source is stored transposed
};

// Every rule of the runtime's table that comes from the source (all but the kPrecomputed ones), in table order.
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
    std::vector<int64_t> shape;          // PyTorch order, of the SOURCE tensor (the stored one, transposed back)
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
