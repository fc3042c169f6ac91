// The sampler options shared by run, bench, replay, overlay and samplers: --sampler SPEC (and --steps N = euler:N).
#pragma once
#include <string>

#include <CLI/CLI.hpp>
#include "runtime/samplers/sampler.h"

namespace tp_cli {

// What --sampler SPEC and --steps N hold after parsing.
struct SamplerArgs {
    std::string spec;
    int steps = 0;
};

// Adds --sampler SPEC and --steps N (a synonym of --sampler euler:N; the two exclude each other), for the commands
// whose --steps means Euler steps (run, replay).
void add_sampler_options(CLI::App& app, SamplerArgs& args);

// The spec from --sampler TEXT or --steps N (N > 0: euler:N); neither: the model's default. A spec that does not
// parse prints "thinkproprio <cmd>: --sampler: <why, and what is allowed> (see --help)" and exits 2.
tp::SamplerSpec sampler_option(const CLI::App& app, const std::string& text, int steps = 0);
inline tp::SamplerSpec sampler_option(const CLI::App& app, const SamplerArgs& args) {
    return sampler_option(app, args.spec, args.steps);
}

// Parses one spec the same way, for options holding spec lists (the name says which option).
tp::SamplerSpec parse_spec_or_exit(const CLI::App& app, const std::string& option, const std::string& text);

}  // namespace tp_cli
