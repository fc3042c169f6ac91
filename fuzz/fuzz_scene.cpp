// The shield's scene files (shield/scene.cpp): JSON with NaN / Infinity markers, workspace, obstacles of each
// shape type, poses, duplicate names, degenerate hulls.
#include "base/error.h"
#include "shield/scene.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
    const std::string text(reinterpret_cast<const char*>(data), size);
    try {
        (void)tp::shield::parse_scene(text, "fuzz.json");
    } catch (const tp::Error&) {
    }
    return 0;
}
