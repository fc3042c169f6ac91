// Whole-file reads of small text inputs (JSON scenes, motion models, action chunks), and CSV fields.
#pragma once
#include <string>

namespace tp {

// The file's bytes. Throws tp::Error "<what> <path>: cannot open" (or ": read error").
std::string read_text_file(const std::string& path, const std::string& what);

// One CSV field as RFC 4180 writes it: quoted (inner quotes doubled) when it holds a comma, a quote or a newline.
inline std::string csv_field(const std::string& x) {
    if (x.find_first_of(",\"\n") == std::string::npos) return x;
    std::string q = "\"";
    for (char c : x) q += c == '"' ? std::string("\"\"") : std::string(1, c);
    return q + "\"";
}

}  // namespace tp
