#include "server/server.h"

#include <csignal>
#include <cstdio>

#include "server/connection.h"

namespace tp_serve {

namespace beast = boost::beast;
namespace net = boost::asio;
using tcp = net::ip::tcp;

namespace {

class Listener {
public:
    Listener(ServerState& state, tcp::acceptor& acceptor) : state_(state), acceptor_(acceptor) {}
    void accept() {
        acceptor_.async_accept([this](beast::error_code ec, tcp::socket socket) {
            if (ec) return;  // closed by the drain
            if (!state_.draining) std::make_shared<Session>(std::move(socket), state_)->start();
            accept();
        });
    }

private:
    ServerState& state_;
    tcp::acceptor& acceptor_;
};

}  // namespace

int run_server(ContextPool& pool, const ModelShape& shape, const std::string& metadata, const ServerOptions& options,
               const std::function<void(int port)>& on_listening) {
    net::io_context ioc(1);
    ServerState state(ioc, pool, options, shape, metadata);
    auto keep_running = net::make_work_guard(ioc);  // until the drain ends (a job may be running with no I/O pending)

    tcp::acceptor acceptor(ioc);
    beast::error_code ec;
    // A numeric address as it is; a name (localhost) through the resolver, its first address.
    tcp::endpoint endpoint;
    const auto address = net::ip::make_address(options.host, ec);
    if (!ec) {
        endpoint = tcp::endpoint(address, static_cast<unsigned short>(options.port));
    } else {
        tcp::resolver resolver(ioc);
        const auto found = resolver.resolve(options.host, std::to_string(options.port), ec);
        if (ec || found.empty()) {
            std::fprintf(stderr, "thinkproprio serve: --host %s: %s\n", options.host.c_str(),
                         ec ? ec.message().c_str() : "no address");
            return 1;
        }
        endpoint = found.begin()->endpoint();
    }
    acceptor.open(endpoint.protocol(), ec);
    if (!ec) acceptor.set_option(net::socket_base::reuse_address(true), ec);
    if (!ec) acceptor.bind(endpoint, ec);
    if (!ec) acceptor.listen(net::socket_base::max_listen_connections, ec);
    if (ec) {
        std::fprintf(stderr, "thinkproprio serve: cannot listen on %s:%d: %s\n", options.host.c_str(), options.port,
                     ec.message().c_str());
        return 1;
    }
    Listener listener(state, acceptor);
    listener.accept();
    on_listening(acceptor.local_endpoint().port());

    // SIGINT / SIGTERM: drain. A second signal cuts the remaining connections at once.
    net::signal_set signals(ioc, SIGINT, SIGTERM);
    net::steady_timer deadline(ioc);
    std::function<void()> cut_all = [&] {
        for (auto& [id, weak] : state.sessions)
            if (auto s = weak.lock()) s->force_close();
    };
    std::function<void(const beast::error_code&, int)> on_signal = [&](const beast::error_code& e, int sig) {
        if (e) return;
        if (state.draining) {
            state.log("second signal: cutting the remaining connections");
            cut_all();
            return;
        }
        state.log(std::string("signal ") + (sig == SIGINT ? "SIGINT" : "SIGTERM") +
                  ": draining (running requests finish, no new ones)");
        state.draining = true;
        acceptor.close();
        pool.drain();  // waiting requests: answered "shutting down" (posted back here)
        state.on_last_session_end = [&] {
            keep_running.reset();
            deadline.cancel();
            signals.cancel();
        };
        deadline.expires_after(std::chrono::duration_cast<std::chrono::steady_clock::duration>(
            std::chrono::duration<double>(options.drain_timeout_s)));
        deadline.async_wait([&](const beast::error_code& te) {
            if (te) return;
            state.log("drain timeout: cutting the remaining connections");
            cut_all();
        });
        std::vector<std::shared_ptr<Session>> live;
        for (auto& [id, weak] : state.sessions)
            if (auto s = weak.lock()) live.push_back(s);
        for (auto& s : live) s->begin_drain();
        if (state.sessions.empty()) state.on_last_session_end();
        else signals.async_wait(on_signal);
    };
    signals.async_wait(on_signal);
    ioc.run();
    pool.wait_idle();  // no worker may post to ioc once it is gone
    return 0;
}

}  // namespace tp_serve
