// Subcommands of the `thinkproprio` executable. Each lives in its own tools/<name>.cpp and registers itself with a
// static Command object, so adding a subcommand never touches main.cpp.
#pragma once
#include <string>

#include <CLI/CLI.hpp>

namespace tp_cli {

using CommandFn = int (*)(int argc, char** argv);  // argv[0] is "thinkproprio <name>"

struct Command {
    Command(const char* name, const char* summary, CommandFn fn);
};

// Parses argv with app. On --help prints the help and exits 0; on a wrong argument prints one line
// "thinkproprio <cmd>: <what was wrong> (see --help)" to stderr and exits 2.
void parse_or_exit(CLI::App& app, int argc, char** argv);

}  // namespace tp_cli
