// ThreadPool: fixed chunking, every index exactly once, exceptions re-thrown, nested and concurrent use, many quick
// jobs in a row (lost wake-ups would hang here).
#include <gtest/gtest.h>

#include <algorithm>
#include <atomic>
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

std::vector<Chunk> record(ThreadPool& pool, int64_t n) {
    std::mutex mu;
    std::vector<Chunk> chunks;
    pool.parallel_for(n, [&](int64_t b, int64_t e, int w) {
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

TEST(ThreadPool, CoversEveryIndexOnceWithFixedContiguousChunks) {
    for (int t : {1, 2, 3, 4, 7}) {
        ThreadPool pool(t);
        EXPECT_EQ(pool.size(), t);
        for (int64_t n : {1, 2, 3, 5, 6, 7, 8, 64, 1000, 1001}) {
            const std::vector<Chunk> c = record(pool, n);
            const int parts = int(std::min<int64_t>(n, t));
            ASSERT_EQ(int(c.size()), parts) << "t=" << t << " n=" << n;
            int64_t next = 0;
            std::set<int> workers;
            for (const Chunk& ch : c) {
                EXPECT_EQ(ch.b, next);
                EXPECT_LT(ch.b, ch.e);  // no empty chunks
                EXPECT_GE(ch.worker, 0);
                EXPECT_LT(ch.worker, t);
                workers.insert(ch.worker);
                next = ch.e;
            }
            EXPECT_EQ(next, n);
            EXPECT_EQ(int(workers.size()), parts);  // one chunk per worker
            // Same split every time.
            const std::vector<Chunk> again = record(pool, n);
            ASSERT_EQ(again.size(), c.size());
            for (size_t i = 0; i < c.size(); ++i) {
                EXPECT_EQ(again[i].b, c[i].b);
                EXPECT_EQ(again[i].e, c[i].e);
                EXPECT_EQ(again[i].worker, c[i].worker);
            }
        }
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
                pool.parallel_for(t, [&](int64_t, int64_t, int w) {
                    ++ran;
                    if (w == thrower) throw std::runtime_error("boom " + std::to_string(w));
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
    ThreadPool pool(3);
    try {
        pool.parallel_for(3, [&](int64_t b, int64_t, int) { throw tp::Error("chunk " + std::to_string(b)); });
        ADD_FAILURE() << "no exception";
    } catch (const tp::Error& e) {
        EXPECT_EQ(std::string(e.what()), "chunk 0");
    }
}

TEST(ThreadPool, NestedCallRunsInline) {
    ThreadPool pool(3);
    std::atomic<int64_t> total{0};
    pool.parallel_for(3, [&](int64_t, int64_t, int) {
        pool.parallel_for(30, [&](int64_t b, int64_t e, int) {
            for (int64_t i = b; i < e; ++i) total += i;
        });
    });
    EXPECT_EQ(total.load(), 3 * 435);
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
