// Imports a Hugging Face tokenizer.json (byte-level BPE, as Florence-2-large ships it) and appends what
// Florence2Processor and FLOWER add: the 1024 Florence task / location tokens (ids 50265..51288, spec 1.5) and
// FLOWER's <Flow> (51289), giving the 51290-entry vocabulary of the checkpoints.
#pragma once
#include <string>

#include "runtime/tokenizer.h"

namespace tp {

// Throws tp::Error naming the path (missing file, bad JSON, unsupported model type, wrong vocabulary size).
TokenizerData import_florence_tokenizer(const std::string& tokenizer_json_path, int vocab_rows);

}  // namespace tp
