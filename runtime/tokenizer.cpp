// Byte-level BPE, following Hugging Face tokenizers step by step for a tokenizer.json with no normalizer, a
// ByteLevel(add_prefix_space=false) pre-tokenizer, a BPE model and RobertaProcessing:
//  1. AddedVocabulary::extract_and_normalize: the added tokens with normalized=false are split out first
//     (aho-corasick, leftmost-longest), then those with normalized=true in the remaining pieces; lstrip / rstrip
//     swallow the White_Space next to the token, single_word rejects a match inside a word.
//  2. ByteLevel: the GPT-2 regex splits each piece; every byte becomes one symbol of bytes_to_unicode().
//  3. BPE::merge_all: a min-heap of (rank, position) merges, stale entries skipped, as in tokenizers' word.rs.
//  4. RobertaProcessing: <s> ... </s>; truncation keeps max_length - 2 content ids.
#include "runtime/tokenizer.h"

#include <algorithm>
#include <queue>

#include "base/error.h"
#include "formats/gguf.h"
#include "runtime/unicode_tables.h"

namespace tp {

// ---------------------------------------------------------------------------------------------------------------
// Unicode classes (tables generated from tokenizers by tests/reference/tokenizer/make_unicode_tables.mjs)
namespace unicode {
namespace {
bool in_ranges(const CodepointRange* r, size_t n, uint32_t cp) {
    size_t lo = 0, hi = n;
    while (lo < hi) {
        size_t mid = (lo + hi) / 2;
        if (cp < r[mid].lo) hi = mid;
        else if (cp > r[mid].hi) lo = mid + 1;
        else return true;
    }
    return false;
}
}  // namespace
bool is_letter(uint32_t cp) {
    if (cp < 0x80) return (cp | 0x20) >= 'a' && (cp | 0x20) <= 'z';
    return in_ranges(kLetterRanges, kLetterRanges_count, cp);
}
bool is_number(uint32_t cp) {
    if (cp < 0x80) return cp >= '0' && cp <= '9';
    return in_ranges(kNumberRanges, kNumberRanges_count, cp);
}
bool is_whitespace(uint32_t cp) {
    if (cp < 0x80) return cp == ' ' || (cp >= 0x09 && cp <= 0x0D);
    return in_ranges(kSpaceRanges, kSpaceRanges_count, cp);
}
uint32_t decode_utf8(const std::string& s, size_t i, size_t end, size_t& len) {
    const auto* p = reinterpret_cast<const unsigned char*>(s.data());
    unsigned char c = p[i];
    len = 1;
    if (c < 0x80) return c;
    int n;
    uint32_t cp, min;
    if ((c & 0xE0) == 0xC0) { n = 1; cp = c & 0x1F; min = 0x80; }
    else if ((c & 0xF0) == 0xE0) { n = 2; cp = c & 0x0F; min = 0x800; }
    else if ((c & 0xF8) == 0xF0) { n = 3; cp = c & 0x07; min = 0x10000; }
    else return kInvalidCodepoint;
    if (i + static_cast<size_t>(n) >= end) return kInvalidCodepoint;  // truncated sequence
    for (int k = 1; k <= n; ++k) {
        unsigned char cc = p[i + k];
        if ((cc & 0xC0) != 0x80) return kInvalidCodepoint;
        cp = (cp << 6) | (cc & 0x3F);
    }
    if (cp < min || cp > 0x10FFFF || (cp >= 0xD800 && cp <= 0xDFFF)) return kInvalidCodepoint;
    len = static_cast<size_t>(n) + 1;
    return cp;
}

void append_utf8(std::string& out, uint32_t cp) {
    if (cp < 0x80) {
        out += static_cast<char>(cp);
    } else if (cp < 0x800) {
        out += static_cast<char>(0xC0 | (cp >> 6));
        out += static_cast<char>(0x80 | (cp & 0x3F));
    } else if (cp < 0x10000) {
        out += static_cast<char>(0xE0 | (cp >> 12));
        out += static_cast<char>(0x80 | ((cp >> 6) & 0x3F));
        out += static_cast<char>(0x80 | (cp & 0x3F));
    } else {
        out += static_cast<char>(0xF0 | (cp >> 18));
        out += static_cast<char>(0x80 | ((cp >> 12) & 0x3F));
        out += static_cast<char>(0x80 | ((cp >> 6) & 0x3F));
        out += static_cast<char>(0x80 | (cp & 0x3F));
    }
}

}  // namespace unicode

namespace {

constexpr uint32_t kInvalid = unicode::kInvalidCodepoint;  // a byte that is not part of valid UTF-8
using unicode::decode_utf8;
using unicode::append_utf8;

// GPT-2's bytes_to_unicode(): printable Latin-1 bytes map to themselves, the other 68 to U+0100.. in byte order.
void bytes_to_unicode(uint32_t (&map)[256]) {
    int n = 0;
    for (int b = 0; b < 256; ++b) {
        bool printable = (b >= 0x21 && b <= 0x7E) || (b >= 0xA1 && b <= 0xAC) || (b >= 0xAE && b <= 0xFF);
        map[b] = printable ? static_cast<uint32_t>(b) : static_cast<uint32_t>(256 + n++);
    }
}

enum CharClass : uint8_t { kLetter, kNumber, kSpace, kOther };

CharClass classify(uint32_t cp) {
    if (cp == kInvalid) return kOther;
    if (unicode::is_letter(cp)) return kLetter;
    if (unicode::is_number(cp)) return kNumber;
    if (unicode::is_whitespace(cp)) return kSpace;
    return kOther;
}

// Rust regex \w (Unicode): Alphabetic, M, Nd, Pc, Join_Control. Approximated by L, N, '_' and the combining
// marks' main blocks; it only matters for added tokens with single_word=true (Florence-2 has none).
bool is_word_char(uint32_t cp) {
    if (cp == '_' || cp == 0x200C || cp == 0x200D) return true;
    if (cp == kInvalid) return false;
    if (unicode::is_letter(cp) || unicode::is_number(cp)) return true;
    return (cp >= 0x0300 && cp <= 0x036F) || (cp >= 0x1AB0 && cp <= 0x1AFF) || (cp >= 0x1DC0 && cp <= 0x1DFF) ||
           (cp >= 0x20D0 && cp <= 0x20FF) || (cp >= 0xFE20 && cp <= 0xFE2F);
}

// Code point ending at byte position `end` (exclusive) of s, scanning back at most 4 bytes.
uint32_t last_codepoint(const std::string& s, size_t begin, size_t end, size_t& len) {
    size_t start = end - 1;
    while (start > begin && end - start < 4 && (static_cast<unsigned char>(s[start]) & 0xC0) == 0x80) --start;
    uint32_t cp = decode_utf8(s, start, end, len);
    if (start + len != end) {  // not a clean sequence: the last byte alone
        len = 1;
        return kInvalid;
    }
    return cp;
}

struct Piece {
    size_t begin, end;
    int32_t id;  // >= 0: an added token; -1: text still to tokenize
};

// A byte trie over the added tokens' contents (leftmost-longest matching, as tokenizers' aho-corasick set).
class TokenTrie {
public:
    void add(const std::string& s, int32_t id) {
        int node = 0;
        for (unsigned char c : s) {
            uint64_t key = (static_cast<uint64_t>(node) << 8) | c;
            auto it = edges_.find(key);
            if (it == edges_.end()) {
                terminal_.push_back(-1);
                it = edges_.emplace(key, static_cast<int>(terminal_.size()) - 1).first;
            }
            node = it->second;
        }
        if (terminal_[node] < 0) terminal_[node] = id;  // first one wins on an exact duplicate
        ++n_;
    }
    bool empty() const { return n_ == 0; }
    // Longest token starting at pos (and ending <= end); returns its length and id, or 0.
    size_t longest_at(const std::string& s, size_t pos, size_t end, int32_t& id) const {
        int node = 0;
        size_t best = 0;
        for (size_t i = pos; i < end; ++i) {
            auto it = edges_.find((static_cast<uint64_t>(node) << 8) | static_cast<unsigned char>(s[i]));
            if (it == edges_.end()) break;
            node = it->second;
            if (terminal_[node] >= 0) {
                best = i + 1 - pos;
                id = terminal_[node];
            }
        }
        return best;
    }

private:
    std::unordered_map<uint64_t, int> edges_;
    std::vector<int32_t> terminal_{-1};  // node 0 = root
    size_t n_ = 0;
};

}  // namespace

// ---------------------------------------------------------------------------------------------------------------
struct Tokenizer::Impl {
    TokenizerData d;
    std::unordered_map<std::string, int32_t> all_ids;  // every token (added ones first, like token_to_id)
    std::unordered_map<std::string, int32_t> bpe_ids;  // the BPE model's vocabulary (types other than 4)
    std::unordered_map<uint64_t, std::pair<int32_t, int32_t>> merges;  // (left id, right id) -> (rank, new id)
    int32_t byte_id[256];
    uint32_t byte_cp[256];
    std::unordered_map<uint32_t, uint8_t> cp_byte;
    TokenTrie raw_trie, normalized_trie;

    static uint64_t pair_key(int32_t a, int32_t b) {
        return (static_cast<uint64_t>(static_cast<uint32_t>(a)) << 32) | static_cast<uint32_t>(b);
    }
    uint8_t flags(int32_t id) const { return d.token_flags.empty() ? 0 : d.token_flags[static_cast<size_t>(id)]; }

    void find_matches(const std::string& s, size_t begin, size_t end, const TokenTrie& trie,
                      std::vector<Piece>& out) const;
    void split_words(const std::string& s, size_t begin, size_t end, std::vector<std::pair<size_t, size_t>>& w) const;
    void bpe(const std::string& s, size_t begin, size_t end, std::vector<int32_t>& ids) const;
};

Tokenizer::Tokenizer(const TokenizerData& data) : impl_(std::make_shared<Impl>()) {
    Impl& m = *impl_;
    m.d = data;
    const TokenizerData& d = m.d;
    const size_t n = d.tokens.size();
    if (n == 0) fail("tokenizer: empty vocabulary");
    if (d.token_types.size() != n)
        fail("tokenizer: ", n, " tokens but ", d.token_types.size(), " token types");
    if (!d.token_flags.empty() && d.token_flags.size() != n)
        fail("tokenizer: ", n, " tokens but ", d.token_flags.size(), " token flags");
    if (n > 0x7FFFFFFF) fail("tokenizer: vocabulary too large");
    for (uint32_t id : {d.bos_id, d.eos_id, d.pad_id, d.unk_id})
        if (id >= n) fail("tokenizer: special token id ", id, " is outside the vocabulary of ", n);

    m.all_ids.reserve(n * 2);
    m.bpe_ids.reserve(n * 2);
    // Added tokens are registered first so that token_id() prefers them, as tokenizers' token_to_id does.
    for (int pass = 0; pass < 2; ++pass) {
        for (size_t i = 0; i < n; ++i) {
            int32_t t = d.token_types[i];
            bool added = t == 3 || t == 4;
            if (added != (pass == 0)) continue;
            auto ins = m.all_ids.emplace(d.tokens[i], static_cast<int32_t>(i));
            if (!ins.second)
                fail("tokenizer: token \"", d.tokens[i], "\" appears twice (ids ", ins.first->second, " and ", i, ")");
        }
    }
    for (size_t i = 0; i < n; ++i) {
        int32_t t = d.token_types[i];
        if (t != 1 && t != 2 && t != 3 && t != 4 && t != 5 && t != 6)
            fail("tokenizer: token ", i, " \"", d.tokens[i], "\" has unknown type ", t);
        if (t != 4) m.bpe_ids.emplace(d.tokens[i], static_cast<int32_t>(i));
        if ((t == 3 || t == 4) && !d.tokens[i].empty()) {
            if (m.flags(static_cast<int32_t>(i)) & TokenizerData::kNormalized)
                m.normalized_trie.add(d.tokens[i], static_cast<int32_t>(i));
            else
                m.raw_trie.add(d.tokens[i], static_cast<int32_t>(i));
        }
    }

    bytes_to_unicode(m.byte_cp);
    for (int b = 0; b < 256; ++b) {
        std::string sym;
        append_utf8(sym, m.byte_cp[b]);
        auto it = m.bpe_ids.find(sym);
        if (it == m.bpe_ids.end())
            fail("tokenizer: the byte-level symbol \"", sym, "\" of byte ", b, " is not in the vocabulary");
        m.byte_id[b] = it->second;
        m.cp_byte[m.byte_cp[b]] = static_cast<uint8_t>(b);
    }

    m.merges.reserve(d.merges.size() * 2);
    for (size_t r = 0; r < d.merges.size(); ++r) {
        const std::string& s = d.merges[r];
        size_t sp = s.find(' ');
        if (sp == std::string::npos || sp == 0 || sp + 1 >= s.size() || s.find(' ', sp + 1) != std::string::npos)
            fail("tokenizer: merge ", r, " \"", s, "\" is not \"a b\"");
        std::string a = s.substr(0, sp), b = s.substr(sp + 1);
        auto ia = m.bpe_ids.find(a), ib = m.bpe_ids.find(b), ic = m.bpe_ids.find(a + b);
        if (ia == m.bpe_ids.end() || ib == m.bpe_ids.end())
            fail("tokenizer: merge ", r, " \"", s, "\" uses a token that is not in the vocabulary");
        if (ic == m.bpe_ids.end())
            fail("tokenizer: merge ", r, " \"", s, "\" gives \"", a + b, "\", which is not in the vocabulary");
        // A repeated pair: the later line wins, as in tokenizers (its merge map is collected in rank order).
        m.merges[Impl::pair_key(ia->second, ib->second)] = {static_cast<int32_t>(r), ic->second};
    }
}

// tokenizers' AddedVocabulary::find_matches over s[begin, end).
void Tokenizer::Impl::find_matches(const std::string& s, size_t begin, size_t end, const TokenTrie& trie,
                                   std::vector<Piece>& out) const {
    if (trie.empty()) {
        out.push_back({begin, end, -1});
        return;
    }
    size_t start_offset = begin;
    size_t pos = begin;
    while (pos < end) {
        int32_t id = -1;
        size_t len = trie.longest_at(s, pos, end, id);
        if (len == 0) {
            ++pos;
            continue;
        }
        size_t start = pos, stop = pos + len;
        pos = stop;  // the automaton goes on after the match itself
        uint8_t f = flags(id);
        if (f & TokenizerData::kSingleWord) {
            size_t l = 0;
            bool start_space = start == begin || !is_word_char(last_codepoint(s, begin, start, l));
            bool stop_space = stop == end || !is_word_char(decode_utf8(s, stop, end, l));
            if (!start_space || !stop_space) continue;  // discarded; the search goes on after it
        }
        if (f & TokenizerData::kLstrip) {
            size_t ns = start;
            while (ns > begin) {
                size_t l = 0;
                uint32_t cp = last_codepoint(s, begin, ns, l);
                if (cp == kInvalid || !unicode::is_whitespace(cp)) break;
                ns -= l;
            }
            start = std::max(ns, start_offset);
        }
        if (f & TokenizerData::kRstrip) {
            while (stop < end) {
                size_t l = 0;
                uint32_t cp = decode_utf8(s, stop, end, l);
                if (cp == kInvalid || !unicode::is_whitespace(cp)) break;
                stop += l;
            }
        }
        if (start < start_offset) start = start_offset;  // (only after an rstrip into a following token)
        if (start_offset < start) out.push_back({start_offset, start, -1});
        out.push_back({start, stop, id});
        start_offset = stop;
        if (pos < stop) pos = stop;
    }
    if (start_offset < end) out.push_back({start_offset, end, -1});
}

// The ByteLevel pre-tokenizer's regex
//   's|'t|'re|'ve|'m|'ll|'d| ?\p{L}+| ?\p{N}+| ?[^\s\p{L}\p{N}]+|\s+(?!\S)|\s+
// as a hand-written leftmost-first matcher over code points. Appends [begin, end) byte ranges of the words.
void Tokenizer::Impl::split_words(const std::string& s, size_t begin, size_t end,
                                  std::vector<std::pair<size_t, size_t>>& words) const {
    std::vector<size_t> off;  // byte offset of each code point, plus the end
    std::vector<uint32_t> cps;
    std::vector<uint8_t> cls;
    for (size_t i = begin; i < end;) {
        size_t len;
        uint32_t cp = decode_utf8(s, i, end, len);
        off.push_back(i);
        cps.push_back(cp);
        cls.push_back(classify(cp));
        i += len;
    }
    off.push_back(end);
    const size_t n = cps.size();
    auto run = [&](size_t i, uint8_t c) {
        while (i < n && cls[i] == c) ++i;
        return i;
    };
    size_t i = 0;
    while (i < n) {
        size_t j = 0;
        const uint32_t c = cps[i];
        if (c == '\'' && i + 1 < n) {
            uint32_t c1 = cps[i + 1];
            uint32_t c2 = i + 2 < n ? cps[i + 2] : 0;
            if (c1 == 's' || c1 == 't' || c1 == 'm' || c1 == 'd') j = i + 2;
            else if ((c1 == 'r' && c2 == 'e') || (c1 == 'v' && c2 == 'e') || (c1 == 'l' && c2 == 'l')) j = i + 3;
        }
        if (j == 0) {
            if (c == ' ' && i + 1 < n && cls[i + 1] != kSpace) {
                j = run(i + 1, cls[i + 1]);  // ' ?\p{L}+', ' ?\p{N}+' or ' ?[^\s\p{L}\p{N}]+' with the space
            } else if (cls[i] != kSpace) {
                j = run(i, cls[i]);
            } else {
                size_t k = run(i, kSpace);
                if (k == n) j = n;               // \s+(?!\S) up to the end
                else if (k - i >= 2) j = k - 1;  // \s+(?!\S) leaves the last space for the next word
                else j = k;                      // \s+
            }
        }
        words.emplace_back(off[i], off[j]);
        i = j;
    }
}

// BPE::merge_word + Word::merge_all of tokenizers on the bytes s[begin, end).
void Tokenizer::Impl::bpe(const std::string& s, size_t begin, size_t end, std::vector<int32_t>& ids) const {
    struct Sym {
        int32_t id;
        int prev, next;
        bool alive;
    };
    const size_t n = end - begin;
    if (n == 0) return;
    std::vector<Sym> sym(n);
    for (size_t i = 0; i < n; ++i)
        sym[i] = {byte_id[static_cast<unsigned char>(s[begin + i])], static_cast<int>(i) - 1,
                  i + 1 < n ? static_cast<int>(i) + 1 : -1, true};
    if (n == 1) {
        ids.push_back(sym[0].id);
        return;
    }
    struct Merge {
        int32_t rank;
        int pos;
        int32_t new_id;
        bool operator<(const Merge& o) const {  // priority_queue is a max-heap: invert for lowest rank, then pos
            return rank != o.rank ? rank > o.rank : pos > o.pos;
        }
    };
    std::priority_queue<Merge> queue;
    for (size_t i = 0; i + 1 < n; ++i) {
        auto it = merges.find(pair_key(sym[i].id, sym[i + 1].id));
        if (it != merges.end()) queue.push({it->second.first, static_cast<int>(i), it->second.second});
    }
    while (!queue.empty()) {
        Merge top = queue.top();
        queue.pop();
        Sym& cur = sym[static_cast<size_t>(top.pos)];
        if (!cur.alive || cur.next < 0) continue;
        Sym& right = sym[static_cast<size_t>(cur.next)];
        auto it = merges.find(pair_key(cur.id, right.id));
        if (it == merges.end() || it->second.second != top.new_id) continue;  // stale entry
        cur.id = top.new_id;
        right.alive = false;
        cur.next = right.next;
        if (cur.next >= 0) sym[static_cast<size_t>(cur.next)].prev = top.pos;
        if (cur.prev >= 0) {
            auto p = merges.find(pair_key(sym[static_cast<size_t>(cur.prev)].id, cur.id));
            if (p != merges.end()) queue.push({p->second.first, cur.prev, p->second.second});
        }
        if (cur.next >= 0) {
            auto q = merges.find(pair_key(cur.id, sym[static_cast<size_t>(cur.next)].id));
            if (q != merges.end()) queue.push({q->second.first, top.pos, q->second.second});
        }
    }
    for (int i = 0; i >= 0; i = sym[static_cast<size_t>(i)].next) ids.push_back(sym[static_cast<size_t>(i)].id);
}

std::vector<int32_t> Tokenizer::encode_no_specials(const std::string& text) const {
    const Impl& m = *impl_;
    std::vector<Piece> first, pieces;
    m.find_matches(text, 0, text.size(), m.raw_trie, first);
    for (const Piece& p : first) {
        if (p.id >= 0) pieces.push_back(p);
        else m.find_matches(text, p.begin, p.end, m.normalized_trie, pieces);
    }
    std::vector<int32_t> ids;
    std::vector<std::pair<size_t, size_t>> words;
    for (const Piece& p : pieces) {
        if (p.id >= 0) {
            ids.push_back(p.id);
            continue;
        }
        words.clear();
        m.split_words(text, p.begin, p.end, words);
        for (const auto& w : words) m.bpe(text, w.first, w.second, ids);
    }
    return ids;
}

std::vector<int32_t> Tokenizer::encode(const std::string& text, int max_length) const {
    if (max_length < 0 || max_length == 1)
        fail("tokenizer: max_length ", max_length, " (0 for no truncation, or >= 2 for <s> and </s>)");
    std::vector<int32_t> body = encode_no_specials(text);
    if (max_length > 0 && body.size() > static_cast<size_t>(max_length - 2)) body.resize(static_cast<size_t>(max_length - 2));
    std::vector<int32_t> ids;
    ids.reserve(body.size() + 2);
    ids.push_back(static_cast<int32_t>(impl_->d.bos_id));
    ids.insert(ids.end(), body.begin(), body.end());
    ids.push_back(static_cast<int32_t>(impl_->d.eos_id));
    return ids;
}

std::string Tokenizer::decode(const std::vector<int32_t>& ids) const {
    const Impl& m = *impl_;
    std::string out;
    for (int32_t id : ids) {
        if (id < 0 || static_cast<size_t>(id) >= m.d.tokens.size())
            fail("tokenizer: id ", id, " is outside the vocabulary of ", m.d.tokens.size());
        uint32_t u = static_cast<uint32_t>(id);
        if (u == m.d.bos_id || u == m.d.eos_id || u == m.d.pad_id) continue;
        const std::string& tok = m.d.tokens[static_cast<size_t>(id)];
        int32_t t = m.d.token_types[static_cast<size_t>(id)];
        if (t == 3 || t == 4) {
            out += tok;
            continue;
        }
        for (size_t i = 0; i < tok.size();) {
            size_t len;
            uint32_t cp = decode_utf8(tok, i, tok.size(), len);
            auto it = m.cp_byte.find(cp);
            if (it != m.cp_byte.end()) out += static_cast<char>(it->second);
            else out.append(tok, i, len);
            i += len;
        }
    }
    return out;
}

size_t Tokenizer::vocab_size() const { return impl_->d.tokens.size(); }

int32_t Tokenizer::token_id(const std::string& token) const {
    auto it = impl_->all_ids.find(token);
    return it == impl_->all_ids.end() ? -1 : it->second;
}

// ---------------------------------------------------------------------------------------------------------------
// GGUF metadata
void TokenizerData::write_gguf(GGUFWriter& w) const {
    if (token_types.size() != tokens.size())
        fail("tokenizer: ", tokens.size(), " tokens but ", token_types.size(), " token types");
    w.set("tokenizer.ggml.model", GGUFValue::str("gpt2"));
    w.set("tokenizer.ggml.tokens", GGUFValue::arr_str(tokens));
    w.set("tokenizer.ggml.token_type", GGUFValue::arr_i32(token_types));
    w.set("tokenizer.ggml.merges", GGUFValue::arr_str(merges));
    w.set("tokenizer.ggml.bos_token_id", GGUFValue::u32(bos_id));
    w.set("tokenizer.ggml.eos_token_id", GGUFValue::u32(eos_id));
    w.set("tokenizer.ggml.padding_token_id", GGUFValue::u32(pad_id));
    w.set("tokenizer.ggml.unknown_token_id", GGUFValue::u32(unk_id));
    std::vector<int32_t> pairs;
    for (size_t i = 0; i < token_flags.size(); ++i) {
        if (token_flags[i] == 0) continue;
        pairs.push_back(static_cast<int32_t>(i));
        pairs.push_back(token_flags[i]);
    }
    w.set("tokenizer.thinkproprio.token_flags", GGUFValue::arr_i32(pairs));
}

Tokenizer Tokenizer::from_gguf(const GGUFReader& r) {
    TokenizerData d = TokenizerData::from_gguf(r);
    try {
        return Tokenizer(d);
    } catch (const Error& e) {  // the checks of the constructor name the token / merge, not the file
        fail(r.path(), ": tokenizer.ggml.* metadata: ", e.what());
    }
}

TokenizerData TokenizerData::from_gguf(const GGUFReader& r) {
    TokenizerData d;
    std::string model = r.get_string("tokenizer.ggml.model");
    if (model != "gpt2")
        fail(r.path(), ": tokenizer.ggml.model is \"", model, "\"; only \"gpt2\" (byte-level BPE) is supported");
    d.tokens = r.get_string_array("tokenizer.ggml.tokens");
    std::vector<int64_t> types = r.get_i64_array("tokenizer.ggml.token_type");
    if (types.size() != d.tokens.size())
        fail(r.path(), ": tokenizer.ggml.token_type has ", types.size(), " entries but tokenizer.ggml.tokens has ",
             d.tokens.size());
    d.token_types.reserve(types.size());
    for (int64_t t : types) {
        if (t < 0 || t > 6) fail(r.path(), ": tokenizer.ggml.token_type has the unknown type ", t);
        d.token_types.push_back(static_cast<int32_t>(t));
    }
    d.merges = r.get_string_array("tokenizer.ggml.merges");
    auto id = [&](const char* key) -> uint32_t {
        uint64_t v = r.get_u64(key);
        if (v >= d.tokens.size())
            fail(r.path(), ": ", key, " = ", v, " is outside the vocabulary of ", d.tokens.size());
        return static_cast<uint32_t>(v);
    };
    d.bos_id = id("tokenizer.ggml.bos_token_id");
    d.eos_id = id("tokenizer.ggml.eos_token_id");
    d.pad_id = id("tokenizer.ggml.padding_token_id");
    d.unk_id = id("tokenizer.ggml.unknown_token_id");
    if (r.find("tokenizer.thinkproprio.token_flags")) {
        std::vector<int64_t> pairs = r.get_i64_array("tokenizer.thinkproprio.token_flags");
        if (pairs.size() % 2 != 0)
            fail(r.path(), ": tokenizer.thinkproprio.token_flags must hold (id, bits) pairs, has ", pairs.size(),
                 " values");
        d.token_flags.assign(d.tokens.size(), 0);
        for (size_t i = 0; i < pairs.size(); i += 2) {
            if (pairs[i] < 0 || static_cast<uint64_t>(pairs[i]) >= d.tokens.size() || pairs[i + 1] < 0 ||
                pairs[i + 1] > 15)
                fail(r.path(), ": tokenizer.thinkproprio.token_flags has a bad pair (", pairs[i], ", ", pairs[i + 1],
                     ")");
            d.token_flags[static_cast<size_t>(pairs[i])] = static_cast<uint8_t>(pairs[i + 1]);
        }
    }
    return d;
}

}  // namespace tp
