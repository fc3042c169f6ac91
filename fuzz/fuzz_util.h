// Shared by the libFuzzer targets (fuzz/README.md): the readers take file paths, so each input is written to one
// per-process file (in $TMPDIR, else /tmp) that the target then opens.
#pragma once
#include <unistd.h>

#include <cstddef>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <string>
#include <vector>

#include "base/error.h"
#include "formats/checkpoint.h"

namespace tp_fuzz {

// The input as a file; the same path every call (overwritten).
inline const std::string& as_file(const uint8_t* data, size_t size, const char* suffix) {
    static const std::string path = [suffix] {
        const char* t = std::getenv("TMPDIR");
        return std::string(t && *t ? t : "/tmp") + "/tp-fuzz-" + std::to_string(::getpid()) + suffix;
    }();
    std::FILE* f = std::fopen(path.c_str(), "wb");
    if (!f) std::abort();
    if (size && std::fwrite(data, 1, size, f) != size) std::abort();
    std::fclose(f);
    return path;
}

// Reads every byte a checkpoint reader handed out: one byte per page of each tensor's storage, and (small tensors)
// the conversion to f32 through the checked strides. ASan flags any read outside the mapping.
inline void read_every_tensor(const tp::Checkpoint& ck) {
    volatile uint8_t sink = 0;
    for (const std::vector<tp::SourceTensor>* list : {&ck.tensors, &ck.ema_weights}) {
        for (const tp::SourceTensor& t : *list) {
            for (size_t k = 0; k < t.storage_bytes; k += 4096) sink = sink + t.data[k];
            if (t.numel() > (1 << 16)) continue;
            std::vector<float> v(static_cast<size_t>(t.numel()));
            try {
                t.to_f32(v.data());
            } catch (const tp::Error&) {
            }
        }
    }
}

}  // namespace tp_fuzz
