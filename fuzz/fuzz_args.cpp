// The text arguments the CLI and the C API parse: --proprio lists (tools/observation_args.cpp), sampler specs
// (runtime/samplers/spec.cpp), and the proprio tokenizer on the parsed values (runtime/proprio.cpp).
#include <CLI/CLI.hpp>

#include "base/error.h"
#include "runtime/config.h"
#include "runtime/proprio.h"
#include "runtime/samplers/sampler.h"
#include "tools/observation_args.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
    const std::string text(reinterpret_cast<const char*>(data), size);
    try {
        (void)tp::sampler_spec_string(tp::parse_sampler_spec(text));
    } catch (const tp::Error&) {
    }
    try {
        std::vector<double> q = tp_cli::parse_proprio(text);
        static const tp::ModelConfig cfg = [] {
            tp::ModelConfig c;
            return c;
        }();
        if (static_cast<int>(q.size()) == cfg.d_q) {
            std::vector<int32_t> ids;
            std::vector<int> bins;
            tp::proprio_token_ids(cfg, q, ids, &bins);
        }
    } catch (const CLI::ValidationError&) {
    } catch (const tp::Error&) {
    }
    return 0;
}
