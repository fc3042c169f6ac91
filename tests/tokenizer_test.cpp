// The Florence-2 tokenizer against Hugging Face tokenizers' own ids (tests/data/tokenizer_golden.json, made by
// tests/reference/tokenizer/make_tokenizer_golden.mjs), the GGUF metadata round trip, and the error paths.
#include <gtest/gtest.h>

#include <algorithm>
#include <functional>

#include <nlohmann/json.hpp>

#include "base/error.h"
#include "converter/tokenizer_import.h"
#include "formats/gguf.h"
#include "runtime/tokenizer.h"
#include "runtime/unicode_tables.h"
#include "tests/test_util.h"

namespace {

using json = nlohmann::json;

std::string florence_json() { return tp_test::source_dir() + "/tests/data/florence2/tokenizer.json"; }

const tp::TokenizerData& florence_data() {
    static const tp::TokenizerData d = tp::import_florence_tokenizer(florence_json(), 51290);
    return d;
}
const tp::Tokenizer& florence() {
    static const tp::Tokenizer t(florence_data());
    return t;
}

struct GoldenCase {
    std::string text, kind;
    int max_length;
    std::vector<int32_t> ids;
};
const std::vector<GoldenCase>& golden() {
    static const std::vector<GoldenCase> cases = [] {
        json j = json::parse(tp_test::read_file(tp_test::source_dir() + "/tests/data/tokenizer_golden.json"));
        std::vector<GoldenCase> v;
        for (const json& c : j.at("cases"))
            v.push_back({c.at("text").get<std::string>(), c.at("kind").get<std::string>(), c.at("max_length").get<int>(),
                         c.at("ids").get<std::vector<int32_t>>()});
        return v;
    }();
    return cases;
}

std::string show(const std::vector<int32_t>& ids) {
    std::string s = "[";
    for (size_t i = 0; i < ids.size(); ++i) s += (i ? "," : "") + std::to_string(ids[i]);
    return s + "]";
}

template <typename F>
std::string error_of(F&& f) {
    try {
        f();
    } catch (const tp::Error& e) {
        return e.what();
    }
    return "(no tp::Error thrown)";
}

// A small tokenizer.json in the Florence layout: 256 byte symbols (BART-style permuted ids: specials first), a few
// merges, the base specials. `mutate` edits it before it is written.
std::string write_small_json(const std::string& dir, const std::string& name,
                             const std::function<void(json&)>& mutate = {}) {
    json j;
    j["version"] = "1.0";
    j["truncation"] = nullptr;
    j["padding"] = nullptr;
    j["normalizer"] = nullptr;
    j["pre_tokenizer"] = {{"type", "ByteLevel"}, {"add_prefix_space", false}, {"trim_offsets", true}};
    j["post_processor"] = {{"type", "RobertaProcessing"}, {"sep", {"</s>", 2}}, {"cls", {"<s>", 0}},
                           {"trim_offsets", true}, {"add_prefix_space", false}};
    j["decoder"] = {{"type", "ByteLevel"}, {"add_prefix_space", true}, {"trim_offsets", true}, {"use_regex", true}};
    json vocab = json::object();
    vocab["<s>"] = 0;
    vocab["<pad>"] = 1;
    vocab["</s>"] = 2;
    vocab["<unk>"] = 3;
    int id = 4;
    // Byte symbols in reverse byte order (a permutation, so nothing can rely on GPT-2's id = byte layout).
    uint32_t cps[256];
    int n = 0;
    for (int b = 0; b < 256; ++b) {
        bool printable = (b >= 0x21 && b <= 0x7E) || (b >= 0xA1 && b <= 0xAC) || (b >= 0xAE && b <= 0xFF);
        cps[b] = printable ? static_cast<uint32_t>(b) : static_cast<uint32_t>(256 + n++);
    }
    auto utf8 = [](uint32_t cp) {
        std::string s;
        if (cp < 0x80) s += static_cast<char>(cp);
        else {
            s += static_cast<char>(0xC0 | (cp >> 6));
            s += static_cast<char>(0x80 | (cp & 0x3F));
        }
        return s;
    };
    for (int b = 255; b >= 0; --b) vocab[utf8(cps[b])] = id++;
    json merges = json::array();
    for (auto m : {std::pair<std::string, std::string>{"a", "a"}, {"aa", "a"}, {"Ġ", "a"}, {"b", "c"}, {"a", "bc"},
                   {"Ġ", "abc"}})
        merges.push_back(m.first + " " + m.second);
    for (const char* t : {"aa", "aaa", "Ġa", "bc", "abc", "Ġabc"}) vocab[t] = id++;
    vocab["<mask>"] = id++;
    j["model"] = {{"type", "BPE"}, {"dropout", nullptr}, {"unk_token", nullptr}, {"continuing_subword_prefix", ""},
                  {"end_of_word_suffix", ""}, {"fuse_unk", false}, {"vocab", vocab}, {"merges", merges}};
    json added = json::array();
    for (auto [content, tid] : std::vector<std::pair<std::string, int>>{{"<s>", 0}, {"<pad>", 1}, {"</s>", 2},
                                                                         {"<unk>", 3}, {"<mask>", id - 1}})
        added.push_back({{"id", tid}, {"special", true}, {"content", content}, {"single_word", false},
                         {"lstrip", content == "<mask>"}, {"rstrip", false}, {"normalized", true}});
    j["added_tokens"] = added;
    if (mutate) mutate(j);
    std::string path = dir + "/" + name;
    tp_test::write_file(path, j.dump());
    return path;
}
int small_vocab() { return 4 + 256 + 6 + 1; }

}  // namespace

// ------------------------------------------------------------------------------------------------ vocabulary
TEST(TokenizerImport, FlorenceVocabularyLayout) {
    const tp::TokenizerData& d = florence_data();
    ASSERT_EQ(d.tokens.size(), 51290u);
    ASSERT_EQ(d.token_types.size(), 51290u);
    EXPECT_EQ(d.merges.size(), 50000u);
    EXPECT_EQ(d.bos_id, 0u);
    EXPECT_EQ(d.pad_id, 1u);
    EXPECT_EQ(d.eos_id, 2u);
    EXPECT_EQ(d.unk_id, 3u);
    EXPECT_EQ(d.tokens[50264], "<mask>");
    EXPECT_EQ(d.tokens[50265], "<od>");
    EXPECT_EQ(d.tokens[50268], "</ocr>");
    EXPECT_EQ(d.tokens[50269], "<loc_0>");
    EXPECT_EQ(d.tokens[51268], "<loc_999>");
    EXPECT_EQ(d.tokens[51269], "<cap>");
    EXPECT_EQ(d.tokens[51282], "<region_to_desciption>");
    EXPECT_EQ(d.tokens[51288], "<and>");
    EXPECT_EQ(d.tokens[51289], "<Flow>");
    for (int id : {0, 1, 2, 3, 50264}) EXPECT_EQ(d.token_types[id], 3) << id;
    for (int id = 50265; id < 51290; ++id) ASSERT_EQ(d.token_types[id], 4) << id;
    for (int id : {4, 5, 1000, 50263}) EXPECT_EQ(d.token_types[id], 1) << id;
    EXPECT_EQ(d.token_flags[50264], tp::TokenizerData::kLstrip | tp::TokenizerData::kNormalized);
    EXPECT_EQ(d.token_flags[0], tp::TokenizerData::kNormalized);
    EXPECT_EQ(d.token_flags[50269], 0);
    EXPECT_EQ(d.token_flags[5], 0);

    const tp::Tokenizer& t = florence();
    EXPECT_EQ(t.vocab_size(), 51290u);
    EXPECT_EQ(t.token_id("<Flow>"), 51289);
    EXPECT_EQ(t.token_id("<loc_5>"), 50274);
    EXPECT_EQ(t.token_id("Ġthe"), 5);
    EXPECT_EQ(t.token_id("no such token"), -1);

    // Without <Flow>: the 51289 rows of Florence-2 itself.
    tp::TokenizerData d2 = tp::import_florence_tokenizer(florence_json(), 51289);
    EXPECT_EQ(d2.tokens.size(), 51289u);
    EXPECT_EQ(d2.tokens.back(), "<and>");
}

TEST(TokenizerImport, WrongVocabRows) {
    std::string e = error_of([] { tp::import_florence_tokenizer(florence_json(), 51300); });
    EXPECT_NE(e.find(florence_json()), std::string::npos) << e;
    EXPECT_NE(e.find("51300"), std::string::npos) << e;
    e = error_of([] { tp::import_florence_tokenizer(florence_json(), 50265); });
    EXPECT_NE(e.find("embedding rows"), std::string::npos) << e;
}

// ------------------------------------------------------------------------------------------------ golden ids
TEST(Tokenizer, GoldenIdsFromHuggingFaceTokenizers) {
    const auto& cases = golden();
    ASSERT_GE(cases.size(), 300u);
    size_t bad = 0, truncated = 0, prompts = 0;
    for (const GoldenCase& c : cases) {
        std::vector<int32_t> got = florence().encode(c.text, c.max_length);
        if (c.max_length > 0) ++truncated;
        if (c.kind == "flower_prompt") ++prompts;
        if (got != c.ids) {
            ++bad;
            ADD_FAILURE() << "text " << json(c.text).dump() << " max_length " << c.max_length << "\n  want "
                          << show(c.ids) << "\n  got  " << show(got);
        }
    }
    EXPECT_EQ(bad, 0u);
    EXPECT_GT(truncated, 100u);
    EXPECT_GT(prompts, 100u);
}

TEST(Tokenizer, FlowerPromptExample) {
    // FLOWER's prompt for a CALVIN instruction (spec 2), as the Python side tokenizes it.
    std::string p = "Agent Type: 1-arm Franka Panda, Action Space: Delta End-Effector,  Task Instruction: "
                    "push the red block to the left";
    std::vector<int32_t> ids = florence().encode(p, 77);
    bool found = false;
    for (const GoldenCase& c : golden())
        if (c.text == p && c.max_length == 77) {
            EXPECT_EQ(ids, c.ids);
            found = true;
        }
    EXPECT_TRUE(found);
    EXPECT_EQ(ids.front(), 0);
    EXPECT_EQ(ids.back(), 2);
    EXPECT_LE(ids.size(), 77u);
}

TEST(Tokenizer, Truncation) {
    std::string s;
    for (int i = 0; i < 100; ++i) s += "push the red block ";
    std::vector<int32_t> full = florence().encode(s, 0);
    std::vector<int32_t> t = florence().encode(s, 77);
    ASSERT_EQ(t.size(), 77u);
    EXPECT_EQ(t.back(), 2);
    EXPECT_TRUE(std::equal(t.begin(), t.end() - 1, full.begin()));
    EXPECT_EQ(florence().encode(s, 2), (std::vector<int32_t>{0, 2}));
    EXPECT_EQ(florence().encode("", 0), (std::vector<int32_t>{0, 2}));
    EXPECT_EQ(florence().encode("a", 77), florence().encode("a", 0));
    EXPECT_THROW(florence().encode(s, 1), tp::Error);
    EXPECT_THROW(florence().encode(s, -1), tp::Error);
    std::vector<int32_t> ns = florence().encode_no_specials("hello world");
    std::vector<int32_t> ws = florence().encode("hello world", 0);
    EXPECT_EQ(std::vector<int32_t>(ws.begin() + 1, ws.end() - 1), ns);
}

// ------------------------------------------------------------------------------------------------ decode
TEST(Tokenizer, DecodeRoundTrip) {
    size_t checked = 0;
    for (const GoldenCase& c : golden()) {
        if (c.max_length != 0) continue;
        bool has_added = false;
        for (size_t i = 1; i + 1 < c.ids.size(); ++i)
            if (florence_data().token_types[c.ids[i]] != 1) has_added = true;
        if (has_added) continue;
        EXPECT_EQ(florence().decode(florence().encode(c.text, 0)), c.text) << json(c.text).dump();
        ++checked;
    }
    EXPECT_GT(checked, 250u);
    // Added tokens come back as their text; <s> </s> <pad> are left out.
    EXPECT_EQ(florence().decode(florence().encode("box<loc_1><loc_2> and <Flow>", 0)), "box<loc_1><loc_2> and <Flow>");
    EXPECT_EQ(florence().decode({0, 1, 2}), "");
    // Bytes that are not UTF-8 still go through byte-level BPE and come back unchanged.
    std::string raw = "a\xff\xfe b\xc3 \xe2\x82 end\x80";
    EXPECT_EQ(florence().decode(florence().encode(raw, 0)), raw);
    EXPECT_THROW(florence().decode({51290}), tp::Error);
    EXPECT_THROW(florence().decode({-1}), tp::Error);
}

// ------------------------------------------------------------------------------------------------ GGUF metadata
TEST(Tokenizer, GgufRoundTrip) {
    std::string dir = tp_test::temp_dir("tokenizer");
    std::string path = dir + "/tok.gguf";
    {
        tp::GGUFWriter w;
        w.set("general.architecture", tp::GGUFValue::str("thinkproprio"));
        florence_data().write_gguf(w);
        w.write(path);
    }
    tp::GGUFReader r(path);
    EXPECT_EQ(r.get_string("tokenizer.ggml.model"), "gpt2");
    EXPECT_EQ(r.get("tokenizer.ggml.bos_token_id").type, tp::GGUFType::UINT32);
    EXPECT_EQ(r.get("tokenizer.ggml.token_type").array_type, tp::GGUFType::INT32);
    tp::TokenizerData d = tp::TokenizerData::from_gguf(r);
    const tp::TokenizerData& o = florence_data();
    EXPECT_EQ(d.tokens, o.tokens);
    EXPECT_EQ(d.token_types, o.token_types);
    EXPECT_EQ(d.merges, o.merges);
    EXPECT_EQ(d.token_flags, o.token_flags);
    EXPECT_EQ(d.bos_id, o.bos_id);
    EXPECT_EQ(d.eos_id, o.eos_id);
    EXPECT_EQ(d.pad_id, o.pad_id);
    EXPECT_EQ(d.unk_id, o.unk_id);
    tp::Tokenizer t(d);
    size_t n = 0;
    for (const GoldenCase& c : golden())
        if (n++ % 5 == 0) {
            EXPECT_EQ(t.encode(c.text, c.max_length), c.ids) << json(c.text).dump();
        }
}

TEST(Tokenizer, GgufErrorsNameFileAndKey) {
    std::string dir = tp_test::temp_dir("tokenizer-bad");
    auto write = [&](const std::string& name, const std::function<void(tp::GGUFWriter&)>& edit) {
        tp::GGUFWriter w;
        florence_data().write_gguf(w);
        edit(w);
        std::string p = dir + "/" + name;
        w.write(p);
        return p;
    };
    std::string p1 = write("model.gguf", [](tp::GGUFWriter& w) { w.set("tokenizer.ggml.model", tp::GGUFValue::str("llama")); });
    std::string e = error_of([&] { tp::TokenizerData::from_gguf(tp::GGUFReader(p1)); });
    EXPECT_NE(e.find(p1), std::string::npos) << e;
    EXPECT_NE(e.find("tokenizer.ggml.model"), std::string::npos) << e;

    std::string p2 = write("types.gguf", [](tp::GGUFWriter& w) {
        w.set("tokenizer.ggml.token_type", tp::GGUFValue::arr_i32({1, 1, 1}));
    });
    e = error_of([&] { tp::TokenizerData::from_gguf(tp::GGUFReader(p2)); });
    EXPECT_NE(e.find(p2), std::string::npos) << e;
    EXPECT_NE(e.find("tokenizer.ggml.token_type"), std::string::npos) << e;

    std::string p3 = write("bos.gguf", [](tp::GGUFWriter& w) {
        w.set("tokenizer.ggml.bos_token_id", tp::GGUFValue::u32(99999999));
    });
    e = error_of([&] { tp::TokenizerData::from_gguf(tp::GGUFReader(p3)); });
    EXPECT_NE(e.find("tokenizer.ggml.bos_token_id"), std::string::npos) << e;

    // Regression: merges the vocabulary does not support gave an error without the file name.
    std::string p5 = write("merges.gguf", [](tp::GGUFWriter& w) {
        std::vector<std::string> m = florence_data().merges;
        m[3] = "notatoken alsonot";
        w.set("tokenizer.ggml.merges", tp::GGUFValue::arr_str(m));
    });
    e = error_of([&] { tp::Tokenizer::from_gguf(tp::GGUFReader(p5)); });
    EXPECT_NE(e.find(p5), std::string::npos) << e;
    EXPECT_NE(e.find("tokenizer.ggml"), std::string::npos) << e;
    EXPECT_NE(e.find("merge 3 \"notatoken alsonot\""), std::string::npos) << e;

    // A file without any tokenizer keys.
    std::string p4 = dir + "/none.gguf";
    {
        tp::GGUFWriter w;
        w.set("general.architecture", tp::GGUFValue::str("thinkproprio"));
        w.write(p4);
    }
    e = error_of([&] { tp::TokenizerData::from_gguf(tp::GGUFReader(p4)); });
    EXPECT_NE(e.find(p4), std::string::npos) << e;
    EXPECT_NE(e.find("tokenizer.ggml.model"), std::string::npos) << e;
}

// ------------------------------------------------------------------------------------------------ import errors
TEST(TokenizerImport, MissingFileSaysWhereItLooked) {
    std::string e = error_of([] { tp::import_florence_tokenizer("no/such/dir/tokenizer.json", 51290); });
    EXPECT_NE(e.find("no/such/dir/tokenizer.json"), std::string::npos) << e;
    EXPECT_NE(e.find("not found"), std::string::npos) << e;
    EXPECT_NE(e.find("looked for /"), std::string::npos) << e;  // the absolute path
}

TEST(TokenizerImport, BadJson) {
    std::string dir = tp_test::temp_dir("tokenizer-json");
    std::string p = dir + "/tokenizer.json";
    tp_test::write_file(p, "{\"model\": {\"type\": \"BPE\", \"vocab\": {\"a\": 0,}}");
    std::string e = error_of([&] { tp::import_florence_tokenizer(p, 51290); });
    EXPECT_NE(e.find(p), std::string::npos) << e;
    EXPECT_NE(e.find("not valid JSON"), std::string::npos) << e;
    tp_test::write_file(p, "[1, 2, 3]");
    e = error_of([&] { tp::import_florence_tokenizer(p, 51290); });
    EXPECT_NE(e.find(p), std::string::npos) << e;
}

TEST(TokenizerImport, HolesAndUnsupportedPipelines) {
    std::string dir = tp_test::temp_dir("tokenizer-holes");
    struct Case {
        const char* name;
        std::function<void(json&)> mutate;
        const char* expect;
    };
    std::vector<Case> cases = {
        {"hole.json", [](json& j) { j["model"]["vocab"]["<mask>"] = 100000; }, "without holes"},
        {"dupid.json", [](json& j) { j["model"]["vocab"]["<mask>"] = 5; }, "gives id 5"},
        {"addhole.json",
         [](json& j) { j["added_tokens"].push_back({{"id", 99999}, {"content", "<x>"}, {"special", true}}); }, "hole"},
        {"wordpiece.json", [](json& j) { j["model"]["type"] = "WordPiece"; }, "model.type"},
        {"normalizer.json", [](json& j) { j["normalizer"] = {{"type", "Lowercase"}}; }, "normalizer"},
        {"prefix.json", [](json& j) { j["pre_tokenizer"]["add_prefix_space"] = true; }, "add_prefix_space"},
        {"metaspace.json", [](json& j) { j["pre_tokenizer"] = {{"type", "Metaspace"}}; }, "ByteLevel"},
        {"post.json", [](json& j) { j["post_processor"] = {{"type", "BertProcessing"}}; }, "RobertaProcessing"},
        {"merge.json", [](json& j) { j["model"]["merges"].push_back("abc"); }, "merges[6]"},
        {"mergetype.json", [](json& j) { j["model"]["merges"].push_back(7); }, "merges[6]"},
        {"dropout.json", [](json& j) { j["model"]["dropout"] = 0.1; }, "dropout"},
        // regressions: these printed a bare JSON library exception naming neither the file nor the key
        {"typenum.json", [](json& j) { j["model"]["type"] = 3; }, "model.type must be a string, got 3"},
        {"typenull.json", [](json& j) { j["model"]["type"] = nullptr; j["model"].erase("merges"); }, "model.type is \"\""},
        {"pretype.json", [](json& j) { j["pre_tokenizer"]["type"] = 1.5; }, "pre_tokenizer.type must be a string"},
        {"posttype.json", [](json& j) { j["post_processor"]["type"] = json::array(); }, "post_processor.type"},
        // merges whose tokens the vocabulary lacks: refused at conversion, naming tokenizer.json
        {"mergevocab.json", [](json& j) { j["model"]["merges"].push_back("zz q"); }, "merge 6 \"zz q\""},
    };
    for (const Case& c : cases) {
        std::string p = write_small_json(dir, c.name, c.mutate);
        std::string e = error_of([&] { tp::import_florence_tokenizer(p, small_vocab() + 1025); });
        EXPECT_NE(e.find(p), std::string::npos) << c.name << ": " << e;
        EXPECT_NE(e.find(c.expect), std::string::npos) << c.name << ": " << e;
    }
}

TEST(TokenizerImport, MergesAsStringsOrPairs) {
    std::string dir = tp_test::temp_dir("tokenizer-merges");
    std::string a = write_small_json(dir, "strings.json");
    std::string b = write_small_json(dir, "pairs.json", [](json& j) {
        json pairs = json::array();
        for (const json& m : j["model"]["merges"]) {
            std::string s = m.get<std::string>();
            size_t sp = s.find(' ');
            pairs.push_back({s.substr(0, sp), s.substr(sp + 1)});
        }
        j["model"]["merges"] = pairs;
    });
    tp::TokenizerData da = tp::import_florence_tokenizer(a, small_vocab() + 1025);
    tp::TokenizerData db = tp::import_florence_tokenizer(b, small_vocab() + 1025);
    EXPECT_EQ(da.merges, db.merges);
    EXPECT_EQ(da.merges[4], "a bc");
    EXPECT_EQ(da.tokens, db.tokens);
    EXPECT_EQ(da.tokens.size(), static_cast<size_t>(small_vocab() + 1025));
    EXPECT_EQ(da.tokens[small_vocab()], "<od>");
    EXPECT_EQ(da.tokens.back(), "<Flow>");
}

// ------------------------------------------------------------------------------------------------ BPE details
TEST(Tokenizer, SmallVocabBpeSemantics) {
    std::string dir = tp_test::temp_dir("tokenizer-small");
    tp::Tokenizer t(tp::import_florence_tokenizer(write_small_json(dir, "t.json"), small_vocab() + 1025));
    auto ids = [&](const std::string& s) { return t.encode_no_specials(s); };
    const int aa = t.token_id("aa"), aaa = t.token_id("aaa"), a = t.token_id("a"), sp_a = t.token_id("Ġa");
    const int abc = t.token_id("abc"), sp_abc = t.token_id("Ġabc"), b = t.token_id("b"), c = t.token_id("c");
    ASSERT_GE(aa, 0);
    // "a a" (rank 0) merges left to right, then "aa a" (rank 1): aaaa -> aa aa (the pair at 0 wins, then 2).
    EXPECT_EQ(ids("aaaa"), (std::vector<int32_t>{aa, aa}));
    EXPECT_EQ(ids("aaa"), (std::vector<int32_t>{aaa}));
    EXPECT_EQ(ids("aaaaa"), (std::vector<int32_t>{aa, aaa}));
    EXPECT_EQ(ids("a"), (std::vector<int32_t>{a}));
    EXPECT_EQ(ids(" a"), (std::vector<int32_t>{sp_a}));
    // "b c" (rank 3) before "a bc" (4) before "Ġ abc" (5); "Ġ a" (2) would win first and block "Ġabc".
    EXPECT_EQ(ids("abc"), (std::vector<int32_t>{abc}));
    EXPECT_EQ(ids(" abc"), (std::vector<int32_t>{sp_a, t.token_id("bc")}));
    EXPECT_EQ(ids("cb"), (std::vector<int32_t>{c, b}));
    (void)sp_abc;
    // <mask> strips the spaces on its left (lstrip=true in tokenizer.json).
    const int mask = t.token_id("<mask>");
    EXPECT_EQ(ids("a   <mask>"), (std::vector<int32_t>{a, mask}));
    EXPECT_EQ(ids("<loc_3>  <mask>"), (std::vector<int32_t>{t.token_id("<loc_3>"), mask}));
}

TEST(Tokenizer, AddedTokenFlags) {
    // rstrip and single_word, which Florence's tokenizer.json does not use, behave as in tokenizers.
    std::string dir = tp_test::temp_dir("tokenizer-flags");
    tp::TokenizerData d = tp::import_florence_tokenizer(write_small_json(dir, "t.json"), small_vocab() + 1025);
    int32_t od = static_cast<int32_t>(small_vocab());          // <od>
    int32_t cod = static_cast<int32_t>(small_vocab()) + 1;     // </od>
    d.token_flags[od] = tp::TokenizerData::kRstrip;
    d.token_flags[cod] = tp::TokenizerData::kSingleWord;
    tp::Tokenizer t(d);
    const int32_t a = t.token_id("a"), sp = t.token_id("Ġ"), x = t.token_id("x");
    EXPECT_EQ(t.encode_no_specials("<od>   a"), (std::vector<int32_t>{od, a}));
    EXPECT_EQ(t.encode_no_specials("a </od> a"), (std::vector<int32_t>{a, sp, cod, t.token_id("Ġa")}));
    std::vector<int32_t> inside = t.encode_no_specials("x</od>x");
    EXPECT_EQ(std::count(inside.begin(), inside.end(), cod), 0) << show(inside);
    EXPECT_EQ(inside.front(), x);
}

TEST(Tokenizer, InconsistentVocabularies) {
    const tp::TokenizerData& o = florence_data();
    {
        tp::TokenizerData d = o;
        d.tokens[100] = d.tokens[101];
        std::string e = error_of([&] { tp::Tokenizer t(d); });
        EXPECT_NE(e.find("twice"), std::string::npos) << e;
    }
    {
        tp::TokenizerData d = o;
        d.merges.push_back("Ġthe nosuchtoken");
        std::string e = error_of([&] { tp::Tokenizer t(d); });
        EXPECT_NE(e.find("merge 50000"), std::string::npos) << e;
    }
    {
        tp::TokenizerData d = o;
        d.token_types.pop_back();
        EXPECT_THROW(tp::Tokenizer t(d), tp::Error);
    }
    {
        tp::TokenizerData d = o;
        for (size_t i = 0; i < d.tokens.size(); ++i)
            if (d.tokens[i] == "Ġ") d.tokens[i] = "no-space-symbol";
        std::string e = error_of([&] { tp::Tokenizer t(d); });
        EXPECT_NE(e.find("byte"), std::string::npos) << e;
    }
    {
        tp::TokenizerData d = o;
        d.eos_id = 999999;
        EXPECT_THROW(tp::Tokenizer t(d), tp::Error);
    }
}

TEST(Unicode, Classes) {
    EXPECT_TRUE(tp::unicode::is_letter('a'));
    EXPECT_TRUE(tp::unicode::is_letter(0x00E9));   // é
    EXPECT_TRUE(tp::unicode::is_letter(0x4E2D));   // 中
    EXPECT_FALSE(tp::unicode::is_letter(0x0301));  // combining acute: Mn
    EXPECT_TRUE(tp::unicode::is_number(0x0663));   // Arabic-Indic three
    EXPECT_TRUE(tp::unicode::is_number(0x216B));   // Roman numeral twelve (Nl)
    EXPECT_TRUE(tp::unicode::is_whitespace(0x0085));
    EXPECT_TRUE(tp::unicode::is_whitespace(0x3000));
    EXPECT_FALSE(tp::unicode::is_whitespace(0xFEFF));
    EXPECT_FALSE(tp::unicode::is_whitespace(0x200B));
}
