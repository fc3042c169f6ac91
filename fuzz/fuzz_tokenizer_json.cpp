// tokenizer.json importer (converter/tokenizer_import.cpp) and, when it accepts the file, the BPE encoder built
// from it (runtime/tokenizer.cpp) on a fixed text. Seeds: small byte-level BPE files (fuzz/corpus/tokenizer_json).
#include "base/error.h"
#include "converter/tokenizer_import.h"
#include "fuzz/fuzz_util.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
    const std::string& path = tp_fuzz::as_file(data, size, ".json");
    try {
        // 4 specials + 256 bytes + 6 merges + <mask> + Florence's 1024 added tokens + <Flow>: the seeds' size
        tp::TokenizerData d = tp::import_florence_tokenizer(path, 4 + 256 + 6 + 1 + 1025);
        tp::Tokenizer t(d);
        (void)t.encode("aaa abc \xc3\xa9 <s> bc", 77);
    } catch (const tp::Error&) {
    }
    return 0;
}
