// Timing and dispatch of the peak loops (kernels/peak.h).
#include "kernels/peak.h"

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cstring>
#include <memory>
#include <vector>

namespace tp {
namespace {

using Clock = std::chrono::steady_clock;

double seconds_since(Clock::time_point t0) { return std::chrono::duration<double>(Clock::now() - t0).count(); }

std::atomic<uint64_t> g_sink{0};  // keeps every loop's result alive

// Runs loop(iters) on every worker at once; returns the wall time.
template <class Loop>
double run_all(ThreadPool& pool, int64_t iters, Loop loop) {
    const auto t0 = Clock::now();
    pool.parallel_for(pool.size(), [&](int64_t b, int64_t e, int) {
        for (int64_t w = b; w < e; ++w) g_sink.fetch_add(static_cast<uint64_t>(loop(iters)), std::memory_order_relaxed);
    });
    return seconds_since(t0);
}

// Calibrates the iteration count to about `seconds` per run, then keeps the best of `repeats` runs.
template <class Loop>
double best_rate(ThreadPool& pool, double ops_per_iter, double seconds, int repeats, Loop loop) {
    int64_t iters = 1 << 16;
    double t = run_all(pool, iters, loop);
    while (t < 0.02) {
        iters *= 4;
        t = run_all(pool, iters, loop);
    }
    iters = std::max<int64_t>(1, static_cast<int64_t>(static_cast<double>(iters) * seconds / t));
    double best = 0;
    for (int r = 0; r < repeats; ++r) {
        t = run_all(pool, iters, loop);
        best = std::max(best, ops_per_iter * static_cast<double>(iters) * pool.size() / t);
    }
    return best;
}

}  // namespace

PeakResult peak_f32_fma(ThreadPool& pool, double seconds, int repeats) {
    const CpuFeatures& f = cpu_features();
    if (isa_supported(Isa::AVX512))
        return {best_rate(pool, kern::kPeakF32OpsPerIterAvx512, seconds, repeats,
                          [](int64_t n) { return static_cast<int64_t>(kern::peak_loop_f32_avx512(n)); }),
                "avx512 vfmadd231ps zmm"};
    if (isa_supported(Isa::AVX2) && f.fma)
        return {best_rate(pool, kern::kPeakF32OpsPerIterAvx2, seconds, repeats,
                          [](int64_t n) { return static_cast<int64_t>(kern::peak_loop_f32_avx2(n)); }),
                "avx2 vfmadd231ps ymm"};
    return {0, "none (no FMA)"};
}

PeakResult peak_bf16_dot(ThreadPool& pool, double seconds, int repeats) {
    if (!isa_supported(Isa::AVX512) || !cpu_features().avx512bf16) return {0, "none (no avx512_bf16)"};
    return {best_rate(pool, kern::kPeakBf16OpsPerIter, seconds, repeats,
                      [](int64_t n) { return static_cast<int64_t>(kern::peak_loop_bf16_avx512bf16(n)); }),
            "avx512_bf16 vdpbf16ps zmm"};
}

PeakResult peak_int8_dot(ThreadPool& pool, double seconds, int repeats) {
    if (isa_supported(Isa::AVX512) && cpu_features().avx512vnni)
        return {best_rate(pool, kern::kPeakInt8OpsPerIterVnni, seconds, repeats,
                          [](int64_t n) { return static_cast<int64_t>(kern::peak_loop_int8_avx512vnni(n)); }),
                "avx512_vnni vpdpbusd zmm"};
    if (isa_supported(Isa::AVX2))
        return {best_rate(pool, kern::kPeakInt8OpsPerIterAvx2, seconds, repeats,
                          [](int64_t n) { return static_cast<int64_t>(kern::peak_loop_int8_avx2(n)); }),
                "avx2 vpmaddubsw+vpmaddwd ymm"};
    return {0, "none (no avx2)"};
}

PeakResult peak_read_bandwidth(ThreadPool& pool, size_t bytes, int repeats) {
    const bool z = isa_supported(Isa::AVX512), y = isa_supported(Isa::AVX2);
    if (!z && !y) return {0, "none (no avx2)"};
    const size_t workers = static_cast<size_t>(pool.size());
    const size_t chunk = bytes / workers / 256 * 256;
    std::unique_ptr<uint8_t[]> buf(new uint8_t[chunk * workers + 64]);
    uint8_t* base = buf.get() + (64 - reinterpret_cast<uintptr_t>(buf.get()) % 64) % 64;
    // First touch from each worker (pages land near it), with non-zero contents.
    pool.parallel_for(pool.size(), [&](int64_t b, int64_t e, int) {
        for (int64_t w = b; w < e; ++w) std::memset(base + chunk * static_cast<size_t>(w), 1 + static_cast<int>(w), chunk);
    });
    double best = 0;
    for (int r = 0; r < repeats; ++r) {
        const auto t0 = Clock::now();
        pool.parallel_for(pool.size(), [&](int64_t b, int64_t e, int) {
            for (int64_t w = b; w < e; ++w) {
                const uint8_t* p = base + chunk * static_cast<size_t>(w);
                g_sink.fetch_add(z ? kern::peak_read_avx512(p, chunk) : kern::peak_read_avx2(p, chunk),
                                 std::memory_order_relaxed);
            }
        });
        best = std::max(best, static_cast<double>(chunk * workers) / seconds_since(t0));
    }
    return {best, z ? "avx512 vmovdqu64 zmm loads" : "avx2 vmovdqu ymm loads"};
}

}  // namespace tp
