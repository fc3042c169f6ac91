// `thinkproprio serve`: an openpi-compatible websocket policy server over one loaded model (docs/serve.md).
// tools/serve.cpp parses the command line and calls run_server; everything here uses the C API only.
#pragma once
#include <cstddef>
#include <functional>
#include <string>

#include "server/context_pool.h"
#include "server/protocol.h"

namespace tp_serve {

struct ServerOptions {
    std::string host = "127.0.0.1";
    int port = 8000;                          // 0: any free port (on_listening says which)
    size_t max_message_bytes = 16u << 20;     // larger requests get a text error, then close code 1009
    double idle_timeout_s = 300;              // a connection with nothing to do for this long is closed
    double handshake_timeout_s = 10;          // HTTP request, websocket handshake and close handshake
    double drain_timeout_s = 60;              // after SIGINT / SIGTERM: connections still open then are cut
    std::string token;                        // non-empty: the handshake must carry "Authorization: Bearer <token>"
    KeyMap keys;
    bool quiet = false;                       // no per-connection log lines on stderr
};

// Listens, serves until SIGINT or SIGTERM, then drains: no new connections or requests, running requests finish
// and their replies are sent, waiting ones are answered "shutting down", connections are closed (1001). Returns 0
// when drained, 1 when the address cannot be bound (the message on stderr). metadata is the msgpack map sent on
// connect; on_listening gets the bound port once the socket listens.
int run_server(ContextPool& pool, const ModelShape& shape, const std::string& metadata, const ServerOptions& options,
               const std::function<void(int port)>& on_listening);

}  // namespace tp_serve
