// What `convert` may write to: never one of its inputs (also through symbolic or hard links: the checkpoint would be
// replaced by the GGUF), never a folder, and an existing file only when it is a GGUF (a previous conversion) or
// with --force. Checked before the (long) conversion starts.
#pragma once
#include <string>
#include <utility>
#include <vector>

namespace tp {

// inputs: (what, path) pairs, e.g. ("checkpoint", "model.ckpt"), ("--config", "c.json"); absent files are skipped.
// Throws tp::Error naming the argument and both paths.
void check_convert_output(const std::string& output, const std::vector<std::pair<std::string, std::string>>& inputs,
                          bool force);

}  // namespace tp
