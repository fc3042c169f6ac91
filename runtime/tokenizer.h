// Byte-level BPE (GPT-2 / RoBERTa / BART style) as the Florence-2 tokenizer.json defines it: added (special) tokens
// are split out first, the rest goes through the ByteLevel pre-tokenizer regex and BPE merges, and the
// RobertaProcessing post-processor wraps the ids as <s> ... </s>. Ids equal Hugging Face tokenizers' ids.
#pragma once
#include <cstdint>
#include <memory>
#include <string>
#include <unordered_map>
#include <vector>

namespace tp {

class GGUFReader;
class GGUFWriter;

// What the GGUF file stores (tokenizer.ggml.*), and what the converter builds from tokenizer.json.
struct TokenizerData {
    std::vector<std::string> tokens;   // by id; byte-level strings (e.g. "Ġthe") for BPE tokens, text for added ones
    std::vector<int32_t> token_types;  // 1 normal, 3 control (special), 4 user-defined (added)
    std::vector<std::string> merges;   // "a b", rank order
    uint32_t bos_id = 0, pad_id = 1, eos_id = 2, unk_id = 3;
    // Matching flags of the added tokens (types 3 and 4), by id: bit 0 lstrip, 1 rstrip, 2 single_word,
    // 3 normalized (Hugging Face AddedToken). Empty = none set. Stored in GGUF as
    // tokenizer.thinkproprio.token_flags, an i32 array of (id, bits) pairs for the ids whose bits are non-zero.
    std::vector<uint8_t> token_flags;
    enum : uint8_t { kLstrip = 1, kRstrip = 2, kSingleWord = 4, kNormalized = 8 };

    void write_gguf(GGUFWriter& w) const;
    static TokenizerData from_gguf(const GGUFReader& r);  // throws naming the file and key
};

class Tokenizer {
public:
    explicit Tokenizer(const TokenizerData& data);  // throws tp::Error on an inconsistent vocabulary
    // The tokenizer of a GGUF file's tokenizer.* metadata; every error names the file.
    static Tokenizer from_gguf(const GGUFReader& r);
    // <s> + ids + </s>; with max_length > 0 the ids are truncated to max_length - 2 first (HF truncation=True).
    std::vector<int32_t> encode(const std::string& text, int max_length) const;
    std::vector<int32_t> encode_no_specials(const std::string& text) const;
    // For debugging: byte-level BPE tokens back to bytes, added tokens as their text, <s> </s> <pad> left out, so
    // decode(encode(s, 0)) == s for text without added tokens. Throws on an id outside the vocabulary.
    std::string decode(const std::vector<int32_t>& ids) const;
    size_t vocab_size() const;
    int32_t token_id(const std::string& token) const;  // -1 if unknown

private:
    struct Impl;
    std::shared_ptr<Impl> impl_;
};

}  // namespace tp
