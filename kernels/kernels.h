// Compute kernels: CPU feature detection, a deterministic thread pool, and matrix products against weights stored
// in any of our GGUF tensor types. Each op has a plain scalar reference (*_ref) that the ISA kernels are tested
// against; the ISA variant is chosen once at start-up from the CPU's features (XNNPACK-style), with a portable
// fallback, so the same binary runs on AVX-512, AVX2-only and plain x86-64 machines.
#pragma once
#include <cstdint>
#include <functional>
#include <string>

#include "formats/ggml_types.h"
#include "kernels/function_ref.h"

namespace tp {

struct CpuFeatures {
    bool sse42 = false, avx = false, avx2 = false, fma = false, f16c = false;
    bool avx512f = false, avx512bw = false, avx512vl = false, avx512dq = false, avx512vnni = false,
         avx512bf16 = false;
    std::string describe() const;  // "avx2 fma f16c avx512f ..." (what bench reports)
};
const CpuFeatures& cpu_features();

enum class Isa { Scalar = 0, AVX2 = 1, AVX512 = 2 };
const char* isa_name(Isa isa);
// From cpu_features(); honours env THINKPROPRIO_ISA=scalar|avx2|avx512|auto (capped at what the CPU has; any
// other value throws tp::Error naming it). active_isa() starts as best_isa().
Isa best_isa();
bool isa_supported(Isa isa);    // the CPU (and OS) can run this ISA's kernels; Scalar always
Isa active_isa();               // what the dispatch uses now
void set_active_isa(Isa isa);   // tests and bench; throws tp::Error when the CPU lacks it

// A fixed-size pool. parallel_for splits [0, n) into contiguous chunks, one per worker, in a fixed way; kernels
// make every output element's arithmetic independent of the split, so results are bitwise identical for any
// thread count.
class ThreadPool {
public:
    explicit ThreadPool(int n_threads);  // n_threads >= 1; the calling thread is worker 0
    ~ThreadPool();
    ThreadPool(const ThreadPool&) = delete;
    ThreadPool& operator=(const ThreadPool&) = delete;
    int size() const { return n_threads_; }
    // fn(begin, end, worker_index). Blocks until all chunks are done. Exceptions in fn are re-thrown here (the
    // lowest chunk's, after every chunk has finished). n <= 0 calls nothing; n < size() uses n workers. Called from
    // inside one of this pool's own chunks it runs the chunks inline, in order; concurrent callers are serialised.
    // fn is a non-owning reference (a lambda converts to it without allocating).
    void parallel_for(int64_t n, FunctionRef<void(int64_t, int64_t, int)> fn);

private:
    struct Impl;
    Impl* impl_;
    int n_threads_;
};

// A weight matrix in nn.Linear layout: `rows` output features, each a contiguous row of `cols` inputs stored in
// `type` (for block types cols is a multiple of the block size; row stride = ggml_row_size(type, cols)).
struct WeightRef {
    GGMLType type = GGMLType::F32;
    const void* data = nullptr;
    int64_t rows = 0;  // N
    int64_t cols = 0;  // K
};

// y[m*ldy + n] = sum_k x[m*ldx + k] * W[n, k] + (bias ? bias[n] : 0), for m < M, n < W.rows.
// Activations are f32; weights of any type are widened to f32 (no activation quantisation), accumulation in f32.
// Weight types: F32, F16, BF16 (any K), Q8_0, Q4_0 (K a multiple of 32); others throw tp::Error. y must not
// overlap x, W or bias; y's padding (columns N..ldy-1) is never written. pool may be null (single thread).
// For a given active ISA, results are bitwise identical for every pool size; the kernel (GEMV-style dot products
// for few rows, packed register-tiled GEMM otherwise, see kernels/matmul.cpp) is chosen from M and K only.
// Scratch: each calling thread keeps one packing buffer (thread_local in kernels/matmul.cpp) that grows to the
// largest size it has needed and is then reused, so repeated calls of the same shapes do not allocate.
void matmul(const float* x, int64_t M, int64_t ldx, const WeightRef& W, const float* bias, float* y, int64_t ldy,
            ThreadPool* pool);
// Plain scalar reference of the same contract (double accumulation is NOT used: same f32 maths, naive order).
void matmul_ref(const float* x, int64_t M, int64_t ldx, const WeightRef& W, const float* bias, float* y,
                int64_t ldy);

}  // namespace tp
