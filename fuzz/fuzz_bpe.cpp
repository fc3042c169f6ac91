// The BPE encoder (runtime/tokenizer.cpp) with the real Florence-2 vocabulary on arbitrary bytes (invalid UTF-8,
// added-token look-alikes, long runs): encode with and without truncation, then decode.
#include <cstdlib>
#include <memory>

#include "base/error.h"
#include "converter/tokenizer_import.h"
#include "runtime/tokenizer.h"

#ifndef TP_SOURCE_DIR
#error "TP_SOURCE_DIR must point at the checkout (tests/data/florence2/tokenizer.json)"
#endif

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
    static const std::unique_ptr<tp::Tokenizer> tok = [] {
        return std::make_unique<tp::Tokenizer>(
            tp::import_florence_tokenizer(TP_SOURCE_DIR "/tests/data/florence2/tokenizer.json", 51290));
    }();
    const std::string text(reinterpret_cast<const char*>(data), size);
    const std::vector<int32_t> ids = tok->encode(text, 0);
    const std::vector<int32_t> cut = tok->encode(text, 77);
    if (cut.size() > 77 || ids.size() < 2 || cut.front() != ids.front()) std::abort();  // <s> ... </s>, truncated
    (void)tok->encode_no_specials(text);
    return 0;
}
