// Tables that depend only on weights, computed once at conversion with the runtime's own f32 code (so a table and
// the run-time computation it replaces agree to the last bit). See docs/gguf-layout.md "Precomputed tables".
#pragma once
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

}  // namespace tp
