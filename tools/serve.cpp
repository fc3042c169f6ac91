// `thinkproprio serve`: the openpi-compatible websocket policy server (server/, docs/serve.md).
#include <sys/stat.h>

#include <csignal>
#include <cstdio>
#include <fstream>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include "server/server.h"
#include "thinkproprio.h"
#include "tools/command.h"

namespace {

std::string meta_string(const tp_model* m, const char* key) {
    const int n = tp_model_meta_string(m, key, nullptr, 0);
    if (n < 0) return "";
    std::string s(static_cast<size_t>(n) + 1, '\0');
    tp_model_meta_string(m, key, s.data(), s.size());
    s.resize(static_cast<size_t>(n));
    return s;
}

// The token: the file's text without trailing whitespace; visible ASCII only (it travels in an HTTP header).
bool read_token(const std::string& path, std::string& token, std::string& why) {
    std::ifstream f(path, std::ios::binary);
    if (!f) {
        why = "cannot read it";
        return false;
    }
    std::ostringstream ss;
    ss << f.rdbuf();
    token = ss.str();
    while (!token.empty() && (token.back() == '\n' || token.back() == '\r' || token.back() == ' ' || token.back() == '\t'))
        token.pop_back();
    if (token.empty()) {
        why = "it is empty";
        return false;
    }
    for (char c : token)
        if (c < 0x21 || c > 0x7e) {
            why = "the token must be visible ASCII characters only (no spaces or control characters)";
            return false;
        }
    struct stat st{};
    if (stat(path.c_str(), &st) == 0 && (st.st_mode & 077))
        std::fprintf(stderr, "thinkproprio serve: warning: --token-file %s is readable by other users (chmod 600)\n",
                     path.c_str());
    return true;
}

int serve_main(int argc, char** argv) {
    CLI::App app("Serve the policy over a websocket, speaking openpi's protocol (docs/serve.md).", "thinkproprio serve");
    std::string model_path, token_file, keys_spec, sampler;
    tp_serve::ServerOptions opt;
    int contexts = 1, threads = static_cast<int>(std::max(1u, std::thread::hardware_concurrency()));
    int image_size = 0;
    size_t max_queue = 16;
    app.add_option("model", model_path, "model.gguf (from thinkproprio convert)")->required()->check(CLI::ExistingFile);
    app.add_option("--host", opt.host, "address to listen on (default 127.0.0.1: this machine only)");
    app.add_option("--port", opt.port, "TCP port (0: any free port, printed)")->check(CLI::Range(0, 65535));
    app.add_option("--contexts", contexts, "predict contexts (requests run in parallel)")->check(CLI::Range(1, 256));
    app.add_option("--threads", threads, "worker threads in all, split between the contexts (default: the "
                   "hardware threads)")->check(CLI::Range(1, 1024));
    app.add_option("--max-queue", max_queue, "waiting requests beyond which a request is answered busy")
        ->check(CLI::Range(1, 100000));
    app.add_option("--max-message-bytes", opt.max_message_bytes, "largest request (bytes); larger: a text error, "
                   "then close code 1009")->check(CLI::Range(1024, 1 << 30));
    app.add_option("--idle-timeout", opt.idle_timeout_s, "close a connection that sent nothing and has nothing "
                   "pending for this many seconds")->check(CLI::Range(0.05, 86400.0));
    app.add_option("--drain-timeout", opt.drain_timeout_s, "on SIGINT / SIGTERM, cut connections still open after "
                   "this many seconds")->check(CLI::Range(0.0, 86400.0));
    app.add_option("--token-file", token_file, "require 'Authorization: Bearer <token>' in the handshake, the token "
                   "being this file's text")->check(CLI::ExistingFile);
    app.add_option("--keys", keys_spec, "request keys, ROLE=KEY,... (roles: image, wrist_image, state, prompt, "
                   "noise, seed)");
    app.add_option("--image-size", image_size, "bring images to this size (default: the model's image_size)")
        ->check(CLI::Range(16, 4096));
    app.add_option("--sampler", sampler, "flow sampler spec (default: the model's, euler:4); see thinkproprio run");
    app.add_flag("--quiet", opt.quiet, "no per-connection log lines");
    tp_cli::parse_or_exit(app, argc, argv);

    try {
        tp_serve::parse_key_map(keys_spec, opt.keys);
    } catch (const tp_serve::RequestError& e) {
        std::fprintf(stderr, "thinkproprio serve: --keys: %s (see --help)\n", e.what());
        return 2;
    }
    if (threads < contexts) {
        std::fprintf(stderr, "thinkproprio serve: --threads %d is fewer than --contexts %d: each context needs one "
                     "(see --help)\n", threads, contexts);
        return 2;
    }
    if (!token_file.empty()) {
        std::string why;
        if (!read_token(token_file, opt.token, why)) {
            std::fprintf(stderr, "thinkproprio serve: --token-file %s: %s\n", token_file.c_str(), why.c_str());
            return 2;
        }
    }

    // The library's errors come back as tp_last_error text, which the server prints or sends itself: no second copy
    // on stderr from the default log callback.
    tp_set_log_callback([](int, const char*, void*) {}, nullptr);
    tp_model* model = nullptr;
    if (tp_model_load(model_path.c_str(), tp_model_default_params(), &model) != TP_OK) {
        std::fprintf(stderr, "thinkproprio serve: error: %s\n", tp_last_error(nullptr));
        return 1;
    }
    tp_context_params cp = tp_context_default_params();
    cp.image_size = image_size;
    cp.sampler = sampler.empty() ? nullptr : sampler.c_str();
    tp_serve::ModelShape shape;
    shape.act_window = tp_model_action_window(model);
    shape.action_dim = tp_model_action_dim(model);
    shape.proprio_dim = tp_model_proprio_dim(model);
    int rc = 0;
    try {
        tp_serve::ContextPool pool(model, contexts, threads, cp, max_queue);
        const std::string name = meta_string(model, "general.name");
        const int size = image_size ? image_size : tp_model_image_size(model);
        std::vector<tp_serve::MetaEntry> meta = {
            {"model", false, 0, name},
            {"architecture", false, 0, meta_string(model, "general.architecture")},
            {"mode", false, 0, shape.proprio_dim > 0 ? "thinkproprio" : "flower"},
            {"action_window", true, shape.act_window, ""},
            {"action_dim", true, shape.action_dim, ""},
            {"proprio_dim", true, shape.proprio_dim, ""},
            {"image_size", true, size, ""},
            {"vocab_size", true, tp_model_vocab_size(model), ""},
            {"sampler", false, 0, sampler.empty() ? "default" : sampler},
            {"runtime_version", false, 0, tp_version()},
            {"contexts", true, contexts, ""},
            {"max_message_bytes", true, static_cast<int64_t>(opt.max_message_bytes), ""},
        };
        const std::string metadata = tp_serve::encode_metadata(meta, opt.keys);
        rc = tp_serve::run_server(pool, shape, metadata, opt, [&](int port) {
            std::string split;
            for (int i = 0; i < pool.contexts(); ++i) split += (i ? "+" : "") + std::to_string(pool.threads_of(i));
            const std::string host = opt.host.find(':') != std::string::npos ? "[" + opt.host + "]" : opt.host;
            std::printf("thinkproprio serve: listening on ws://%s:%d (model %s, %d context%s, threads %s, max "
                        "queue %zu%s)\n", host.c_str(), port, name.c_str(), contexts, contexts == 1 ? "" : "s",
                        split.c_str(), max_queue, opt.token.empty() ? "" : ", bearer token required");
            std::fflush(stdout);
        });
        // Drained: a late second signal must not turn the clean exit into death by signal.
        std::signal(SIGINT, SIG_IGN);
        std::signal(SIGTERM, SIG_IGN);
    } catch (const std::exception& e) {
        std::fprintf(stderr, "thinkproprio serve: error: %s\n", e.what());
        rc = 1;
    }
    tp_model_free(model);
    if (rc == 0) std::fprintf(stderr, "thinkproprio serve: drained, exiting\n");
    return rc;
}

tp_cli::Command cmd("serve", "serve the policy over a websocket (openpi protocol, docs/serve.md)", &serve_main);

}  // namespace
