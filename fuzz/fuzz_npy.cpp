// .npy reader (formats/npy.cpp): magic, versions 1-3, the header dict, dtypes, byte order, Fortran order, shapes.
#include "base/error.h"
#include "formats/npy.h"
#include "fuzz/fuzz_util.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
    const std::string& path = tp_fuzz::as_file(data, size, ".npy");
    try {
        (void)tp::read_npy(path);
    } catch (const tp::Error&) {
    }
    try {
        (void)tp::read_npy_f32(path);
    } catch (const tp::Error&) {
    }
    return 0;
}
