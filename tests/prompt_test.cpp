// Prompt construction exactly as FLOWER builds it (spec section 2, "Text prompt"), against known answers made by the
// Python reference (tests/reference/make_prompt_golden.py: Python's own str.strip / str.split, and token ids from
// Hugging Face tokenizers) in tests/data/prompt_golden.json. The policy-level checks (the prompt reaches the model
// through the C++ API, the C API and the CLI) are in policy_test.cpp.
#include <gtest/gtest.h>

#include <set>

#include <nlohmann/json.hpp>

#include "converter/tokenizer_import.h"
#include "base/error.h"
#include "runtime/prompt.h"
#include "runtime/tokenizer.h"
#include "runtime/unicode_tables.h"
#include "tests/test_util.h"

namespace {

using json = nlohmann::json;

const json& golden() {
    static const json j = json::parse(tp_test::read_file(tp_test::source_dir() + "/tests/data/prompt_golden.json"));
    return j;
}

const tp::Tokenizer& florence() {
    static const tp::TokenizerData d =
        tp::import_florence_tokenizer(tp_test::source_dir() + "/tests/data/florence2/tokenizer.json", 51290);
    static const tp::Tokenizer t(d);
    return t;
}

std::string utf8(uint32_t cp) {
    std::string s;
    tp::unicode::append_utf8(s, cp);
    return s;
}

TEST(Prompt, WhitespaceClassIsPythonsStrIsspace) {
    const auto list = golden().at("python_whitespace").get<std::vector<uint32_t>>();
    ASSERT_GE(list.size(), 25u);
    const std::set<uint32_t> py(list.begin(), list.end());
    int mismatches = 0;
    for (uint32_t cp = 0; cp <= 0x10FFFF; ++cp)
        if (tp::is_python_whitespace(cp) != (py.count(cp) > 0) && ++mismatches <= 10)
            ADD_FAILURE() << "U+" << std::hex << cp << ": Python str.isspace() says " << (py.count(cp) > 0);
    EXPECT_EQ(mismatches, 0);
    // python_strip removes each of them at both ends, alone and repeated, and keeps them inside.
    for (uint32_t cp : list) {
        const std::string w = utf8(cp);
        EXPECT_EQ(tp::python_strip(w + w + "a" + w + "b" + w), "a" + w + "b") << "U+" << std::hex << cp;
        EXPECT_EQ(tp::python_strip(w), "") << "U+" << std::hex << cp;
    }
}

TEST(Prompt, MatchesThePythonReferenceAndHuggingFaceIds) {
    const json& g = golden();
    const std::string tmpl = g.at("prompt_template");
    ASSERT_GE(g.at("cases").size(), 30u);
    std::set<std::string> names;
    for (const json& c : g.at("cases")) {
        const std::string name = c.at("name");
        names.insert(name);
        const std::string prompt = tp::build_prompt(tmpl, c.at("instruction").get<std::string>());
        EXPECT_EQ(prompt, c.at("prompt").get<std::string>()) << name;
        EXPECT_EQ(florence().encode(prompt, 77), c.at("ids").get<std::vector<int32_t>>()) << name;
    }
    // The cases the issue names are all there (a missing one would make this test pass vacuously).
    for (const char* n : {"newline", "crlf", "blank_lines", "leading_trailing_spaces", "leading_trailing_tabs",
                          "nbsp_ends", "nbsp_around_newline", "ideographic_space_ends", "next_line_u0085",
                          "whitespace_only", "empty", "long_multiline_truncated"})
        EXPECT_TRUE(names.count(n)) << "prompt_golden.json has no case " << n;
}

TEST(Prompt, WhitespaceOnlyInstructionIsTheEmptyInstruction) {
    const std::string tmpl = golden().at("prompt_template");
    const std::string empty = tp::build_prompt(tmpl, "");
    for (const char* ins : {" ", "\t\n", "\r\n", "\n\n\n", "\xC2\xA0", "\xE3\x80\x80 \xE2\x80\xA8", "\x1C\x1F"})
        EXPECT_EQ(tp::build_prompt(tmpl, ins), empty) << json(ins).dump();
    EXPECT_EQ(empty, "Agent Type: 1-arm Franka Panda, Action Space: Delta End-Effector,  Task Instruction:");
}

TEST(Prompt, NormalisationFollowsPythonLineByLine) {
    EXPECT_EQ(tp::normalize_prompt("a\nb"), "a b");
    EXPECT_EQ(tp::normalize_prompt("a\n\n\nb"), "a   b");  // an empty piece still adds its separator
    EXPECT_EQ(tp::normalize_prompt("a \r\n b"), "a b");
    EXPECT_EQ(tp::normalize_prompt("a\rb"), "a\rb");      // only "\n" splits
    EXPECT_EQ(tp::normalize_prompt("a\tb"), "a\tb");      // a tab inside a line stays
    EXPECT_EQ(tp::normalize_prompt("\n\na\n\n"), "a");
    EXPECT_EQ(tp::normalize_prompt(""), "");
    // Bytes that are not valid UTF-8 are never whitespace: a lone 0xA0 (not U+00A0), a truncated U+00A0 lead byte,
    // an overlong encoding of a space.
    EXPECT_EQ(tp::python_strip("\xA0x\xA0"), "\xA0x\xA0");
    EXPECT_EQ(tp::python_strip(" x\xC2"), "x\xC2");
    EXPECT_EQ(tp::python_strip("\xC0\xA0x"), "\xC0\xA0x");
    // U+200B and U+FEFF look like spaces but are not str.isspace(); JavaScript's trim() would remove U+FEFF.
    EXPECT_EQ(tp::python_strip("\xEF\xBB\xBFx\xE2\x80\x8B"), "\xEF\xBB\xBFx\xE2\x80\x8B");
}

TEST(Prompt, TemplateWithoutPlaceholderIsAnError) {
    try {
        tp::build_prompt("no placeholder here", "x");
        ADD_FAILURE() << "accepted a template without {instruction}";
    } catch (const tp::Error& e) {
        EXPECT_NE(std::string(e.what()).find("{instruction}"), std::string::npos) << e.what();
    }
    // Braces in the instruction are text, not a second placeholder.
    EXPECT_EQ(tp::build_prompt("T: {instruction}", "{instruction} {x}"), "T: {instruction} {x}");
}

}  // namespace
