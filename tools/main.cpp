// The `thinkproprio` executable: dispatches to the registered subcommand. Library errors (tp::Error) are printed as
// one line and give exit code 1; argument errors give exit code 2.
#include <cstdio>
#include <cstring>
#include <map>
#include <string>
#include <vector>

#include "base/error.h"
#include "formats/atomic_file.h"
#include "tools/command.h"

namespace tp_cli {
namespace {
struct Entry {
    const char* summary;
    CommandFn fn;
};
std::map<std::string, Entry>& registry() {
    static std::map<std::string, Entry> r;
    return r;
}
}  // namespace

Command::Command(const char* name, const char* summary, CommandFn fn) { registry()[name] = Entry{summary, fn}; }

void parse_or_exit(CLI::App& app, int argc, char** argv) {
    try {
        app.parse(argc, argv);
    } catch (const CLI::CallForHelp&) {
        std::fputs(app.help().c_str(), stdout);
        std::exit(0);
    } catch (const CLI::CallForAllHelp&) {
        std::fputs(app.help("", CLI::AppFormatMode::All).c_str(), stdout);
        std::exit(0);
    } catch (const CLI::ParseError& e) {
        std::fprintf(stderr, "%s: %s (see --help)\n", app.get_name().c_str(), e.what());
        std::exit(2);
    }
}

}  // namespace tp_cli

static void usage(FILE* f) {
    std::fprintf(f, "usage: thinkproprio <command> [options]   (thinkproprio <command> --help for details)\n\ncommands:\n");
    for (auto& [name, e] : tp_cli::registry()) std::fprintf(f, "  %-12s %s\n", name.c_str(), e.summary);
}

int main(int argc, char** argv) {
    tp::install_atomic_file_signal_cleanup();  // Ctrl-C / kill during a write leaves no temporary file behind
    if (argc < 2) {
        usage(stderr);
        return 2;
    }
    std::string cmd = argv[1];
    if (cmd == "--help" || cmd == "-h" || cmd == "help") {
        usage(stdout);
        return 0;
    }
    if (cmd == "--version") {
        std::printf("thinkproprio 0.1.0\n");
        return 0;
    }
    auto it = tp_cli::registry().find(cmd);
    if (it == tp_cli::registry().end()) {
        std::fprintf(stderr, "thinkproprio: unknown command '%s' (see thinkproprio --help)\n", cmd.c_str());
        return 2;
    }
    // argv[1] becomes the program name so CLI11 sees only the subcommand's own arguments.
    std::string prog = "thinkproprio " + cmd;
    std::vector<char*> args(argv + 1, argv + argc);
    args[0] = prog.data();
    try {
        return it->second.fn(static_cast<int>(args.size()), args.data());
    } catch (const tp::Error& e) {
        std::fprintf(stderr, "thinkproprio %s: error: %s\n", cmd.c_str(), e.what());
        return 1;
    } catch (const std::exception& e) {
        std::fprintf(stderr, "thinkproprio %s: error: %s\n", cmd.c_str(), e.what());
        return 1;
    }
}
