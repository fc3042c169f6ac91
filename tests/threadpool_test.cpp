// ThreadPool: chunks fixed by n and grain (never by the pool size), every index exactly once, slots, exceptions
// re-thrown, nested and concurrent use, many quick jobs in a row (lost wake-ups would hang here), a stalled or slow
// worker never holding up the caller, and per-chunk results identical for every pool size.
#include <gtest/gtest.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cstring>
#include <mutex>
#include <set>
#include <stdexcept>
#include <string>
#include <thread>
#include <vector>

#include "base/error.h"
#include "kernels/kernels.h"

namespace {

using tp::ThreadPool;

struct Chunk {
    int64_t b, e;
    int worker;
};

std::vector<Chunk> record(ThreadPool& pool, int64_t n, int64_t grain = 1) {
    std::mutex mu;
    std::vector<Chunk> chunks;
    pool.parallel_for(n, grain, [&](int64_t b, int64_t e, int w) {
        std::lock_guard<std::mutex> lk(mu);
        chunks.push_back({b, e, w});
    });
    std::sort(chunks.begin(), chunks.end(), [](const Chunk& a, const Chunk& c) { return a.b < c.b; });
    return chunks;
}

TEST(ThreadPool, RejectsZeroThreads) {
    EXPECT_THROW(ThreadPool(0), tp::Error);
    EXPECT_THROW(ThreadPool(-3), tp::Error);
}

TEST(ThreadPool, ZeroWorkCallsNothing) {
    for (int t : {1, 2, 3}) {
        ThreadPool pool(t);
        std::atomic<int> calls{0};
        pool.parallel_for(0, [&](int64_t, int64_t, int) { ++calls; });
        pool.parallel_for(-5, [&](int64_t, int64_t, int) { ++calls; });
        EXPECT_EQ(calls.load(), 0);
    }
}

TEST(ThreadPool, ChunksDependOnlyOnNAndGrain) {
    for (int t : {1, 2, 3, 4, 7}) {
        ThreadPool pool(t);
        EXPECT_EQ(pool.size(), t);
        for (int64_t n : {1, 2, 3, 5, 6, 7, 8, 64, 1000, 1001})
            for (int64_t grain : {int64_t(0), int64_t(1), int64_t(3), int64_t(64), int64_t(5000)}) {
                const std::vector<Chunk> c = record(pool, n, grain);
                const int64_t g = std::max<int64_t>(grain, 1);
                ASSERT_EQ(int64_t(c.size()), (n + g - 1) / g) << "t=" << t << " n=" << n << " grain=" << grain;
                int64_t next = 0;
                for (const Chunk& ch : c) {
                    EXPECT_EQ(ch.b, next);
                    EXPECT_EQ(ch.e, std::min(n, ch.b + g));
                    EXPECT_GE(ch.worker, 0);
                    EXPECT_LT(ch.worker, t);
                    next = ch.e;
                }
                EXPECT_EQ(next, n);
            }
        // The default grain is 1: one chunk per index.
        const std::vector<Chunk> c = record(pool, 10);
        ASSERT_EQ(c.size(), 10u);
        for (int64_t i = 0; i < 10; ++i) EXPECT_EQ(c[size_t(i)].e - c[size_t(i)].b, 1);
    }
}

TEST(ThreadPool, SmallerNThanThreads) {
    ThreadPool pool(4);
    std::vector<std::atomic<int>> hits(2);
    pool.parallel_for(2, [&](int64_t b, int64_t e, int) {
        for (int64_t i = b; i < e; ++i) hits[size_t(i)]++;
    });
    EXPECT_EQ(hits[0].load(), 1);
    EXPECT_EQ(hits[1].load(), 1);
    // And the pool still works for a full-width job afterwards.
    std::atomic<int64_t> sum{0};
    pool.parallel_for(100, [&](int64_t b, int64_t e, int) {
        for (int64_t i = b; i < e; ++i) sum += i;
    });
    EXPECT_EQ(sum.load(), 4950);
}

TEST(ThreadPool, ChunksRunOnDifferentThreads) {
    ThreadPool pool(2);
    std::mutex mu;
    std::set<std::thread::id> ids;
    std::atomic<int> arrived{0};
    pool.parallel_for(2, [&](int64_t, int64_t, int) {
        {
            std::lock_guard<std::mutex> lk(mu);
            ids.insert(std::this_thread::get_id());
        }
        // Both chunks must be in flight at once (would deadlock if run one after another on one thread).
        ++arrived;
        while (arrived.load() < 2) std::this_thread::yield();
    });
    EXPECT_EQ(ids.size(), 2u);
    EXPECT_TRUE(ids.count(std::this_thread::get_id()));  // the caller is worker 0
}

TEST(ThreadPool, ExceptionFromWorkerIsRethrown) {
    for (int t : {1, 2, 3}) {
        ThreadPool pool(t);
        for (int thrower = 0; thrower < t; ++thrower) {
            std::atomic<int> ran{0};
            try {
                pool.parallel_for(t, [&](int64_t b, int64_t, int) {
                    ++ran;
                    if (b == thrower) throw std::runtime_error("boom " + std::to_string(b));
                });
                ADD_FAILURE() << "no exception (t=" << t << ", thrower=" << thrower << ")";
            } catch (const std::runtime_error& e) {
                EXPECT_EQ(std::string(e.what()), "boom " + std::to_string(thrower));
            }
            EXPECT_EQ(ran.load(), t);  // the other chunks still ran to completion
            // The pool is still usable.
            std::atomic<int> ok{0};
            pool.parallel_for(10, [&](int64_t b, int64_t e, int) { ok += int(e - b); });
            EXPECT_EQ(ok.load(), 10);
        }
    }
}

TEST(ThreadPool, SeveralExceptionsRethrowTheLowestChunks) {
    for (int t : {1, 2, 3}) {
        ThreadPool pool(t);
        std::atomic<int> ran{0};
        try {
            pool.parallel_for(40, [&](int64_t b, int64_t, int) {
                ++ran;
                if (b % 3 == 2) throw tp::Error("chunk " + std::to_string(b));
            });
            ADD_FAILURE() << "no exception";
        } catch (const tp::Error& e) {
            EXPECT_EQ(std::string(e.what()), "chunk 2");
        }
        EXPECT_EQ(ran.load(), 40);  // every chunk ran, on the inline path too
    }
}

TEST(ThreadPool, NestedCallRunsInlineInTheSameSlot) {
    ThreadPool pool(3);
    std::atomic<int64_t> total{0};
    std::atomic<int> wrong_slot{0}, out_of_order{0};
    pool.parallel_for(3, [&](int64_t, int64_t, int outer) {
        const std::thread::id me = std::this_thread::get_id();
        int64_t next = 0;
        pool.parallel_for(30, 4, [&](int64_t b, int64_t e, int inner) {
            if (inner != outer || std::this_thread::get_id() != me) ++wrong_slot;
            if (b != next) ++out_of_order;
            next = e;
            for (int64_t i = b; i < e; ++i) total += i;
        });
    });
    EXPECT_EQ(total.load(), 3 * 435);
    EXPECT_EQ(wrong_slot.load(), 0);
    EXPECT_EQ(out_of_order.load(), 0);
}

// A worker that has not started (here: held before it may claim, as a descheduled one would be) never holds up the
// caller: with every worker held, the caller runs every chunk itself, job after job; released, they share again.
TEST(ThreadPool, StalledWorkersDoNotBlockTheCaller) {
    for (int t : {2, 3}) {
        ThreadPool pool(t);
        pool.pause_workers_for_testing(true);
        std::atomic<int> off_caller{0};
        int64_t sum = 0;
        for (int it = 0; it < 2000; ++it) {
            std::vector<int64_t> part(64, 0);
            pool.parallel_for(64, [&](int64_t b, int64_t e, int slot) {
                if (slot != 0) ++off_caller;
                for (int64_t i = b; i < e; ++i) part[size_t(i)] = i + it;
            });
            for (int64_t v : part) sum += v;
        }
        EXPECT_EQ(off_caller.load(), 0);
        EXPECT_EQ(sum, 2000 * (64 * 63 / 2) + 64 * (int64_t(2000) * 1999 / 2));
        pool.pause_workers_for_testing(false);
        // Workers take part again: a job whose chunks wait for each other needs them all in flight at once.
        std::atomic<int> arrived{0};
        pool.parallel_for(t, [&](int64_t, int64_t, int) {
            ++arrived;
            while (arrived.load() < t) std::this_thread::yield();
        });
        EXPECT_EQ(arrived.load(), t);
    }
}

// A slow chunk on a worker does not make the caller idle: it claims the remaining chunks meanwhile. The caller's
// first chunk waits until a worker is inside its (slow) first chunk, which waits until the caller has run 150
// chunks: a caller that waited for the worker instead would stall both for the 10 s time-outs.
TEST(ThreadPool, CallerTakesOverFromASlowWorker) {
    ThreadPool pool(2);
    std::atomic<bool> worker_in{false};
    std::atomic<int> by_caller{0};
    const auto t0 = std::chrono::steady_clock::now();
    auto within = [&] { return std::chrono::steady_clock::now() - t0 < std::chrono::seconds(10); };
    pool.parallel_for(200, [&](int64_t, int64_t, int slot) {
        if (slot == 0) {
            while (by_caller.load() == 0 && !worker_in.load() && within()) std::this_thread::yield();
            ++by_caller;
        } else if (!worker_in.exchange(true)) {
            while (by_caller.load() < 150 && within()) std::this_thread::sleep_for(std::chrono::microseconds(100));
        }
    });
    EXPECT_TRUE(worker_in.load());
    EXPECT_GE(by_caller.load(), 150);
    EXPECT_LT(std::chrono::steady_clock::now() - t0, std::chrono::seconds(5));
}

// Per-chunk results (here a float sum whose value depends on the order of its terms) are identical whatever the
// pool size, because the chunks and their arithmetic depend only on n and the grain.
TEST(ThreadPool, ChunkResultsAreIdenticalForEveryPoolSize) {
    const int64_t n = 10000, grain = 37;
    std::vector<float> data(static_cast<size_t>(n));
    for (int64_t i = 0; i < n; ++i) data[size_t(i)] = 1.0f / float(1 + (i * 7919) % 1013);
    std::vector<uint32_t> reference;
    for (int t : {1, 2, 3, 4}) {
        ThreadPool pool(t);
        for (int rep = 0; rep < 20; ++rep) {
            std::vector<float> sums(size_t((n + grain - 1) / grain), 0.0f);
            pool.parallel_for(n, grain, [&](int64_t b, int64_t e, int) {
                float s = 0;
                for (int64_t i = b; i < e; ++i) s += data[size_t(i)];
                sums[size_t(b / grain)] = s;
            });
            float total = 0;  // combined in chunk order
            for (float s : sums) total += s;
            std::vector<uint32_t> bits(sums.size() + 1);
            std::memcpy(bits.data(), sums.data(), sizeof(float) * sums.size());
            std::memcpy(&bits.back(), &total, sizeof(float));
            if (reference.empty()) reference = bits;
            ASSERT_EQ(bits, reference) << t << " threads, repeat " << rep;
        }
    }
}

TEST(ThreadPool, ManyQuickJobs) {
    for (int t : {2, 3}) {
        ThreadPool pool(t);
        int64_t expected = 0, got = 0;
        std::vector<int64_t> slot(size_t(t), 0);
        for (int it = 0; it < 20000; ++it) {
            const int64_t n = 1 + it % 7;
            std::fill(slot.begin(), slot.end(), 0);
            pool.parallel_for(n, [&](int64_t b, int64_t e, int w) {
                for (int64_t i = b; i < e; ++i) slot[size_t(w)] += i + it;
            });
            for (int64_t v : slot) got += v;
            for (int64_t i = 0; i < n; ++i) expected += i + it;
        }
        EXPECT_EQ(got, expected);
    }
}

TEST(ThreadPool, ConcurrentCallersAreSerialised) {
    ThreadPool pool(2);
    std::atomic<int64_t> total{0};
    auto caller = [&] {
        for (int it = 0; it < 2000; ++it)
            pool.parallel_for(8, [&](int64_t b, int64_t e, int) { total += e - b; });
    };
    std::thread a(caller), b(caller);
    a.join();
    b.join();
    EXPECT_EQ(total.load(), 2 * 2000 * 8);
}

TEST(ThreadPool, CreateAndDestroyRepeatedly) {
    for (int it = 0; it < 200; ++it) {
        ThreadPool pool(1 + it % 4);
        if (it % 2) {
            std::atomic<int> n{0};
            pool.parallel_for(5, [&](int64_t b, int64_t e, int) { n += int(e - b); });
            EXPECT_EQ(n.load(), 5);
        }
    }
}

}  // namespace
