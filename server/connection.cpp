#include "server/connection.h"

#include <cctype>
#include <cstdio>
#include <cstring>

namespace tp_serve {

namespace beast = boost::beast;
namespace http = beast::http;
namespace websocket = beast::websocket;
namespace net = boost::asio;
using tcp = net::ip::tcp;

namespace {

// A connection whose unsent replies reach this many stops reading requests until the client reads some (TCP
// back-pressure then holds a client that sends without reading).
constexpr size_t kMaxUnsentReplies = 32;
constexpr size_t kReadChunk = 64 * 1024;

std::chrono::steady_clock::duration seconds(double s) {
    return std::chrono::duration_cast<std::chrono::steady_clock::duration>(std::chrono::duration<double>(s));
}

// Constant-time comparison: the time taken does not tell how much of a guessed token was right.
// (The length is not hidden.)
bool same_secret(const std::string& a, const std::string& b) {
    if (a.size() != b.size()) return false;
    unsigned char diff = 0;
    for (size_t i = 0; i < a.size(); ++i) diff |= static_cast<unsigned char>(a[i] ^ b[i]);
    return diff == 0;
}

bool iequals_prefix(const std::string& s, const char* prefix) {
    size_t i = 0;
    for (; prefix[i]; ++i)
        if (i >= s.size() || std::tolower(static_cast<unsigned char>(s[i])) != prefix[i]) return false;
    return true;
}

}  // namespace

void ServerState::log(const std::string& line) const {
    if (!options.quiet) std::fprintf(stderr, "thinkproprio serve: %s\n", line.c_str());
}

Session::Session(tcp::socket socket, ServerState& state)
    : state_(state), id_(state.next_id++), ws_(std::move(socket)), idle_(state.ioc) {
    beast::error_code ec;
    const auto ep = beast::get_lowest_layer(ws_).socket().remote_endpoint(ec);
    peer_ = ec ? "?" : ep.address().to_string() + ":" + std::to_string(ep.port());
}

void Session::start() {
    state_.sessions[id_] = weak_from_this();
    parser_.header_limit(16 * 1024);
    parser_.body_limit(4 * 1024);
    beast::get_lowest_layer(ws_).expires_after(seconds(state_.options.handshake_timeout_s));
    http::async_read(ws_.next_layer(), buffer_, parser_,
                     [self = shared_from_this()](beast::error_code ec, size_t) { self->on_http(ec); });
}

bool Session::authorized() const {
    if (state_.options.token.empty()) return true;
    const auto& req = parser_.get();
    auto it = req.find(http::field::authorization);
    if (it == req.end()) return false;
    const std::string v(it->value().data(), it->value().size());
    // "Bearer <token>"; openpi's client sends "Api-Key <token>", accepted as the same secret.
    for (const char* scheme : {"bearer ", "api-key "})
        if (iequals_prefix(v, scheme)) return same_secret(v.substr(std::strlen(scheme)), state_.options.token);
    return false;
}

void Session::on_http(beast::error_code ec) {
    if (ec) return finish();  // timeout, a closed socket or a malformed / oversized HTTP request
    const auto& req = parser_.get();
    if (!websocket::is_upgrade(req)) {
        if (req.method() == http::verb::get && req.target() == "/healthz")
            return respond_http(state_.draining ? http::status::service_unavailable : http::status::ok,
                                state_.draining ? "draining\n" : "OK\n");
        return respond_http(http::status::not_found,
                            "thinkproprio serve: a websocket policy server (openpi protocol); GET /healthz for health\n");
    }
    if (!authorized()) {
        state_.log("refused " + peer_ + ": missing or wrong bearer token");
        return respond_http(http::status::unauthorized, "missing or wrong bearer token\n", true);
    }
    if (state_.draining) return respond_http(http::status::service_unavailable, "the server is shutting down\n");

    beast::get_lowest_layer(ws_).expires_never();  // the websocket stream has its own timeouts
    websocket::stream_base::timeout t;
    t.handshake_timeout = seconds(state_.options.handshake_timeout_s);
    t.idle_timeout = websocket::stream_base::none();  // our idle timer counts requests, not bytes (arm_idle)
    t.keep_alive_pings = false;
    ws_.set_option(t);
    ws_.set_option(websocket::stream_base::decorator(
        [](websocket::response_type& res) { res.set(http::field::server, "thinkproprio-serve"); }));
    // Unlimited here: on_read counts each message's bytes itself, so it can answer an oversized one with a text
    // message before closing (Beast's own limit would close at once).
    ws_.read_message_max(0);
    ws_.async_accept(req, [self = shared_from_this()](beast::error_code e) { self->on_accept(e); });
}

void Session::respond_http(http::status status, const std::string& body, bool bearer_challenge) {
    auto res = std::make_shared<http::response<http::string_body>>(status, parser_.get().version());
    res->set(http::field::server, "thinkproprio-serve");
    res->set(http::field::content_type, "text/plain");
    if (bearer_challenge) res->set(http::field::www_authenticate, "Bearer");
    res->keep_alive(false);
    res->body() = body;
    res->prepare_payload();
    http::async_write(ws_.next_layer(), *res, [self = shared_from_this(), res](beast::error_code, size_t) {
        beast::error_code ignored;
        beast::get_lowest_layer(self->ws_).socket().shutdown(tcp::socket::shutdown_send, ignored);
        self->finish();
    });
}

void Session::on_accept(beast::error_code ec) {
    if (ec) return finish();
    upgraded_ = true;
    state_.log("connection " + std::to_string(id_) + " from " + peer_);
    buffer_.consume(buffer_.size());
    const uint64_t seq = push_slot();
    complete(seq, Outcome{false, state_.metadata});
    arm_idle();
    do_read();
}

void Session::do_read() {
    if (reading_ || closing_ || close_pending_ || finished_ || slots_.size() >= kMaxUnsentReplies) return;
    reading_ = true;
    ws_.async_read_some(buffer_, kReadChunk,
                        [self = shared_from_this()](beast::error_code ec, size_t n) { self->on_read(ec, n); });
}

void Session::on_read(beast::error_code ec, size_t) {
    reading_ = false;
    if (ec) return finish();  // the client closed, went away, or broke the protocol
    const size_t max = state_.options.max_message_bytes;
    if (buffer_.size() > max) {
        // Stop reading this message: answer, then close (the close handshake discards the rest of it).
        const uint64_t seq = push_slot();
        complete(seq, Outcome{true, "error: message larger than --max-message-bytes (" + std::to_string(max) +
                                        " bytes; already " + std::to_string(buffer_.size()) + " received)"});
        buffer_.consume(buffer_.size());
        close_when_flushed(websocket::close_code::too_big, "message too big");
        return;
    }
    if (!ws_.is_message_done()) return do_read();
    const auto data = buffer_.cdata();
    on_message(static_cast<const char*>(data.data()), data.size(), ws_.got_text());
    buffer_.consume(buffer_.size());
    arm_idle();
    do_read();
}

void Session::on_message(const char* data, size_t size, bool text) {
    ++n_requests_;
    const uint64_t seq = push_slot();
    if (text) return complete(seq, Outcome{true, "error: requests are binary msgpack messages, got a text message"});
    if (state_.draining) return complete(seq, Outcome{true, "shutting down: the server is stopping"});
    auto job = std::make_unique<Job>();
    try {
        job->request = decode_request(data, size, state_.options.keys, state_.shape);
    } catch (const RequestError& e) {
        return complete(seq, Outcome{true, std::string("error: ") + e.what()});
    } catch (const std::exception& e) {  // (out of memory): this request fails, the server stays up
        return complete(seq, Outcome{true, std::string("error: the server could not take the request: ") + e.what()});
    }
    job->connection = id_;
    job->enqueued = std::chrono::steady_clock::now();
    job->done = [weak = weak_from_this(), seq, &ioc = state_.ioc](Outcome&& out) {
        net::post(ioc, [weak, seq, out = std::move(out)]() mutable {
            if (auto self = weak.lock()) self->complete(seq, std::move(out));
        });
    };
    switch (state_.pool.submit(job)) {
        case ContextPool::Admission::Queued: break;
        case ContextPool::Admission::Busy: complete(seq, Outcome{true, state_.pool.busy_message()}); break;
        case ContextPool::Admission::ShuttingDown:
            complete(seq, Outcome{true, "shutting down: the server is stopping"});
            break;
    }
}

uint64_t Session::push_slot() {
    slots_.push_back(Slot{next_seq_, false, {}});
    return next_seq_++;
}

void Session::complete(uint64_t seq, Outcome&& out) {
    for (Slot& s : slots_)
        if (s.seq == seq) {
            s.ready = true;
            s.out = std::move(out);
            break;
        }
    flush();
}

void Session::flush() {
    if (writing_ || finished_ || closing_) return;
    if (slots_.empty() || !slots_.front().ready) {
        if (slots_.empty() && (close_pending_ || state_.draining)) {
            if (!close_pending_) close_reason_ = websocket::close_reason(websocket::close_code::going_away,
                                                                         "server shutting down");
            closing_ = true;
            idle_.cancel();
            ws_.async_close(close_reason_, [self = shared_from_this()](beast::error_code) { self->finish(); });
        }
        return;
    }
    writing_ = true;
    write_started_ = std::chrono::steady_clock::now();
    ws_.text(slots_.front().out.text);
    ws_.async_write(net::buffer(slots_.front().out.payload),
                    [self = shared_from_this()](beast::error_code ec, size_t) { self->on_write(ec); });
}

void Session::on_write(beast::error_code ec) {
    writing_ = false;
    if (ec) return finish();
    slots_.pop_front();
    arm_idle();
    flush();
    do_read();  // (it may have paused at kMaxUnsentReplies)
}

void Session::close_when_flushed(websocket::close_code code, const std::string& reason) {
    close_pending_ = true;
    close_reason_ = websocket::close_reason(code, reason);
    flush();
}

void Session::begin_drain() {
    if (!upgraded_) return force_close();  // still in its HTTP request: nothing of it has started
    flush();
}

void Session::force_close() {
    beast::error_code ignored;
    beast::get_lowest_layer(ws_).socket().close(ignored);
}

void Session::arm_idle() {
    if (closing_ || finished_) return;
    idle_.expires_after(seconds(state_.options.idle_timeout_s));
    idle_.async_wait([self = shared_from_this()](beast::error_code ec) { self->on_idle(ec); });
}

void Session::on_idle(beast::error_code ec) {
    if (ec || closing_ || finished_) return;  // re-armed or cancelled
    if (writing_ && std::chrono::steady_clock::now() - write_started_ >= seconds(state_.options.idle_timeout_s)) {
        state_.log("connection " + std::to_string(id_) + ": the client has not read a reply for " +
                   std::to_string(state_.options.idle_timeout_s) + " s; cutting it");
        return force_close();
    }
    if (!slots_.empty()) return arm_idle();  // a request is waiting or running: not idle
    state_.log("connection " + std::to_string(id_) + ": idle, closing");
    close_when_flushed(websocket::close_code::normal, "idle timeout");
}

void Session::finish() {
    if (finished_) return;
    finished_ = true;
    idle_.cancel();
    state_.pool.cancel_connection(id_);
    beast::error_code ignored;
    beast::get_lowest_layer(ws_).socket().close(ignored);
    if (upgraded_)
        state_.log("connection " + std::to_string(id_) + " closed after " + std::to_string(n_requests_) + " requests");
    state_.sessions.erase(id_);
    if (state_.sessions.empty() && state_.on_last_session_end) state_.on_last_session_end();
}

}  // namespace tp_serve
