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

void add_sampler_options(CLI::App& app, SamplerArgs& args) {
    auto* steps = app.add_option("--steps", args.steps, "Euler steps: the same as --sampler euler:N")
                      ->check(CLI::Range(1, 100000));
    app.add_option("--sampler", args.spec, std::string("flow sampler (default: euler with the model's "
                   "num_sampling_steps): ") + tp::sampler_spec_help())->excludes(steps);
}

tp::SamplerSpec sampler_option(const CLI::App& app, const std::string& text, int steps) {
    if (!text.empty()) return parse_spec_or_exit(app, "--sampler", text);
    if (steps > 0) return parse_spec_or_exit(app, "--steps", "euler:" + std::to_string(steps));
    return tp::SamplerSpec();
}

}  // namespace tp_cli
