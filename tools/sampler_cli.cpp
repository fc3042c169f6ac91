#include "tools/sampler_cli.h"

#include <cstdio>
#include <cstdlib>

#include "base/error.h"

namespace tp_cli {

tp::SamplerSpec parse_spec_or_exit(const CLI::App& app, const std::string& option, const std::string& text) {
    try {
        return tp::parse_sampler_spec(text);
    } catch (const tp::Error& e) {
        std::fprintf(stderr, "%s: %s: %s (see --help)\n", app.get_name().c_str(), option.c_str(), e.what());
        std::exit(2);
    }
}

tp::SamplerSpec sampler_option(const CLI::App& app, const std::string& text, int steps) {
    if (!text.empty()) return parse_spec_or_exit(app, "--sampler", text);
    if (steps > 0) return parse_spec_or_exit(app, "--steps", "euler:" + std::to_string(steps));
    return tp::SamplerSpec();
}

}  // namespace tp_cli
