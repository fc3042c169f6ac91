// The pool of predict contexts behind `thinkproprio serve`: one loaded model, N contexts each driven by its own worker
// thread, and a fair bounded queue between the connections and the workers.
//
// Fairness: a connection has at most one request in flight (so its replies come back in order) and the workers take
// the connections that have a waiting request in round-robin order, so a client that pipelines many requests gets
// the same share as one that sends them one at a time. The bound (max_queue) counts waiting requests of all
// connections; when it is reached, a request is refused as busy, unless another connection holds at least two more
// waiting requests than the new request's connection would: then that connection's newest waiting request is
// refused instead (longest-queue drop), so one flooding client cannot lock the others out.
#pragma once
#include <atomic>
#include <chrono>
#include <condition_variable>
#include <cstdint>
#include <deque>
#include <functional>
#include <map>
#include <memory>
#include <mutex>
#include <set>
#include <string>
#include <thread>
#include <vector>

#include "server/protocol.h"
#include "thinkproprio.h"

namespace tp_serve {

// The answer to one request: a binary reply, or a text message (an error, "busy", "shutting down").
struct Outcome {
    bool text = false;
    std::string payload;
};

struct Job {
    uint64_t connection = 0;
    Request request;
    std::chrono::steady_clock::time_point enqueued;
    // Called exactly once, from a worker or from the thread that evicts or drains the job; not when the job's
    // connection is cancelled.
    std::function<void(Outcome&&)> done;
};

class ContextPool {
public:
    // n_contexts contexts on model, total_threads split between them (the first total % n get one more); params
    // gives everything else (sampler, image size). Throws std::runtime_error with the
    // library's message when a context cannot be made.
    ContextPool(const tp_model* model, int n_contexts, int total_threads, tp_context_params params, size_t max_queue);
    ~ContextPool();  // drain() then joins the workers
    ContextPool(const ContextPool&) = delete;
    ContextPool& operator=(const ContextPool&) = delete;

    enum class Admission { Queued, Busy, ShuttingDown };
    // On Queued the pool owns the job (done is called later); otherwise the caller keeps it and answers itself.
    Admission submit(std::unique_ptr<Job>& job);
    // The connection is gone: drop its waiting requests and abort its running one (its done is not called).
    void cancel_connection(uint64_t connection);
    // Refuse new requests; waiting ones are answered "shutting down"; running ones finish.
    void drain();
    // True when nothing is waiting or running.
    bool idle() const;
    // Blocks until no job is running and every done callback of a finished job has returned (after drain(): the
    // point from which no done callback is called any more).
    void wait_idle();
    // The text a refused request gets.
    std::string busy_message() const;
    int threads_of(int context) const { return threads_[context]; }
    int contexts() const { return static_cast<int>(workers_.size()); }

private:
    struct Worker {
        tp_context* ctx = nullptr;
        std::thread thread;
        std::atomic<bool> abort{false};
        uint64_t connection = 0;  // the connection whose job runs (under mu_), 0: none
    };
    void worker_loop(Worker& w);
    Outcome run_job(Worker& w, Job& job);

    const tp_model* model_;
    ModelShape shape_;
    size_t max_queue_;
    std::vector<int> threads_;
    std::vector<std::unique_ptr<Worker>> workers_;

    mutable std::mutex mu_;
    std::condition_variable cv_, idle_cv_;
    std::map<uint64_t, std::deque<std::unique_ptr<Job>>> waiting_;  // per connection, in arrival order
    std::deque<uint64_t> ready_;  // connections with a waiting request and none running, in turn order
    std::set<uint64_t> running_;  // connections with a request on a worker
    size_t n_waiting_ = 0;
    bool draining_ = false, stop_ = false;
};

}  // namespace tp_serve
