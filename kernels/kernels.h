// Compute kernels: CPU feature detection, a deterministic thread pool, and matrix products against weights stored
// in any of our GGUF tensor types. Each op has a plain scalar reference (*_ref) that the ISA kernels are tested
// against; the ISA variant is chosen once at start-up from the CPU's features (XNNPACK-style), with a portable
// fallback, so the same binary runs on AVX-512, AVX2-only and plain x86-64 machines.
#pragma once
#include <cstdint>
#include <functional>
#include <memory>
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

// A ladder: each level includes the ones below it. AVX512 = F/BW/VL/DQ (Skylake-X); AVX512_VNNI adds VPDPBUSD
// (Cascade Lake, Ice Lake); AVX512_BF16 adds VDPBF16PS (Cooper Lake, Sapphire Rapids, Zen 4 / Zen 5).
enum class Isa { Scalar = 0, AVX2 = 1, AVX512 = 2, AVX512_VNNI = 3, AVX512_BF16 = 4 };
constexpr int kIsaCount = 5;
const char* isa_name(Isa isa);  // "scalar", "avx2", "avx512", "avx512vnni", "avx512bf16"
// From cpu_features(); honours env THINKPROPRIO_ISA=scalar|avx2|avx512|avx512vnni|avx512bf16|auto (capped at what
// the CPU has; any other value throws tp::Error naming it). active_isa() starts as best_isa().
Isa best_isa();
bool isa_supported(Isa isa);    // the CPU (and OS) can run this ISA's kernels; Scalar always
Isa active_isa();               // what the dispatch uses now
void set_active_isa(Isa isa);   // tests and bench; throws tp::Error when the CPU lacks it

// A fixed-size pool. parallel_for cuts [0, n) into chunks of `grain` consecutive indices ([i grain, (i + 1) grain)
// clipped to n), a split that depends only on n and grain, never on the pool size; the caller and the workers
// claim chunks dynamically, so a worker that is descheduled or slow to wake never holds up the caller: it waits
// only for chunks already claimed. Which thread runs a chunk varies from call to call, so fn's arithmetic must
// depend only on the chunk's indices (kernels make every output element independent of the split, so results are
// bitwise identical for any thread count), and per-thread scratch is indexed by the slot fn gets, never by a chunk.
class ThreadPool {
public:
    explicit ThreadPool(int n_threads);  // n_threads >= 1; the calling thread is slot 0
    ~ThreadPool();
    ThreadPool(const ThreadPool&) = delete;
    ThreadPool& operator=(const ThreadPool&) = delete;
    int size() const { return n_threads_; }
    // fn(begin, end, slot) once per chunk; slot in [0, size()) is the running thread's (0: the caller). Blocks until
    // every chunk has run. Exceptions in fn are re-thrown here (the lowest failing chunk's, after every chunk has
    // run). n <= 0 calls nothing; grain < 1 counts as 1 (and more than 2^30 chunks raise it). Called from inside one
    // of this pool's own chunks it runs the chunks inline, in order, in the same slot; concurrent callers are
    // serialised. fn is a non-owning reference (a lambda converts to it without allocating).
    void parallel_for(int64_t n, int64_t grain, FunctionRef<void(int64_t, int64_t, int)> fn);
    void parallel_for(int64_t n, FunctionRef<void(int64_t, int64_t, int)> fn) { parallel_for(n, 1, fn); }
    // Tests only: while paused, workers that wake for a job wait before claiming, as a descheduled worker would.
    void pause_workers_for_testing(bool paused);

private:
    struct Impl;
    Impl* impl_;
    int n_threads_;
};

class PackedWeights;

// A weight matrix in nn.Linear layout: `rows` output features, each a contiguous row of `cols` inputs stored in
// `type` (for block types cols is a multiple of the block size; row stride = ggml_row_size(type, cols)).
// `packed`, when set, is the same matrix already laid out in the kernels' panels (pack_weights); matmul then reads
// only the panels and never re-packs.
struct WeightRef {
    GGMLType type = GGMLType::F32;
    const void* data = nullptr;
    int64_t rows = 0;  // N
    int64_t cols = 0;  // K
    const PackedWeights* packed = nullptr;
    // Q8_0 / Q4_0 weights only: quantise the activations in two int8 passes, x and its residual (see "compute
    // format" below), for layers whose 8-bit activation error would change the selector's votes. Ignored for the
    // other types. The runtime decides per matrix (runtime/tensor_table.h, uses_residual_activations).
    bool residual_activations = false;
};

// How activations and weights meet, by weight type (the "compute format"):
//  F32, F16 weights: f32 activations x weights widened to f32, f32 multiply-adds.
//  BF16 weights: activations rounded to bf16 (round to nearest even; f32 subnormals to zero), products of bf16
//    pairs accumulated in f32 exactly as VDPBF16PS does: per pair (k, k+1), acc = (acc + x[k+1] w[k+1]) + x[k] w[k]
//    (each product is exact in f32, each add rounded to nearest even).
//  Q8_0, Q4_0 weights: activations quantised per 32-block like ggml's q8_0 (d = max|x| / 127, q = round-to-even
//    (x / d), kept as f32 d and int8 q), exact integer dot products per block, then per block
//    acc = fma(float(sum_k qx qw), dx * dw, acc) in block order.
//  Q8_0, Q4_0 weights with residual_activations: per 32-block, x's int8 quantisation (d1, q1) as above, then the
//    residual r = x - d1 * q1 (f32) quantised the same way (d2, q2); each pass is the product above, without bias,
//    and y = (pass(x) + pass(r)) + bias. The activation error drops from d1 / 2 to d2 / 2 <= d1 / 508 (about 16
//    bits), at twice the integer work and no extra weight bytes.
// The BF16 and int8 results are bitwise identical on every ISA (scalar, AVX2, AVX-512 with or without VNNI / BF16)
// and path, except that BF16 products or sums below 2^-126 may flush to zero on VDPBF16PS hardware.
enum class ComputeFormat { F32 = 0, BF16 = 1, Q8 = 2, Q4 = 3 };
ComputeFormat compute_format(GGMLType t);  // throws for types matmul does not support

// Weights re-laid out once into the panels the micro-kernels read (16 output columns per panel, k-major inside;
// docs/gguf-layout.md, "Kernel panel layout"). The layout depends only on the weight type, never on the ISA, so
// panels packed at model load serve any active ISA. F16 weights are not pre-packed (pack_weights returns null;
// matmul widens them per call).
class PackedWeights {
public:
    ~PackedWeights();
    PackedWeights(const PackedWeights&) = delete;
    PackedWeights& operator=(const PackedWeights&) = delete;
    GGMLType type() const { return type_; }
    int64_t rows() const { return rows_; }
    int64_t cols() const { return cols_; }
    const uint8_t* data() const { return data_; }  // 64-byte aligned
    size_t bytes() const { return bytes_; }
    size_t panel_bytes() const { return panel_bytes_; }  // bytes of one 16-column panel over the whole K
    // e.g. "panel16 q8 u8x4"; "rows (f16, widened per call)" for the type that is not pre-packed.
    static const char* layout_name(GGMLType t);

private:
    friend void pack_weights_into(const WeightRef& w, std::unique_ptr<PackedWeights>& dst, ThreadPool* pool);
    PackedWeights() = default;
    GGMLType type_ = GGMLType::F32;
    int64_t rows_ = 0, cols_ = 0;
    uint8_t* data_ = nullptr;
    size_t bytes_ = 0, panel_bytes_ = 0;
    size_t capacity_ = 0;  // bytes allocated at data_ (>= bytes_)
};
// Packs a row-major matrix (w.packed is ignored); null for types that are not pre-packed (F16). pool may be null.
std::unique_ptr<PackedWeights> pack_weights(const WeightRef& w, ThreadPool* pool);
// The same into *dst (created when null), reusing its memory when it is large enough: no allocation once grown, for
// matrices packed again for every chunk (the action head's per-head cross-attention keys and values). Throws for
// types that are not pre-packed (F16).
void pack_weights_into(const WeightRef& w, std::unique_ptr<PackedWeights>& dst, ThreadPool* pool);

// y[m*ldy + n] = sum_k x[m*ldx + k] * W[n, k] + (bias ? bias[n] : 0), for m < M, n < W.rows, in the compute format
// of W's type (above). Weight types: F32, F16, BF16 (any K), Q8_0, Q4_0 (K a multiple of 32); others throw
// tp::Error. y must not overlap x, W or bias; y's padding (columns N..ldy-1) is never written. pool may be null
// (single thread). For a given active ISA, results are bitwise identical for every pool size, and with or without
// pre-packed panels.
// Scratch: thread_local buffers (kernels/matmul.cpp) for the prepared activations (small M: the caller's, shared
// with the workers for the call) and, for weights not pre-packed, the panels packed per call; the GEMM path's task
// buffers are the caller's, one per pool slot, sized before the tasks are handed out. Each grows to the largest
// size needed and is then reused, so repeated calls of the same shapes from the same thread do not allocate.
void matmul(const float* x, int64_t M, int64_t ldx, const WeightRef& W, const float* bias, float* y, int64_t ldy,
            ThreadPool* pool);
// matmul on the calling thread, with the caller's scratch instead of the thread-local buffers: for products run
// inside a parallel task, whose thread varies from call to call (a thread-local buffer would grow on whichever
// thread first gets the largest shape, so a steady state could still allocate). scratch: at least
// matmul_serial_scratch_bytes(M, W) bytes (for the active ISA; enough for any number of rows up to M), 64-byte
// aligned. Results bitwise as matmul's.
// Residual activations are not supported (throws).
size_t matmul_serial_scratch_bytes(int64_t M, const WeightRef& W);
void matmul_serial(const float* x, int64_t M, int64_t ldx, const WeightRef& W, const float* bias, float* y,
                   int64_t ldy, void* scratch);
// Several products of one x (e.g. a SwiGLU MLP's gate and up projections): y_i = x W_i^T + bias_i, each bitwise
// as matmul computes it, in one parallel region (one hand-out of tiles over the pool instead of one per weight)
// when they share K and the weight type and M takes the small-M path; else one matmul after another. No y_i may
// overlap x, any W or another y.
struct MatmulTarget {
    WeightRef W;
    const float* bias = nullptr;
    float* y = nullptr;
    int64_t ldy = 0;
};
void matmul_multi(const float* x, int64_t M, int64_t ldx, const MatmulTarget* targets, int count, ThreadPool* pool);
// Plain scalar reference of the same contract. F32 / F16: f32 maths in naive k order (the ISA kernels agree within
// rounding: they fuse multiply-adds); BF16 and Q8_0 / Q4_0: the exact sequence above (the ISA kernels agree bit for
// bit).
void matmul_ref(const float* x, int64_t M, int64_t ldx, const WeightRef& W, const float* bias, float* y,
                int64_t ldy);

// The activation rounding and quantisation of the BF16 and int8 formats, as the kernels do them (references).
// Residual of one 32-block's int8 quantisation: r[i] = x[i] - d * q[i] with (d, q) from quantize_act_block
// (r = x when d is 0; NaN everywhere when d is NaN).
void act_block_residual(const float* x, float* r);
uint16_t round_bf16(float x);  // round to nearest even, f32 subnormals to +-0, NaN stays NaN
// One 32-block: d = max|x| / 127 (NaN when any x is not finite), q[i] = round-to-even(x[i] * (1 / d)) (0 when
// d is 0 or NaN); returns sum q[i].
int quantize_act_block(const float* x, int8_t* q, float* d);

}  // namespace tp
