// Persistent thread pool with dynamically claimed chunks. Workers 1..n-1 are std::threads; the caller of
// parallel_for is slot 0. [0, n) is cut into chunks of `grain` indices, a split that depends only on n and grain.
//
// Why dynamic: with one static chunk per thread, the caller had to wait for every worker to wake up and run its
// chunk; on a loaded machine a descheduled worker cost a whole scheduler time slice per call (the action head's
// ~500 small matmuls per chunk went from 0.1 s to 2-3 s). Now the caller claims chunks too and never waits for a
// worker that has not started: it waits only for chunks already claimed (and running).
//
// Protocol. A job is announced by bumping `generation` (idle workers spin briefly on it, so back-to-back small
// matmuls do not pay a futex wake-up each, then sleep on a condition variable). Chunks are claimed from `claim`,
// one 64-bit word: the job's tag (the generation's low 32 bits) and the count of chunks not yet claimed. A claim is
// a compare-exchange that decrements the count only while the tag is the claimer's job, so a late worker that
// still holds an old generation claims nothing. The job's fields (fn, n, grain, chunks) are read only after a
// successful claim: the caller cannot return while a claimed chunk is unfinished, so they are still valid.
// `done` counts finished chunks; the caller returns when it equals the job's chunk count.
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
// At most this many chunks per job (the count lives in 32 bits of the claim word); more raise the grain.
constexpr int64_t kMaxChunks = int64_t(1) << 30;

// The pool whose chunk the current thread is running and its slot there (a nested parallel_for on that pool runs
// serially, in the same slot).
thread_local const void* t_current_pool = nullptr;
thread_local int t_current_slot = 0;

struct PoolScope {
    const void* saved_pool;
    int saved_slot;
    PoolScope(const void* p, int slot) : saved_pool(t_current_pool), saved_slot(t_current_slot) {
        t_current_pool = p;
        t_current_slot = slot;
    }
    ~PoolScope() {
        t_current_pool = saved_pool;
        t_current_slot = saved_slot;
    }
};

// Busy-wait step: pause at first, then yield, so that with more threads than free cores the thread we wait for
// gets the CPU instead of waiting out a time slice.
inline void spin_pause(int spins) {
    if (spins < 256) TP_PAUSE();
    else std::this_thread::yield();
}

inline uint32_t tag_of(uint64_t generation) { return static_cast<uint32_t>(generation); }
}  // namespace

struct ThreadPool::Impl {
    int n_threads = 1;
    std::vector<std::thread> threads;

    std::mutex mu;
    std::condition_variable cv_work, cv_done;
    std::atomic<uint64_t> generation{0};
    std::atomic<uint64_t> claim{0};  // (job tag << 32) | chunks not yet claimed
    std::atomic<uint32_t> done{0};   // chunks of the current job finished
    std::atomic<bool> stop{false};   // set before the generation bump that announces it
    std::atomic<bool> paused{false};  // tests: workers wait before claiming (pause_workers_for_testing)

    // The job being run: written by the caller before it publishes `claim`, read by others only after a claim.
    const FunctionRef<void(int64_t, int64_t, int)>* fn = nullptr;
    int64_t n = 0, grain = 1;
    uint32_t chunks = 0;
    // The lowest failing chunk's exception.
    std::mutex error_mu;
    std::exception_ptr error;
    uint32_t error_chunk = 0;

    std::mutex call_mu;  // one parallel_for at a time per pool

    // Claims one chunk of the job tagged `tag`; false when none is left or the job is no longer current.
    bool try_claim(uint32_t tag, uint32_t& chunk) {
        uint64_t w = claim.load(std::memory_order_acquire);
        while (static_cast<uint32_t>(w >> 32) == tag && static_cast<uint32_t>(w) != 0) {
            if (claim.compare_exchange_weak(w, w - 1, std::memory_order_acq_rel, std::memory_order_acquire)) {
                chunk = chunks - static_cast<uint32_t>(w);  // fields are valid now: ascending chunk order
                return true;
            }
        }
        return false;
    }

    void record_error(uint32_t chunk) {
        std::lock_guard<std::mutex> lk(error_mu);
        if (!error || chunk < error_chunk) {
            error = std::current_exception();
            error_chunk = chunk;
        }
    }

    // Runs chunk i (claimed) in `slot`; returns true when it was the job's last chunk to finish.
    bool run_chunk(uint32_t i, int slot) {
        const int64_t b = int64_t(i) * grain, e = b + grain < n ? b + grain : n;
        const uint32_t total = chunks;  // read before `done` lets the caller return
        try {
            (*fn)(b, e, slot);
        } catch (...) {
            record_error(i);
        }
        return done.fetch_add(1, std::memory_order_acq_rel) + 1 == total;
    }

    void worker(int slot, const void* owner) {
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
            while (paused.load(std::memory_order_acquire) && !stop.load(std::memory_order_acquire))
                std::this_thread::sleep_for(std::chrono::microseconds(100));
            PoolScope scope(owner, slot);
            uint32_t chunk;
            while (try_claim(tag_of(g), chunk))
                if (run_chunk(chunk, slot)) {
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

void ThreadPool::pause_workers_for_testing(bool paused) { impl_->paused.store(paused, std::memory_order_release); }

void ThreadPool::parallel_for(int64_t n, int64_t grain, FunctionRef<void(int64_t, int64_t, int)> fn) {
    if (n <= 0) return;
    if (grain < 1) grain = 1;
    if ((n + grain - 1) / grain > kMaxChunks) grain = (n + kMaxChunks - 1) / kMaxChunks;
    const uint32_t chunks = static_cast<uint32_t>((n + grain - 1) / grain);
    // One chunk, one thread, or called from inside one of this pool's chunks: run the chunks here, in order, in
    // this thread's slot; an exception still lets the later chunks run, as on the threaded path.
    const bool nested = t_current_pool == this;
    if (chunks == 1 || n_threads_ == 1 || nested) {
        const int slot = nested ? t_current_slot : 0;
        PoolScope scope(this, slot);
        std::exception_ptr first;
        for (uint32_t i = 0; i < chunks; ++i) {
            const int64_t b = int64_t(i) * grain, e = b + grain < n ? b + grain : n;
            try {
                fn(b, e, slot);
            } catch (...) {
                if (!first) first = std::current_exception();
            }
        }
        if (first) std::rethrow_exception(first);
        return;
    }
    Impl& im = *impl_;
    std::lock_guard<std::mutex> call_lock(im.call_mu);
    im.fn = &fn;
    im.n = n;
    im.grain = grain;
    im.chunks = chunks;
    im.error = nullptr;
    im.done.store(0, std::memory_order_relaxed);
    // The claim word first (release: the fields above come with it), then the announcement.
    const uint64_t g = im.generation.load(std::memory_order_relaxed) + 1;
    im.claim.store((uint64_t(tag_of(g)) << 32) | chunks, std::memory_order_release);
    {
        std::lock_guard<std::mutex> lk(im.mu);
        im.generation.store(g, std::memory_order_release);
    }
    im.cv_work.notify_all();

    {
        PoolScope scope(this, 0);
        uint32_t chunk;
        while (im.try_claim(tag_of(g), chunk)) im.run_chunk(chunk, 0);
    }

    // Every chunk is claimed: wait for the ones still running on workers.
    if (im.done.load(std::memory_order_acquire) != chunks) {
        const auto t0 = std::chrono::steady_clock::now();
        for (int spins = 0; im.done.load(std::memory_order_acquire) != chunks; ++spins) {
            spin_pause(spins);
            if ((spins & 63) == 63 && std::chrono::steady_clock::now() - t0 > kSpin) {
                std::unique_lock<std::mutex> lk(im.mu);
                im.cv_done.wait(lk, [&] { return im.done.load(std::memory_order_acquire) == chunks; });
                break;
            }
        }
    }
    im.fn = nullptr;
    if (im.error) {
        std::exception_ptr e = im.error;
        im.error = nullptr;
        std::rethrow_exception(e);
    }
}

}  // namespace tp
