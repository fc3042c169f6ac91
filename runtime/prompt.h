// The text prompt exactly as FLOWER builds it (spec section 2, "Text prompt"): the instruction goes into the model's
// template, then, as FLOWER's generate_policy_prompt does in Python,
//     prompt = prompt.strip(); prompt = " ".join(line.strip() for line in prompt.split("\n"))
// "strip" is Python's str.strip(): it removes every code point for which str.isspace() is true (ASCII whitespace,
// U+001C..U+001F, U+0085, U+00A0, the Unicode space separators, U+2028 / U+2029), not only ASCII space. Only "\n"
// splits; "\r" of a "\r\n" is stripped as whitespace at a piece's end; an empty piece (a blank line) still adds its
// separator, so "a\n\nb" becomes "a  b" as in Python. The CLI, the C API and every tool reach the tokenizer through
// build_prompt (policy_predict calls it), so there is one implementation.
#pragma once
#include <cstdint>
#include <string>

namespace tp {

class Model;

// Python's str.isspace() for one code point.
bool is_python_whitespace(uint32_t cp);

// Python's str.strip() with no argument, on UTF-8 text. Bytes that are not valid UTF-8 are never whitespace.
std::string python_strip(const std::string& utf8);

// FLOWER's normalisation of a whole prompt: strip, split on "\n", strip each piece, join with " ".
std::string normalize_prompt(const std::string& utf8);

// The prompt for an instruction: `prompt_template` has one "{instruction}" placeholder (the first is replaced).
std::string build_prompt(const std::string& prompt_template, const std::string& instruction);
std::string build_prompt(const Model& m, const std::string& instruction);  // the template from the model metadata

}  // namespace tp
