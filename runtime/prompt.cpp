#include "runtime/prompt.h"

#include <vector>

#include "base/error.h"
#include "runtime/model.h"
#include "runtime/unicode_tables.h"

namespace tp {

bool is_python_whitespace(uint32_t cp) {
    // CPython's _Py_ascii_whitespace plus Py_UNICODE_ISSPACE (bidirectional class WS, B or S, or category Zs);
    // the list is pinned against Python itself in tests/data/prompt_golden.json (python_whitespace).
    if (cp < 0x80) return (cp >= 0x09 && cp <= 0x0D) || (cp >= 0x1C && cp <= 0x20);
    switch (cp) {
        case 0x85: case 0xA0: case 0x1680: case 0x2028: case 0x2029: case 0x202F: case 0x205F: case 0x3000:
            return true;
        default:
            return cp >= 0x2000 && cp <= 0x200A;
    }
}

std::string python_strip(const std::string& s) {
    // Walk forward over code points; remember the end of the last non-whitespace one.
    size_t begin = s.size(), end = 0;
    for (size_t i = 0, len = 0; i < s.size(); i += len) {
        const uint32_t cp = unicode::decode_utf8(s, i, s.size(), len);
        if (cp != unicode::kInvalidCodepoint && is_python_whitespace(cp)) continue;
        if (begin == s.size()) begin = i;
        end = i + len;
    }
    return begin < end ? s.substr(begin, end - begin) : std::string();
}

std::string normalize_prompt(const std::string& text) {
    const std::string whole = python_strip(text);
    std::string out;
    size_t start = 0;
    for (;;) {
        const size_t nl = whole.find('\n', start);  // '\n' never occurs inside a UTF-8 multi-byte sequence
        if (start > 0) out += ' ';
        out += python_strip(whole.substr(start, nl == std::string::npos ? std::string::npos : nl - start));
        if (nl == std::string::npos) break;
        start = nl + 1;
    }
    return out;
}

std::string build_prompt(const std::string& prompt_template, const std::string& instruction) {
    const std::string key = "{instruction}";
    const size_t at = prompt_template.find(key);
    if (at == std::string::npos) fail("prompt template has no {instruction} placeholder: ", prompt_template);
    std::string p = prompt_template;
    p.replace(at, key.size(), instruction);
    return normalize_prompt(p);
}

std::string build_prompt(const Model& m, const std::string& instruction) {
    return build_prompt(m.prompt_template(), instruction);
}

}  // namespace tp
