// Persistent thread pool. Workers 1..n-1 are std::threads; the caller of parallel_for runs chunk 0. A job is
// published by bumping a generation counter; idle workers spin briefly on it (so back-to-back small matmuls do not
// pay a futex wake-up each) and then sleep on a condition variable. The split of [0, n) into chunks depends only on
// n and the pool size.
#include <atomic>
#include <chrono>
#include <condition_variable>
#include <exception>
#include <mutex>
#include <thread>
#include <vector>

#include "base/error.h"
#include "kernels/kernels.h"

#if defined(__x86_64__) || defined(__i386__)
#include <emmintrin.h>
#define TP_PAUSE() _mm_pause()
#else
#define TP_PAUSE() std::this_thread::yield()
#endif

namespace tp {

namespace {
// How long an idle worker (or the waiting caller) spins before blocking.
constexpr auto kSpin = std::chrono::microseconds(50);

// The pool whose chunk the current thread is running (nested parallel_for on it runs serially).
thread_local const void* t_current_pool = nullptr;

struct PoolScope {
    const void* saved;
    explicit PoolScope(const void* p) : saved(t_current_pool) { t_current_pool = p; }
    ~PoolScope() { t_current_pool = saved; }
};

// Busy-wait step: pause at first, then yield, so that with more threads than free cores the thread we wait for
// gets the CPU instead of waiting out a time slice.
inline void spin_pause(int spins) {
    if (spins < 256) TP_PAUSE();
    else std::this_thread::yield();
}

inline void chunk(int64_t n, int parts, int i, int64_t& b, int64_t& e) {
    b = n * i / parts;
    e = n * (i + 1) / parts;
}
}  // namespace

struct ThreadPool::Impl {
    int n_threads = 1;
    std::vector<std::thread> threads;

    std::mutex mu;
    std::condition_variable cv_work, cv_done;
    std::atomic<uint64_t> generation{0};
    std::atomic<int> pending{0};
    std::atomic<bool> stop{false};  // set before the generation bump that announces it

    // The job being run (valid while pending > 0 for this generation).
    const FunctionRef<void(int64_t, int64_t, int)>* fn = nullptr;
    int64_t n = 0;
    int parts = 0;
    std::vector<std::exception_ptr> errors;

    std::mutex call_mu;  // one parallel_for at a time per pool

    void run_chunk(int i) {
        int64_t b, e;
        chunk(n, parts, i, b, e);
        try {
            (*fn)(b, e, i);
        } catch (...) {
            errors[size_t(i)] = std::current_exception();
        }
    }

    void worker(int i, const void* owner) {
        uint64_t seen = 0;
        for (;;) {
            // Wait for a new generation: spin, then sleep.
            uint64_t g = generation.load(std::memory_order_acquire);
            if (g == seen) {
                const auto t0 = std::chrono::steady_clock::now();
                for (int spins = 0; g == seen; ++spins) {
                    spin_pause(spins);
                    g = generation.load(std::memory_order_acquire);
                    if ((spins & 63) == 63 && std::chrono::steady_clock::now() - t0 > kSpin) break;
                }
                if (g == seen) {
                    std::unique_lock<std::mutex> lk(mu);
                    cv_work.wait(lk, [&] { return generation.load(std::memory_order_acquire) != seen; });
                    g = generation.load(std::memory_order_acquire);
                }
            }
            seen = g;
            if (stop.load(std::memory_order_acquire)) return;
            // Every worker checks in for every job (even without a chunk), so none can lag a generation behind
            // and read the next job's fields.
            if (i < parts) {
                PoolScope scope(owner);
                run_chunk(i);
            }
            if (pending.fetch_sub(1, std::memory_order_acq_rel) == 1) {
                std::lock_guard<std::mutex> lk(mu);
                cv_done.notify_one();
            }
        }
    }
};

ThreadPool::ThreadPool(int n_threads) : impl_(nullptr), n_threads_(n_threads) {
    if (n_threads < 1) fail("ThreadPool: n_threads must be >= 1, got ", n_threads);
    impl_ = new Impl;
    impl_->n_threads = n_threads;
    try {
        for (int i = 1; i < n_threads; ++i) impl_->threads.emplace_back([this, i] { impl_->worker(i, this); });
    } catch (...) {
        {
            std::lock_guard<std::mutex> lk(impl_->mu);
            impl_->stop.store(true, std::memory_order_release);
            impl_->generation.fetch_add(1, std::memory_order_acq_rel);
        }
        impl_->cv_work.notify_all();
        for (auto& t : impl_->threads) t.join();
        delete impl_;
        throw;
    }
}

ThreadPool::~ThreadPool() {
    {
        std::lock_guard<std::mutex> lk(impl_->mu);
        impl_->stop.store(true, std::memory_order_release);
        impl_->generation.fetch_add(1, std::memory_order_acq_rel);
    }
    impl_->cv_work.notify_all();
    for (auto& t : impl_->threads) t.join();
    delete impl_;
}

void ThreadPool::parallel_for(int64_t n, FunctionRef<void(int64_t, int64_t, int)> fn) {
    if (n <= 0) return;
    const int parts = int(n < n_threads_ ? n : n_threads_);
    // Single chunk, or called from inside one of this pool's chunks: run the same chunks here, in order.
    if (parts == 1 || t_current_pool == this) {
        for (int i = 0; i < parts; ++i) {
            int64_t b, e;
            chunk(n, parts, i, b, e);
            fn(b, e, i);
        }
        return;
    }
    Impl& im = *impl_;
    std::lock_guard<std::mutex> call_lock(im.call_mu);
    im.fn = &fn;
    im.n = n;
    im.parts = parts;
    im.errors.assign(size_t(parts), nullptr);
    im.pending.store(n_threads_ - 1, std::memory_order_relaxed);
    {
        std::lock_guard<std::mutex> lk(im.mu);
        im.generation.fetch_add(1, std::memory_order_acq_rel);
    }
    im.cv_work.notify_all();

    {
        PoolScope scope(this);
        im.run_chunk(0);
    }

    if (im.pending.load(std::memory_order_acquire) != 0) {
        const auto t0 = std::chrono::steady_clock::now();
        for (int spins = 0; im.pending.load(std::memory_order_acquire) != 0; ++spins) {
            spin_pause(spins);
            if ((spins & 63) == 63 && std::chrono::steady_clock::now() - t0 > kSpin) {
                std::unique_lock<std::mutex> lk(im.mu);
                im.cv_done.wait(lk, [&] { return im.pending.load(std::memory_order_acquire) == 0; });
                break;
            }
        }
    }
    im.fn = nullptr;
    for (auto& e : im.errors)
        if (e) std::rethrow_exception(e);
}

}  // namespace tp
