// GGUF reader (formats/gguf.cpp), then what a model load reads from the metadata first: the configuration, the
// tokenizer and the checksums. Any input must give a result or a tp::Error, never a crash, hang or leak.
#include "base/error.h"
#include "formats/gguf.h"
#include "fuzz/fuzz_util.h"
#include "runtime/config.h"
#include "runtime/tokenizer.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
    const std::string& path = tp_fuzz::as_file(data, size, ".gguf");
    try {
        tp::GGUFReader r(path);
        size_t touched = 0;
        for (const auto& t : r.tensors())
            for (size_t k = 0; k < t.nbytes; k += 4096) touched += t.data[k];  // every page of every tensor is mapped
        (void)touched;
        if (r.has_tensor_checksums()) (void)r.verify_tensor_checksums();
        try {
            (void)tp::ModelConfig::from_gguf(r);
        } catch (const tp::Error&) {
        }
        (void)tp::Tokenizer::from_gguf(r);
    } catch (const tp::Error&) {
    }
    return 0;
}
