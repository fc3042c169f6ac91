// Tables that depend only on weights, computed once at conversion with the runtime's own f32 code (so a table and
// the run-time computation it replaces agree to the last bit). See docs/gguf-layout.md "Precomputed tables".
#pragma once
#include <cstdint>
#include <functional>
#include <string>
#include <vector>

#include "formats/gguf.h"
#include "runtime/config.h"

namespace tp {

// get_f32(gguf_name) returns the tensor's values as f32 (PyTorch row-major order) or an empty vector when the
// tensor is absent. Adds the pre.* tensors and thinkproprio.precomputed.t_grid to w.
void add_precomputed_tables(const ModelConfig& cfg,
                            const std::function<std::vector<float>(const std::string&)>& get_f32,
                            GGUFWriter& w);

// Exact embedding rows (docs/gguf-layout.md): the ids whose word-embedding rows the file holds again in f32, so the
// prompt's and the proprio tokens' rows (the selector's guide rows, the encoder's input) are the checkpoint's values
// while t.tok_embd is stored compressed: ids 0 .. n_first - 1 (byte-level BPE numbers its tokens roughly by
// frequency), the prompt template's ids, the proprio bins' ids V - 1 - b (ThinkProprio mode) and <Flow>; sorted,
// unique, each in [0, vocab_rows).
std::vector<int64_t> exact_embedding_row_ids(const ModelConfig& cfg, int n_first,
                                             const std::vector<int32_t>& template_ids, int64_t flow_id);
// Adds thinkproprio.precomputed.embd_row_ids and pre.tok_embd_rows [ids, D]: row i = row ids[i] of `embd`, the
// embedding's f32 values [vocab_rows, D].
void add_exact_embedding_rows(const ModelConfig& cfg, const std::vector<int64_t>& ids, const std::vector<float>& embd,
                              GGUFWriter& w);

}  // namespace tp
