// Whole-file reads of small text inputs (JSON scenes, motion models, action chunks).
#pragma once
#include <string>

namespace tp {

// The file's bytes. Throws tp::Error "<what> <path>: cannot open" (or ": read error").
std::string read_text_file(const std::string& path, const std::string& what);

}  // namespace tp
