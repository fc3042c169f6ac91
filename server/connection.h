// One client connection of `thinkproprio serve` (Boost.Beast over Boost.Asio, all on the server's one I/O thread):
// the HTTP request (GET /healthz, or the websocket upgrade with its bearer-token check), then the websocket session:
// the metadata message, requests read as they arrive (a message larger than max_message_bytes is answered with a
// text error and close code 1009 before its payload is buffered further), replies written strictly in request
// order, an idle timer, and the close. Workers finish jobs on their own threads; their answers are posted back here.
#pragma once
#include <chrono>
#include <cstdint>
#include <deque>
#include <map>
#include <memory>
#include <string>

#include <boost/asio.hpp>
#include <boost/beast/core.hpp>
#include <boost/beast/http.hpp>
#include <boost/beast/websocket.hpp>

#include "server/context_pool.h"
#include "server/server.h"

namespace tp_serve {

class Session;

// What every session shares: the options, the pool, the live sessions (for the drain) and the drain state.
struct ServerState {
    ServerState(boost::asio::io_context& c, ContextPool& p, const ServerOptions& o, const ModelShape& s,
                const std::string& m)
        : ioc(c), pool(p), options(o), shape(s), metadata(m) {}
    boost::asio::io_context& ioc;
    ContextPool& pool;
    const ServerOptions& options;
    ModelShape shape;
    std::string metadata;
    uint64_t next_id = 1;
    bool draining = false;
    std::map<uint64_t, std::weak_ptr<Session>> sessions;
    std::function<void()> on_last_session_end;  // set by the drain
    void log(const std::string& line) const;
};

class Session : public std::enable_shared_from_this<Session> {
public:
    Session(boost::asio::ip::tcp::socket socket, ServerState& state);
    void start();
    void begin_drain();  // close once every reply is written
    void force_close();  // cut the TCP connection now

private:
    using WsStream = boost::beast::websocket::stream<boost::beast::tcp_stream>;
    struct Slot {
        uint64_t seq;
        bool ready = false;
        Outcome out;
    };

    void on_http(boost::beast::error_code ec);
    void respond_http(boost::beast::http::status status, const std::string& body, bool bearer_challenge = false);
    bool authorized() const;
    void on_accept(boost::beast::error_code ec);
    void do_read();
    void on_read(boost::beast::error_code ec, size_t n);
    void on_message(const char* data, size_t size, bool text);
    uint64_t push_slot();
    void complete(uint64_t seq, Outcome&& out);
    void flush();
    void on_write(boost::beast::error_code ec);
    void close_when_flushed(boost::beast::websocket::close_code code, const std::string& reason);
    void arm_idle();
    void on_idle(boost::beast::error_code ec);
    void finish();

    ServerState& state_;
    const uint64_t id_;
    std::string peer_;
    WsStream ws_;
    boost::beast::flat_buffer buffer_;
    boost::beast::http::request_parser<boost::beast::http::string_body> parser_;
    boost::asio::steady_timer idle_;
    std::deque<Slot> slots_;
    uint64_t next_seq_ = 0;
    bool upgraded_ = false, reading_ = false, writing_ = false, closing_ = false, finished_ = false;
    bool close_pending_ = false;
    boost::beast::websocket::close_reason close_reason_;
    std::chrono::steady_clock::time_point write_started_;
    uint64_t n_requests_ = 0;
};

}  // namespace tp_serve
