// PyTorch zip checkpoints (formats/pytorch.cpp: the zip reader, stored and deflated entries, storages, Lightning
// layouts; formats/pickle.cpp: the restricted unpickler, in both modes for unknown globals).
#include "base/error.h"
#include "formats/checkpoint.h"
#include "fuzz/fuzz_util.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
    const std::string& path = tp_fuzz::as_file(data, size, ".pt");
    for (bool allow : {false, true}) {
        try {
            tp::OpenOptions opt;
            opt.allow_unknown_pickle_globals = allow;
            tp_fuzz::read_every_tensor(*tp::open_pytorch(path, opt));
        } catch (const tp::Error&) {
        }
    }
    return 0;
}
