// safetensors reader (formats/safetensors.cpp): header JSON, dtypes, shapes, offsets, tiling, __metadata__.config.
#include "base/error.h"
#include "formats/checkpoint.h"
#include "fuzz/fuzz_util.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
    const std::string& path = tp_fuzz::as_file(data, size, ".safetensors");
    try {
        tp_fuzz::read_every_tensor(*tp::open_safetensors(path));
    } catch (const tp::Error&) {
    }
    return 0;
}
