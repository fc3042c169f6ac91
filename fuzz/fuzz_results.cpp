// Results files (analysis/results.cpp), what `replay` writes and `overlay` / `selection-stats` read back: JSON
// Lines, each line's identity fields and kept indices checked, a partial last line, then the episode assembly
// (complete_episode: one episode, every step once).
#include "analysis/results.h"
#include "base/error.h"
#include "fuzz/fuzz_util.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
    const std::string& path = tp_fuzz::as_file(data, size, ".jsonl");
    for (bool allow_partial_last : {false, true}) {
        try {
            const tp::ResultsFile f = tp::read_results(path, allow_partial_last);
            (void)tp::complete_episode(f);
        } catch (const tp::Error&) {
        }
    }
    return 0;
}
