#include "server/context_pool.h"

#include <algorithm>
#include <stdexcept>

namespace tp_serve {
namespace {

double ms_since(std::chrono::steady_clock::time_point t0, std::chrono::steady_clock::time_point t1) {
    return std::chrono::duration<double, std::milli>(t1 - t0).count();
}

std::vector<int32_t> indices(const tp_context* ctx, tp_index_list which) {
    int n = 0;
    tp_last_indices(ctx, 0, which, nullptr, 0, &n);
    std::vector<int> v(static_cast<size_t>(n));
    if (n > 0) tp_last_indices(ctx, 0, which, v.data(), n, &n);
    return std::vector<int32_t>(v.begin(), v.end());
}


}  // namespace

ContextPool::ContextPool(const tp_model* model, int n_contexts, int total_threads, tp_context_params params,
                         size_t max_queue)
    : model_(model), max_queue_(max_queue) {
    if (n_contexts < 1 || total_threads < n_contexts)
        throw std::runtime_error("need at least one context and one thread per context (contexts " +
                                 std::to_string(n_contexts) + ", threads " + std::to_string(total_threads) + ")");
    if (max_queue < 1) throw std::runtime_error("the queue bound must be at least 1");
    shape_.act_window = tp_model_action_window(model);
    shape_.action_dim = tp_model_action_dim(model);
    shape_.proprio_dim = tp_model_proprio_dim(model);
    for (int i = 0; i < n_contexts; ++i) {
        threads_.push_back(total_threads / n_contexts + (i < total_threads % n_contexts ? 1 : 0));
        auto w = std::make_unique<Worker>();
        tp_context_params p = params;
        p.n_threads = threads_.back();
        p.abort_callback = [](void* data) { return static_cast<Worker*>(data)->abort.load() ? 1 : 0; };
        p.abort_callback_data = w.get();
        if (tp_context_new(model, p, &w->ctx) != TP_OK) {
            const std::string why = tp_last_error(nullptr);
            for (auto& made : workers_) tp_context_free(made->ctx);
            throw std::runtime_error("context " + std::to_string(i) + ": " + why);
        }
        workers_.push_back(std::move(w));
    }
    for (auto& w : workers_) {
        Worker* wp = w.get();
        w->thread = std::thread([this, wp] { worker_loop(*wp); });
    }
}

ContextPool::~ContextPool() {
    drain();
    {
        std::lock_guard<std::mutex> lock(mu_);
        stop_ = true;
    }
    cv_.notify_all();
    for (auto& w : workers_) {
        w->thread.join();
        tp_context_free(w->ctx);
    }
}

ContextPool::Admission ContextPool::submit(std::unique_ptr<Job>& job) {
    std::unique_ptr<Job> evicted;
    {
        std::lock_guard<std::mutex> lock(mu_);
        if (draining_) return Admission::ShuttingDown;
        const uint64_t c = job->connection;
        auto it = waiting_.find(c);
        const size_t mine = it == waiting_.end() ? 0 : it->second.size();
        if (n_waiting_ >= max_queue_) {
            auto longest = waiting_.end();
            for (auto q = waiting_.begin(); q != waiting_.end(); ++q)
                if (q->first != c && (longest == waiting_.end() || q->second.size() > longest->second.size()))
                    longest = q;
            if (longest == waiting_.end() || longest->second.size() < mine + 2) return Admission::Busy;
            evicted = std::move(longest->second.back());
            longest->second.pop_back();
            --n_waiting_;
            // (longest keeps at least mine + 1 >= 1 waiting requests, so it stays in ready_ or running)
        }
        auto& q = waiting_[c];
        q.push_back(std::move(job));
        ++n_waiting_;
        if (q.size() == 1 && !running_.count(c)) ready_.push_back(c);
    }
    cv_.notify_one();
    if (evicted) evicted->done({true, busy_message()});
    return Admission::Queued;
}

std::string ContextPool::busy_message() const {
    return "busy: the server's queue is full (" + std::to_string(max_queue_) +
           " waiting requests, --max-queue); retry later";
}

void ContextPool::cancel_connection(uint64_t connection) {
    std::deque<std::unique_ptr<Job>> dropped;  // destroyed outside the lock
    std::lock_guard<std::mutex> lock(mu_);
    auto it = waiting_.find(connection);
    if (it != waiting_.end()) {
        n_waiting_ -= it->second.size();
        dropped = std::move(it->second);
        waiting_.erase(it);
        ready_.erase(std::remove(ready_.begin(), ready_.end(), connection), ready_.end());
    }
    for (auto& w : workers_)
        if (w->connection == connection) w->abort = true;
}

void ContextPool::drain() {
    std::vector<std::unique_ptr<Job>> refused;
    {
        std::lock_guard<std::mutex> lock(mu_);
        draining_ = true;
        for (auto& [c, q] : waiting_)
            for (auto& j : q) refused.push_back(std::move(j));
        waiting_.clear();
        ready_.clear();
        n_waiting_ = 0;
    }
    for (auto& j : refused) j->done({true, "shutting down: the server is stopping and did not start this request"});
}

bool ContextPool::idle() const {
    std::lock_guard<std::mutex> lock(mu_);
    return n_waiting_ == 0 && running_.empty();
}

void ContextPool::wait_idle() {
    std::unique_lock<std::mutex> lock(mu_);
    idle_cv_.wait(lock, [&] { return running_.empty(); });
}

void ContextPool::worker_loop(Worker& w) {
    std::unique_lock<std::mutex> lock(mu_);
    for (;;) {
        cv_.wait(lock, [&] { return stop_ || !ready_.empty(); });
        if (ready_.empty()) return;  // stop_
        const uint64_t c = ready_.front();
        ready_.pop_front();
        auto it = waiting_.find(c);
        std::unique_ptr<Job> job = std::move(it->second.front());
        it->second.pop_front();
        if (it->second.empty()) waiting_.erase(it);
        --n_waiting_;
        running_.insert(c);
        w.connection = c;
        w.abort = false;
        lock.unlock();

        Outcome out;
        try {
            out = run_job(w, *job);
        } catch (const std::exception& e) {  // (out of memory in the reply): this request fails, the worker stays
            out = {true, std::string("error: the server could not answer the request: ") + e.what()};
        }
        // done before the connection's next job can start, and before wait_idle returns
        if (!w.abort.load() && job->done) job->done(std::move(out));
        job.reset();
        lock.lock();
        running_.erase(c);
        w.connection = 0;
        if (waiting_.count(c)) {
            ready_.push_back(c);
            cv_.notify_one();
        }
        if (running_.empty()) idle_cv_.notify_all();
    }
}

Outcome ContextPool::run_job(Worker& w, Job& job) {
    const Request& r = job.request;
    tp_observation o{};
    o.static_view = {r.image.rgb.data(), r.image.size, r.image.size, 3, 0};
    o.gripper_view = {r.wrist_image.rgb.data(), r.wrist_image.size, r.wrist_image.size, 3, 0};
    o.instruction = r.prompt.c_str();
    o.proprio = r.state.empty() ? nullptr : r.state.data();
    o.n_proprio = static_cast<int>(r.state.size());
    o.noise = r.noise.empty() ? nullptr : r.noise.data();
    o.seed = r.seed;

    Prediction p;
    p.actions.resize(static_cast<size_t>(shape_.act_window) * shape_.action_dim);
    const auto t0 = std::chrono::steady_clock::now();
    const tp_status st = tp_predict(w.ctx, &o, p.actions.data(), p.actions.size());
    const auto t1 = std::chrono::steady_clock::now();
    if (st != TP_OK)  // (TP_ERR_ABORTED: the connection is gone and nobody reads this)
        return {true, std::string("error: ") + tp_status_string(st) + ": " + tp_last_error(w.ctx)};
    tp_result res{};
    tp_last_result(w.ctx, 0, &res);
    p.kept = indices(w.ctx, TP_INDICES_KEPT);
    p.kept_instruction = indices(w.ctx, TP_INDICES_KEPT_INSTRUCTION);
    p.kept_proprio = indices(w.ctx, TP_INDICES_KEPT_PROPRIO);
    p.timing_ms = {{"infer_ms", ms_since(t0, t1)},        {"queue_ms", ms_since(job.enqueued, t0)},
                   {"preprocess_ms", res.ms_preprocess}, {"vision_ms", res.ms_vision},
                   {"selector_ms", res.ms_selector},     {"encoder_ms", res.ms_encoder},
                   {"action_ms", res.ms_action},         {"sampler_ms", res.ms_sampler},
                   {"total_ms", res.ms_total}};
    return {false, encode_reply(p, shape_)};
}

}  // namespace tp_serve
