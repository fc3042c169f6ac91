#include "converter/tokenizer_import.h"

#include <filesystem>
#include <fstream>
#include <sstream>
#include <unordered_map>

#include <nlohmann/json.hpp>

#include "base/error.h"

namespace tp {

namespace {

using json = nlohmann::json;

// Florence2Processor's additional special tokens, in its order (spec 1.5): ids 50265..51288 after the base vocab.
std::vector<std::string> florence_added_tokens() {
    std::vector<std::string> t = {"<od>", "</od>", "<ocr>", "</ocr>"};
    for (int i = 0; i < 1000; ++i) t.push_back("<loc_" + std::to_string(i) + ">");
    for (const char* s : {"<cap>", "</cap>", "<ncap>", "</ncap>", "<dcap>", "</dcap>", "<grounding>", "</grounding>",
                          "<seg>", "</seg>", "<sep>", "<region_cap>", "</region_cap>", "<region_to_desciption>",
                          "</region_to_desciption>", "<proposal>", "</proposal>", "<poly>", "</poly>", "<and>"})
        t.push_back(s);
    return t;
}
const char* const kFlowToken = "<Flow>";

std::string short_json(const json& v) {
    std::string s = v.dump();
    if (s.size() > 80) s = s.substr(0, 77) + "...";
    return s;
}

// A field that must be absent / null or equal to one of the accepted values.
bool is_null_or(const json& obj, const char* key, const json& accepted) {
    auto it = obj.find(key);
    return it == obj.end() || it->is_null() || *it == accepted;
}

bool get_bool(const json& obj, const char* key, bool dflt, const std::string& path, const std::string& where) {
    auto it = obj.find(key);
    if (it == obj.end() || it->is_null()) return dflt;
    if (!it->is_boolean()) fail(path, ": ", where, ".", key, " must be a boolean, got ", short_json(*it));
    return it->get<bool>();
}

// A string field: "" when absent or null; anything else but a string is an error naming the key.
std::string get_string(const json& obj, const char* key, const std::string& path, const std::string& where) {
    auto it = obj.find(key);
    if (it == obj.end() || it->is_null()) return std::string();
    if (!it->is_string()) fail(path, ": ", where, ".", key, " must be a string, got ", short_json(*it));
    return it->get<std::string>();
}

// ["<s>", 0] of RobertaProcessing's cls / sep.
uint32_t special_pair(const json& pp, const char* key, const std::string& path) {
    auto it = pp.find(key);
    if (it == pp.end() || !it->is_array() || it->size() != 2 || !(*it)[0].is_string() ||
        !(*it)[1].is_number_unsigned())
        fail(path, ": post_processor.", key, " must be [token, id], got ",
             it == pp.end() ? std::string("nothing") : short_json(*it));
    return (*it)[1].get<uint32_t>();
}

// The whole import; import_florence_tokenizer names the file in what this does not name itself.
TokenizerData import_florence_tokenizer_json(const std::string& path, int vocab_rows) {
    namespace fs = std::filesystem;
    std::error_code ec;
    if (!fs::is_regular_file(path, ec)) {
        fs::path abs = fs::absolute(path, ec);
        fail("tokenizer.json not found: ", path, " (looked for ", abs.string(),
             "; the Florence-2 tokenizer.json of microsoft/Florence-2-large is expected there)");
    }
    std::ifstream in(path, std::ios::binary);
    if (!in) fail("cannot open tokenizer.json ", path);
    std::stringstream ss;
    ss << in.rdbuf();

    json j;
    try {
        j = json::parse(ss.str());
    } catch (const json::exception& e) {
        fail(path, ": not valid JSON: ", e.what());
    }
    if (!j.is_object()) fail(path, ": not a tokenizer.json (top level is not an object)");

    // ---- model: byte-level BPE without the options we do not implement
    auto mit = j.find("model");
    if (mit == j.end() || !mit->is_object()) fail(path, ": no \"model\" object");
    const json& model = *mit;
    const bool has_type = model.contains("type") && !model["type"].is_null();
    std::string type = get_string(model, "type", path, "model");
    if (!has_type && model.contains("merges")) type = "BPE";  // very old files have no "type"
    if (type != "BPE") fail(path, ": model.type is \"", type, "\"; only byte-level \"BPE\" is supported");
    if (!is_null_or(model, "dropout", json(0.0)) && !is_null_or(model, "dropout", json(0)))
        fail(path, ": model.dropout ", short_json(model["dropout"]), " is not supported (inference needs none)");
    if (!is_null_or(model, "continuing_subword_prefix", json("")) || !is_null_or(model, "end_of_word_suffix", json("")))
        fail(path, ": model.continuing_subword_prefix / end_of_word_suffix are not supported");
    if (get_bool(model, "byte_fallback", false, path, "model") || get_bool(model, "ignore_merges", false, path, "model"))
        fail(path, ": model.byte_fallback / ignore_merges are not supported");

    // ---- the pipeline around the model must be the Florence / BART one
    if (j.contains("normalizer") && !j["normalizer"].is_null())
        fail(path, ": normalizer ", short_json(j["normalizer"]), " is not supported (Florence-2 has none)");
    {
        auto it = j.find("pre_tokenizer");
        if (it == j.end() || !it->is_object() || get_string(*it, "type", path, "pre_tokenizer") != "ByteLevel")
            fail(path, ": pre_tokenizer must be ByteLevel, got ",
                 it == j.end() ? std::string("nothing") : short_json(*it));
        if (get_bool(*it, "add_prefix_space", false, path, "pre_tokenizer"))
            fail(path, ": pre_tokenizer.add_prefix_space=true is not supported");
        if (!get_bool(*it, "use_regex", true, path, "pre_tokenizer"))
            fail(path, ": pre_tokenizer.use_regex=false is not supported");
    }
    TokenizerData d;
    {
        auto it = j.find("post_processor");
        if (it == j.end() || !it->is_object() ||
            get_string(*it, "type", path, "post_processor") != "RobertaProcessing")
            fail(path, ": post_processor must be RobertaProcessing, got ",
                 it == j.end() ? std::string("nothing") : short_json(*it));
        if (get_bool(*it, "add_prefix_space", false, path, "post_processor"))
            fail(path, ": post_processor.add_prefix_space=true is not supported");
        d.bos_id = special_pair(*it, "cls", path);
        d.eos_id = special_pair(*it, "sep", path);
    }

    // ---- vocab: tokens by id, no holes, no duplicate ids
    auto vit = model.find("vocab");
    if (vit == model.end() || !vit->is_object() || vit->empty()) fail(path, ": model.vocab must be a non-empty object");
    const size_t n_vocab = vit->size();
    d.tokens.assign(n_vocab, std::string());
    std::vector<bool> seen(n_vocab, false);
    for (auto it = vit->begin(); it != vit->end(); ++it) {
        if (!it.value().is_number_unsigned())
            fail(path, ": model.vocab[\"", it.key(), "\"] is not a non-negative integer id");
        uint64_t id = it.value().get<uint64_t>();
        if (id >= n_vocab)
            fail(path, ": model.vocab has ", n_vocab, " entries but token \"", it.key(), "\" has id ", id,
                 " (ids must be 0..", n_vocab - 1, " without holes)");
        if (seen[id]) fail(path, ": model.vocab gives id ", id, " to both \"", d.tokens[id], "\" and \"", it.key(), "\"");
        seen[id] = true;
        d.tokens[id] = it.key();
    }
    // (n entries, all ids < n, no id twice) means no holes.
    d.token_types.assign(n_vocab, 1);
    d.token_flags.assign(n_vocab, 0);

    // ---- added_tokens of tokenizer.json (the 5 base specials for Florence-2)
    if (j.contains("added_tokens") && !j["added_tokens"].is_null()) {
        const json& at = j["added_tokens"];
        if (!at.is_array()) fail(path, ": added_tokens must be an array");
        for (size_t k = 0; k < at.size(); ++k) {
            const json& t = at[k];
            std::string where = "added_tokens[" + std::to_string(k) + "]";
            if (!t.is_object() || !t.contains("id") || !t["id"].is_number_unsigned() || !t.contains("content") ||
                !t["content"].is_string())
                fail(path, ": ", where, " needs an integer id and a string content, got ", short_json(t));
            uint64_t id = t["id"].get<uint64_t>();
            std::string content = t["content"].get<std::string>();
            if (content.empty()) fail(path, ": ", where, " has empty content");
            if (id < d.tokens.size()) {
                if (d.tokens[id] != content)
                    fail(path, ": ", where, " \"", content, "\" has id ", id, ", which the vocab gives to \"",
                         d.tokens[id], "\"");
            } else if (id == d.tokens.size()) {
                d.tokens.push_back(content);
                d.token_types.push_back(1);
                d.token_flags.push_back(0);
            } else {
                fail(path, ": ", where, " \"", content, "\" has id ", id, " but the vocabulary has only ",
                     d.tokens.size(), " entries (hole)");
            }
            bool special = get_bool(t, "special", false, path, where);
            uint8_t f = 0;
            if (get_bool(t, "lstrip", false, path, where)) f |= TokenizerData::kLstrip;
            if (get_bool(t, "rstrip", false, path, where)) f |= TokenizerData::kRstrip;
            if (get_bool(t, "single_word", false, path, where)) f |= TokenizerData::kSingleWord;
            if (get_bool(t, "normalized", !special, path, where)) f |= TokenizerData::kNormalized;
            d.token_types[id] = special ? 3 : 4;
            d.token_flags[id] = f;
        }
    }

    // ---- merges: "a b" strings (tokenizers < 0.20) or ["a", "b"] pairs (newer)
    auto gmit = model.find("merges");
    if (gmit == model.end() || !gmit->is_array()) fail(path, ": model.merges must be an array");
    d.merges.reserve(gmit->size());
    for (size_t k = 0; k < gmit->size(); ++k) {
        const json& m = (*gmit)[k];
        std::string a, b;
        if (m.is_string()) {
            const std::string s = m.get<std::string>();
            size_t sp = s.find(' ');
            if (sp == std::string::npos || sp == 0 || sp + 1 >= s.size() || s.find(' ', sp + 1) != std::string::npos)
                fail(path, ": model.merges[", k, "] \"", s, "\" is not \"a b\"");
            a = s.substr(0, sp);
            b = s.substr(sp + 1);
        } else if (m.is_array() && m.size() == 2 && m[0].is_string() && m[1].is_string()) {
            a = m[0].get<std::string>();
            b = m[1].get<std::string>();
            if (a.empty() || b.empty() || a.find(' ') != std::string::npos || b.find(' ') != std::string::npos)
                fail(path, ": model.merges[", k, "] ", short_json(m),
                     " has an empty part or a part with a space (not representable as \"a b\")");
        } else {
            fail(path, ": model.merges[", k, "] must be \"a b\" or [\"a\", \"b\"], got ", short_json(m));
        }
        d.merges.push_back(a + " " + b);
    }

    // ---- Florence2Processor's 1024 tokens, then FLOWER's <Flow>
    std::unordered_map<std::string, size_t> index;
    index.reserve(d.tokens.size() * 2);
    for (size_t i = 0; i < d.tokens.size(); ++i) index.emplace(d.tokens[i], i);
    const size_t base = d.tokens.size();
    std::vector<std::string> extra = florence_added_tokens();
    if (vocab_rows > static_cast<int64_t>(base + extra.size())) extra.push_back(kFlowToken);
    for (const std::string& t : extra) {
        auto it = index.find(t);
        if (it != index.end())
            fail(path, ": Florence's added token ", t, " is already in the vocabulary (id ", it->second,
                 "), so the ids would not be those of spec 1.5");
        index.emplace(t, d.tokens.size());
        d.tokens.push_back(t);
        d.token_types.push_back(4);
        d.token_flags.push_back(0);  // transformers' add_special_tokens: normalized=False, no strip, not single_word
    }
    if (static_cast<int64_t>(d.tokens.size()) != vocab_rows)
        fail(path, ": ", base, " tokens + ", extra.size(), " Florence/FLOWER tokens = ", d.tokens.size(),
             " but the checkpoint has ", vocab_rows, " embedding rows (expected ", base + 1024, " or ", base + 1025,
             ")");

    auto id_of = [&](const char* tok) -> uint32_t {
        auto it = index.find(tok);
        if (it == index.end()) fail(path, ": the vocabulary has no ", tok, " token");
        return static_cast<uint32_t>(it->second);
    };
    d.pad_id = id_of("<pad>");
    d.unk_id = id_of("<unk>");
    if (d.bos_id >= d.tokens.size() || d.eos_id >= d.tokens.size())
        fail(path, ": post_processor cls/sep ids ", d.bos_id, "/", d.eos_id, " are outside the vocabulary");
    // The runtime checks the rest when it builds the encoder (merges naming known tokens, ...): do it here, so a
    // bad tokenizer.json fails the conversion naming its file instead of every later load of the GGUF.
    try {
        Tokenizer check(d);
    } catch (const Error& e) {
        fail(path, ": ", e.what());
    }
    return d;
}

}  // namespace

TokenizerData import_florence_tokenizer(const std::string& path, int vocab_rows) {
    try {
        return import_florence_tokenizer_json(path, vocab_rows);
    } catch (const json::exception& e) {  // a shape no check names: still name the file
        fail(path, ": unexpected tokenizer.json content: ", e.what());
    }
}

}  // namespace tp
