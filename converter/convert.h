// The converter pipeline (issue 3): a FLOWER / ThinkProprio checkpoint (safetensors or PyTorch zip) -> one GGUF file
// laid out as docs/gguf-layout.md says. Steps:
//   1. open the checkpoint (mapped); with `ema`, take callbacks.EMA.ema_weights mapped to the state-dict keys by
//      order (spec 5), with a shape check per entry
//   2. rename: --map FILE ("old new" per line) first, then FLOWER's historical spellings (converter/name_table.h)
//   3. configuration: --config FILE > <checkpoint>.config.json > safetensors __metadata__.config > Lightning
//      hyper_parameters; defaults for missing keys; unknown keys are warnings; informational keys are reported;
//      then --stats FILE overrides the proprio statistics; mode = ThinkProprio iff selector.* tensors exist
//      (a config that says otherwise is an error); the safety shield's motion model: --motion FILE, else CALVIN's
//   4. classify every source key (mapped / alias / dropped / error) and require every required tensor (4a), check
//      every tensor's dtype and shape against the config (4b; errors name the config key), plan each tensor's
//      layout and storage type (4c: the first --tensor-type / preset pattern that matches, else --type for matrices
//      and --embed-type for the word embedding; f32 otherwise; f16 when a block type's block does not divide the
//      row; converter/tensor_types.h). A user pattern that matches nothing is an error.
//   5. measure every tensor's conversion error (first pass over the data; values must be finite; up to 4 threads),
//      then write the GGUF file streaming tensor by tensor from the mapping (second pass), with the metadata, the
//      tokenizer and the precomputed pre.* tables (with the exact f32 embedding rows when the embedding is stored
//      compressed, --embed-f32-rows)
// Every error is a tp::Error naming the file and the tensor or key; no output (and no temporary) file is left behind.
#pragma once
#include <cstdint>
#include <cstdio>
#include <map>
#include <string>
#include <vector>

#include "converter/tensor_types.h"
#include "formats/ggml_types.h"
#include "runtime/config.h"

namespace tp {

constexpr int kDefaultEmbedF32Rows = 8192;

struct ConvertOptions {
    std::string input;
    std::string output;
    GGMLType type = GGMLType::F32;         // 2-D weight matrices
    GGMLType embed_type = GGMLType::Q8_0;  // the shared word embedding
    // --tensor-type PATTERN=TYPE in the order given, then the preset's (apply_quant_preset); first match wins
    std::vector<TensorTypeOverride> tensor_types;
    std::string preset;          // --preset NAME, recorded in the metadata ("" none)
    // --embed-f32-rows N: when the word embedding is stored in another type than f32, the file also holds the f32
    // rows of ids 0 .. N-1, of the prompt template, of the proprio bins and of <Flow> (pre.tok_embd_rows;
    // precompute.h), which the runtime reads instead. 0: no such table. The default is chosen by measurement
    // (README.md, "Quantization").
    int embed_f32_rows = kDefaultEmbedF32Rows;
    std::string config_path;     // --config
    std::string stats_path;      // --stats
    std::string tokenizer_path;  // --tokenizer (default: tokenizer.json beside the checkpoint)
    std::string map_path;        // --map
    std::string motion_path;     // --motion: the safety shield's motion model JSON (default: CALVIN's, docs/shield.md)
    bool ema = false;            // use the EMA weights
    bool allow_unknown = false;  // unknown source keys: warn and drop instead of failing
    // PyTorch pickles naming a global outside the allow-list: keep them inert and drop what they build (with a
    // warning) instead of failing. Nothing from the checkpoint is ever called either way.
    bool allow_unknown_pickle_globals = false;
    bool force = false;          // overwrite an existing --out file that is not a GGUF (never an input)
    bool quiet = false;          // no output but errors
    bool verbose = false;        // one line per converted tensor
    bool progress = false;       // progress bar on stderr (the CLI sets it when stderr is a terminal)
};

struct ConvertedTensor {
    std::string gguf, source;
    GGMLType type = GGMLType::F32;
    std::vector<int64_t> shape;  // PyTorch order, as stored in the file
    double rel_rmse = 0.0;       // RMSE / RMS(tensor)
    double rel_max_abs = 0.0;    // max |error| / RMS(tensor)
    std::string fallback;        // non-empty: why the requested type was not used
};

struct ConvertReport {
    ModelConfig cfg;
    std::string config_source;  // where the configuration came from ("defaults" when none)
    std::vector<std::string> warnings;
    std::vector<ConvertedTensor> tensors;  // from the source, in file order
    std::vector<std::string> dropped;      // source keys
    std::map<std::string, int> dropped_groups;
    size_t n_precomputed = 0;
    size_t n_exact_embd_rows = 0;  // rows of pre.tok_embd_rows (0: none)
    int64_t n_params = 0;   // elements of all tensors in the file
    uint64_t bytes = 0;     // size of the output file
    double seconds = 0.0;
    double peak_rss_mib = 0.0;
};

GGMLType convert_type_from_name(const std::string& name);  // f32 f16 bf16 q8_0 q4_0; throws naming the text

// Sets opt.preset and appends the preset's patterns after opt.tensor_types (so the user's win); its --type and
// --embed-type replace opt's unless the user gave them. Throws naming an unknown preset.
void apply_quant_preset(ConvertOptions& opt, const std::string& name, bool type_given, bool embed_type_given);

// Runs the pipeline, one function per step above (converter/convert.cpp). The run's messages (where the config
// came from, the mode, tied aliases, warnings) go to `log` unless opt.quiet; the progress bars go to stderr when
// opt.progress. The tables and the summary are the caller's to print from the report (tools/convert.cpp does).
ConvertReport convert_checkpoint(const ConvertOptions& opt, std::FILE* log);

}  // namespace tp
