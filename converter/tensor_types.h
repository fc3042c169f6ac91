// Per-tensor storage types for the converter (issue 11): `--tensor-type PATTERN=TYPE` overrides and named presets,
// on top of --type (2-D weight matrices) and --embed-type (the word embedding).
//
// A pattern is a shell glob (fnmatch: `*`, `?`, `[...]`) over the GGUF names of runtime/tensor_table.cpp, e.g.
// `t.blk.*.ffn_*.weight` or `v.blk.3.*`; the first pattern that matches a tensor gives its type. Only tensors whose
// role takes a type (matrices and the word embedding) are matched: vectors, convolutions and tables are always f32.
// A block type whose block does not divide a tensor's rows still falls back to f16 (convert.h, step 4c).
//
// A preset is a named list of such overrides plus the --type / --embed-type it implies; explicit --type,
// --embed-type and --tensor-type options win over it (user patterns are tried before the preset's). Each preset's
// measured quant-report on the shipped episodes is in README.md ("Quantization").
#pragma once
#include <string>
#include <vector>

#include "formats/ggml_types.h"

namespace tp {

struct TensorTypeOverride {
    std::string pattern;
    GGMLType type = GGMLType::F32;
    bool from_preset = false;  // a preset's pattern may match nothing (e.g. selector tensors of a FLOWER model)
    std::string text() const;  // "PATTERN=TYPE"
};

// Parses one --tensor-type argument. Errors (tp::Error, naming the argument): no '=', an empty pattern, a pattern
// with whitespace or an unclosed '[', an unknown type, or a type the kernels cannot multiply by.
TensorTypeOverride parse_tensor_type_override(const std::string& arg);

// The types a matrix or the word embedding may be stored as ("f32, f16, bf16, q8_0, q4_0").
const std::vector<std::string>& tensor_type_names();

struct QuantPreset {
    const char* name;
    const char* summary;          // one line for --help
    GGMLType type, embed_type;    // what --type / --embed-type become unless given
    std::vector<std::pair<const char*, GGMLType>> overrides;  // in match order
};
const std::vector<QuantPreset>& quant_presets();
const QuantPreset& quant_preset(const std::string& name);  // throws naming the name and the presets there are

// The first override whose pattern matches `gguf_name`, or null.
const TensorTypeOverride* match_tensor_type(const std::vector<TensorTypeOverride>& overrides,
                                            const std::string& gguf_name);
bool glob_matches(const std::string& pattern, const std::string& name);

}  // namespace tp
