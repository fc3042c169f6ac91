// Machine peaks measured with our own small kernels (`thinkproprio peaks`, and the roofline columns of
// `make bench-compare`): f32 FMA, bf16 dot products (vdpbf16ps), int8 dot products (vpdpbusd, or AVX2
// vpmaddubsw + vpmaddwd), and read bandwidth from DRAM. Each compute loop keeps enough independent accumulators in
// registers to cover the instruction's latency, so it runs at the core's issue rate; the read loop streams a buffer far
// larger than the caches.
//
// Like kernels/matmul_internal.h, this header stays free of inline functions and templates (the ISA files include it).
#pragma once
#include <cstddef>
#include <cstdint>

#include "kernels/kernels.h"

namespace tp {

// One measurement: operations per second over `threads` workers (FLOP for f32 / bf16, integer OP for int8: a
// multiply and an add each; bytes for reads), the best of `repeats` runs of about `seconds` each. 0 when the CPU
// lacks the instruction (see what()).
struct PeakResult {
    double per_second = 0;
    const char* kernel = "";  // which instruction loop ran, e.g. "avx512 vfmadd231ps zmm"
};
PeakResult peak_f32_fma(ThreadPool& pool, double seconds = 0.2, int repeats = 3);
PeakResult peak_bf16_dot(ThreadPool& pool, double seconds = 0.2, int repeats = 3);
PeakResult peak_int8_dot(ThreadPool& pool, double seconds = 0.2, int repeats = 3);
PeakResult peak_read_bandwidth(ThreadPool& pool, size_t bytes = size_t(512) << 20, int repeats = 3);

namespace kern {
// Instruction loops (ISA files, called only when the CPU has the ISA). Each runs `iters` iterations and returns a
// value derived from its accumulators (so the loop cannot be removed); *_OPS_PER_ITER say how many operations an
// iteration performs.
constexpr double kPeakF32OpsPerIterAvx512 = 12 * 16 * 2, kPeakF32OpsPerIterAvx2 = 12 * 8 * 2;
constexpr double kPeakBf16OpsPerIter = 12 * 32 * 2;
constexpr double kPeakInt8OpsPerIterVnni = 12 * 64 * 2, kPeakInt8OpsPerIterAvx2 = 12 * 32 * 2;
float peak_loop_f32_avx512(int64_t iters);
float peak_loop_f32_avx2(int64_t iters);
float peak_loop_bf16_avx512bf16(int64_t iters);
int32_t peak_loop_int8_avx512vnni(int64_t iters);
int32_t peak_loop_int8_avx2(int64_t iters);
uint64_t peak_read_avx512(const uint8_t* p, size_t bytes);  // bytes: a multiple of 256
uint64_t peak_read_avx2(const uint8_t* p, size_t bytes);
}  // namespace kern

}  // namespace tp
