// Code-point classes for the byte-level BPE pre-tokenizer (runtime/tokenizer.cpp). The tables in
// unicode_tables.cpp are generated from Hugging Face tokenizers by tests/reference/tokenizer/make_unicode_tables.mjs,
// so they follow Oniguruma's \p{L}, \p{N} and \s (White_Space) exactly as the library applies them.
#pragma once
#include <cstddef>
#include <cstdint>
#include <string>

namespace tp {
namespace unicode {

struct CodepointRange {
    uint32_t lo, hi;  // inclusive
};

extern const CodepointRange kLetterRanges[];
extern const size_t kLetterRanges_count;
extern const CodepointRange kNumberRanges[];
extern const size_t kNumberRanges_count;
extern const CodepointRange kSpaceRanges[];
extern const size_t kSpaceRanges_count;

bool is_letter(uint32_t cp);      // \p{L}
bool is_number(uint32_t cp);      // \p{N}
bool is_whitespace(uint32_t cp);  // \s = White_Space (also Rust's char::is_whitespace)

// Decodes the code point at s[i] (i < end) and sets len to its byte length. An invalid, overlong or truncated
// sequence gives kInvalidCodepoint with len 1 (the tokenizer treats such a byte as one "other" unit).
constexpr uint32_t kInvalidCodepoint = 0xFFFFFFFFu;
uint32_t decode_utf8(const std::string& s, size_t i, size_t end, size_t& len);
void append_utf8(std::string& out, uint32_t cp);  // cp <= 0x10FFFF

}  // namespace unicode
}  // namespace tp
