// The one matmul driver: argument checks, path choice, the split of the output into tiles over the thread pool, the
// cache blocking loops, per-call weight packing (when the weights are not pre-packed) and per-thread scratch. The
// ISA files (kernels/matmul_<isa>.cpp) provide only micro-kernels, activation preparation, packing helpers and
// dequantisation (kernels/matmul_internal.h).
//
// Paths: every format runs its register-tile micro-kernel over 16-column weight panels, either all row blocks per
// panel over all of K (small M: each weight byte read once per call) or GotoBLAS-blocked (NC x KC panel blocks
// reused across MR-row blocks) for large M.
//
// Determinism: each micro-kernel computes every output element with a fixed sequence of operations (its k order,
// continued through y between K blocks), which depends only on its x row, its W row, K and the format: not on the
// path, the tile, the thread split or whether the panels were pre-packed. So the thread count cannot change any
// bit of the result.
#include <algorithm>
#include <cstdlib>
#include <cstring>
#include <new>

#include "base/error.h"
#include "kernels/kernels.h"
#include "kernels/matmul_internal.h"

namespace tp {

namespace {

using kern::F32Helpers;
using kern::FormatKernels;
using kern::IsaKernels;
using kern::kPanel;
using kern::MatmulProblem;

// Up to this many row blocks, the small-M loop order (all rows per panel, weights streamed once).
constexpr int64_t kSmallMRowBlocks = 4;
// GEMM: an NC block's pre-packed panels up to this size (over all of K) are read once per row block (they stay
// in the 1 MB L2 of a Zen 5 core next to the row block's activations and output tile).
constexpr size_t kGemmPanelsInCache = 512 << 10;
// Small M: weight bytes per chunk of tiles the threads claim (enough work to amortise a claim, small enough that
// a descheduled worker holds up little and the last chunks balance).
constexpr size_t kSmallMChunkBytes = 128 << 10;
// Below this many multiply-adds per thread, extra threads cost more than they save.
constexpr double kMinMacsPerThread = 1 << 19;

const IsaKernels& kernels_for(Isa isa) {
    switch (isa) {
        case Isa::AVX512_BF16: return kern::kKernelsAvx512Bf16;
        case Isa::AVX512_VNNI: return kern::kKernelsAvx512Vnni;
        case Isa::AVX512: return kern::kKernelsAvx512;
        case Isa::AVX2: return kern::kKernelsAvx2;
        default: return kern::kKernelsScalar;
    }
}

inline int64_t ceil_div(int64_t a, int64_t b) { return (a + b - 1) / b; }
inline size_t align64(size_t n) { return (n + 63) & ~size_t(63); }

// A growable 64-byte aligned per-thread buffer.
struct Scratch {
    uint8_t* p = nullptr;
    size_t n = 0;
    ~Scratch() { std::free(p); }
    uint8_t* get(size_t need) {
        if (need > n) {
            std::free(p);
            p = nullptr;
            n = 0;
            p = static_cast<uint8_t*>(std::aligned_alloc(64, align64(need)));
            if (!p) throw std::bad_alloc();
            n = need;
        }
        return p;
    }
};
thread_local Scratch t_scratch;
thread_local Scratch t_act;  // small M: the caller's prepared activations, read by every thread of the call
// GEMM: the task scratch of each pool slot, owned by the calling thread and sized before the tasks are handed out.
// Which thread runs a task varies from call to call, so a buffer of the running thread's own would grow on
// whichever thread first got the largest task, and a steady state could still allocate. Slots past the array
// use the running thread's t_scratch.
constexpr int kGemmSlots = 64;
thread_local Scratch t_gemm_slots[kGemmSlots];

struct Range {
    int64_t b, e;
};
inline Range split(int64_t units, int parts, int i) { return {units * i / parts, units * (i + 1) / parts}; }

void run_tasks(ThreadPool* pool, int tasks, FunctionRef<void(int64_t, int64_t, int)> fn) {
    if (tasks <= 1 || !pool) {
        fn(0, tasks, 0);
        return;
    }
    pool->parallel_for(tasks, fn);
}

// ---- weight panels: pre-packed, or packed per call into scratch ----

struct Panels {
    int fmt;
    const FormatKernels& k;
    const F32Helpers& h;
    const MatmulProblem& p;
    const PackedWeights* packed;
};

// f32 panels (from f32 / f16 rows) for columns [n0, n0 + 16 np) x depth [k0, k0 + kc), panel j at
// dst + j * panel_stride bytes. tmp: 16 * kc floats; zeros: kc floats of 0.
void pack_f32(const Panels& P, int64_t n0, int64_t np, int64_t k0, int kc, uint8_t* dst, size_t panel_stride,
              float* tmp, const float* zeros) {
    const MatmulProblem& p = P.p;
    const size_t seg_bytes = p.w_stride * size_t(kc) / size_t(p.K);  // bytes of one row's [k0, k0 + kc)
    const size_t seg_off = p.w_stride * size_t(k0) / size_t(p.K);
    for (int64_t j = 0; j < np; ++j) {
        const int64_t jb = n0 + j * kPanel;
        // Prefetch the next panel's row segments: short strided reads are too irregular for the hardware
        // prefetcher, and the weights usually come from L3 or DRAM.
        for (int64_t n = jb + kPanel; n < jb + 2 * kPanel && n < p.N; ++n) {
            const char* s = reinterpret_cast<const char*>(p.w + size_t(n) * p.w_stride + seg_off);
            for (size_t b = 0; b < seg_bytes; b += 64) __builtin_prefetch(s + b);
        }
        const float* rows[kPanel];
        for (int r = 0; r < kPanel; ++r) {
            const int64_t n = jb + r;
            if (n >= p.N) {
                rows[r] = zeros;
            } else {
                // f32 rows are copied too: transposing straight from W reads 16 rows a (often 4 KiB-multiple)
                // stride apart, which thrashes L1 sets.
                P.h.dequant(p.type, p.w + size_t(n) * p.w_stride, k0, kc, tmp + size_t(r) * kc);
                rows[r] = tmp + size_t(r) * kc;
            }
        }
        P.h.transpose_panel(rows, kc, reinterpret_cast<float*>(dst + size_t(j) * panel_stride));
    }
}

// bf16 pair panels for columns [n0, n0 + 16 np) x an even depth [k0, k0 + kc): a pair (k, k + 1) is 4 adjacent
// bytes of a row, so the panel is the f32 transpose of the rows read as 32-bit pairs, then subnormals flushed.
void pack_bf16(const Panels& P, int64_t n0, int64_t np, int64_t k0, int kc, uint8_t* dst, size_t panel_stride,
               float* tmp, const float* zeros) {
    const MatmulProblem& p = P.p;
    const int pairs = kc / 2;
    for (int64_t j = 0; j < np; ++j) {
        const float* rows[kPanel];
        for (int r = 0; r < kPanel; ++r) {
            const int64_t n = n0 + j * kPanel + r;
            if (n >= p.N) {
                rows[r] = zeros;
            } else {
                std::memcpy(tmp + size_t(r) * pairs, p.w + size_t(n) * p.w_stride + 2 * size_t(k0), size_t(kc) * 2);
                rows[r] = tmp + size_t(r) * pairs;
            }
        }
        uint32_t* out = reinterpret_cast<uint32_t*>(dst + size_t(j) * panel_stride);
        P.h.transpose_panel(rows, pairs, reinterpret_cast<float*>(out));
        for (int i = 0; i < pairs * kPanel; ++i) {  // subnormal halves to +-0, as kern::pack_panels does
            const uint32_t v = out[i];
            const uint32_t lo = (v & 0x7F80u) == 0 ? v & 0x8000u : v & 0xFFFFu;
            const uint32_t hi = (v & 0x7F800000u) == 0 ? v & 0x80000000u : v & 0xFFFF0000u;
            out[i] = lo | hi;
        }
    }
}

// Packs columns [n0, n0 + 16 np) x [k0, k0 + kc) into panels depth `depth` apart (depth = kc for a K block,
// = K for whole panels).
void pack_block(const Panels& P, int64_t n0, int64_t np, int64_t k0, int64_t kc, int64_t depth, uint8_t* dst,
                float* tmp, const float* zeros, int kc_max) {
    const size_t stride = kern::panel_bytes(P.fmt, depth);
    if (P.fmt == int(ComputeFormat::F32) || P.fmt == int(ComputeFormat::BF16)) {
        for (int64_t kk = k0; kk < k0 + kc; kk += kc_max) {
            const int c = int(std::min<int64_t>(kc_max, k0 + kc - kk));
            uint8_t* d = dst + kern::panel_offset(P.fmt, kk - k0);
            if (P.fmt == int(ComputeFormat::F32)) {
                pack_f32(P, n0, np, kk, c, d, stride, tmp, zeros);
            } else if (c % 2 == 0) {
                pack_bf16(P, n0, np, kk, c, d, stride, tmp, zeros);
            } else {  // the odd tail of an odd K: the portable packer, one panel at a time
                for (int64_t j = 0; j < np; ++j)
                    kern::pack_panels(P.p.type, P.p.w, P.p.w_stride, P.p.N, n0 + j * kPanel, 1, kk, c,
                                      d + size_t(j) * stride);
            }
        }
    } else {
        // pack_panels lays panels out at panel_bytes(kc) apart: depth must equal kc here.
        kern::pack_panels(P.p.type, P.p.w, P.p.w_stride, P.p.N, n0, np, k0, kc, dst);
    }
}

size_t f32_tmp_bytes(const FormatKernels& k) { return (size_t(kPanel) * k.kc + k.kc) * sizeof(float); }
size_t a_block_bytes(const FormatKernels& k) {
    return align64(size_t(k.mr) * size_t(ceil_div(k.kc, 32)) * size_t(k.a_bytes_per_32));
}

// Small M: every row block's activations prepared once per call for all of K (by the caller, before the tiles are
// shared out); then per tile of nr columns (its panels packed once per call unless pre-packed), K blocks in order,
// all row blocks. Weight bytes are read once.
struct SmallM {
    int64_t rbs, kbs;           // row blocks, K blocks
    int64_t row0[kSmallMRowBlocks + 1];  // near-equal row blocks (M = 10 with mr = 6 runs as 5 + 5)
    const uint8_t* a;           // prepared block (r, kb) at a + (r * kbs + kb) * a_block_bytes
};

size_t small_m_act_bytes(const Panels& P, int64_t M) {
    return size_t(ceil_div(M, P.k.mr) * ceil_div(P.p.K, P.k.kc)) * a_block_bytes(P.k);
}
// Per-thread scratch of a tile range: packing buffers, only for weights not pre-packed.
size_t small_m_scratch(const Panels& P) {
    if (P.packed) return 0;
    return f32_tmp_bytes(P.k) + align64(kern::panel_bytes(P.fmt, P.p.K)) * size_t(P.k.nr / kPanel) + 64;
}

SmallM small_m_prepare(const Panels& P, uint8_t* abuf) {
    const FormatKernels& k = P.k;
    const MatmulProblem& p = P.p;
    SmallM s;
    s.rbs = ceil_div(p.M, k.mr);
    s.kbs = ceil_div(p.K, k.kc);
    for (int64_t r = 0; r <= s.rbs; ++r) s.row0[r] = p.M * r / s.rbs;
    const size_t ab = a_block_bytes(k);
    for (int64_t r = 0; r < s.rbs; ++r)
        for (int64_t kb = 0; kb < s.kbs; ++kb) {
            const int64_t k0 = kb * k.kc;
            k.prep_a(int(s.row0[r + 1] - s.row0[r]), p.x + s.row0[r] * p.ldx + k0, p.ldx,
                     int(std::min<int64_t>(k.kc, p.K - k0)), abuf + size_t(r * s.kbs + kb) * ab);
        }
    s.a = abuf;
    return s;
}

void small_m(const Panels& P, const SmallM& s, int64_t n0, int64_t n1, uint8_t* scratch) {
    const FormatKernels& k = P.k;
    const MatmulProblem& p = P.p;
    const size_t ab = a_block_bytes(k);
    float *tmp = nullptr, *zeros = nullptr;
    uint8_t* bbuf = nullptr;
    if (!P.packed) {
        tmp = reinterpret_cast<float*>(scratch);
        zeros = tmp + size_t(kPanel) * k.kc;
        bbuf = reinterpret_cast<uint8_t*>(zeros) + align64(size_t(k.kc) * sizeof(float));
        std::memset(zeros, 0, sizeof(float) * size_t(k.kc));
    }
    const size_t full = kern::panel_bytes(P.fmt, p.K);
    const size_t stride = P.packed ? P.packed->panel_bytes() : full;
    for (int64_t jb = n0; jb < n1; jb += k.nr) {
        const int nv = int(std::min<int64_t>(k.nr, n1 - jb));
        const uint8_t* b;
        if (P.packed) {
            b = P.packed->data() + size_t(jb / kPanel) * stride;
        } else {
            pack_block(P, jb, ceil_div(nv, kPanel), 0, p.K, p.K, bbuf, tmp, zeros, k.kc);
            b = bbuf;
        }
        for (int64_t kb = 0; kb < s.kbs; ++kb) {
            const int64_t k0 = kb * k.kc;
            const int kc = int(std::min<int64_t>(k.kc, p.K - k0));
            const bool last = k0 + kc == p.K;
            for (int64_t r = 0; r < s.rbs; ++r)
                k.ukernel(int(s.row0[r + 1] - s.row0[r]), kc, s.a + size_t(r * s.kbs + kb) * ab,
                          b + kern::panel_offset(P.fmt, k0), stride, p.y + s.row0[r] * p.ldy + jb, p.ldy, nv, kb > 0,
                          last && p.bias ? p.bias + jb : nullptr);
        }
    }
}

// Large M: GotoBLAS-style blocking; an NC x KC block of panels (packed per call unless pre-packed) is reused
// across all MR-row blocks of the task. When the task spans several NC blocks, every (row block, K block) of its
// activations is prepared once up front (int8 quantisation or bf16 rounding costs as much as a few columns of
// products), else per block as it is used.
size_t gemm_scratch(const Panels& P, int64_t task_rows, int64_t task_cols) {
    const FormatKernels& k = P.k;
    size_t s = a_block_bytes(k) + f32_tmp_bytes(k);
    if (task_cols > k.nc) s += size_t(ceil_div(task_rows, k.mr) * ceil_div(P.p.K, k.kc)) * a_block_bytes(k);
    if (!P.packed) s += align64(kern::panel_bytes(P.fmt, k.kc)) * size_t(k.nc / kPanel);
    return s + 64;
}

void gemm(const Panels& P, int64_t m0, int64_t m1, int64_t n0, int64_t n1, uint8_t* scratch) {
    const FormatKernels& k = P.k;
    const MatmulProblem& p = P.p;
    const size_t ab = a_block_bytes(k);
    const int64_t kbs = ceil_div(p.K, k.kc);
    const bool hoist = n1 - n0 > k.nc;
    uint8_t* ap = scratch;
    uint8_t* abig = ap + ab;  // hoisted: block (row block r, K block kb) at abig + (r * kbs + kb) * ab
    float* tmp = reinterpret_cast<float*>(abig + (hoist ? size_t(ceil_div(m1 - m0, k.mr) * kbs) * ab : 0));
    float* zeros = tmp + size_t(kPanel) * k.kc;
    uint8_t* bbuf = reinterpret_cast<uint8_t*>(zeros) + align64(size_t(k.kc) * sizeof(float));
    std::memset(zeros, 0, sizeof(float) * size_t(k.kc));
    if (hoist)
        for (int64_t mb = m0; mb < m1; mb += k.mr)
            for (int64_t kb = 0; kb < kbs; ++kb)
                k.prep_a(int(std::min<int64_t>(k.mr, m1 - mb)), p.x + mb * p.ldx + kb * k.kc, p.ldx,
                         int(std::min<int64_t>(k.kc, p.K - kb * k.kc)),
                         abig + size_t(((mb - m0) / k.mr) * kbs + kb) * ab);
    for (int64_t nc0 = n0; nc0 < n1; nc0 += k.nc) {
        const int64_t nc1 = std::min<int64_t>(nc0 + k.nc, n1);
        if (P.packed && size_t(ceil_div(nc1 - nc0, kPanel)) * P.packed->panel_bytes() <= kGemmPanelsInCache) {
            // The block's pre-packed panels over all of K stay in cache: K blocks inside the row block, so its
            // output tile stays in L1 between K blocks instead of streaming through memory once per K block (the
            // same operations on every element, in the same order).
            const size_t stride = P.packed->panel_bytes();
            const uint8_t* b = P.packed->data() + size_t(nc0 / kPanel) * stride;
            for (int64_t mb = m0; mb < m1; mb += k.mr) {
                const int rows = int(std::min<int64_t>(k.mr, m1 - mb));
                for (int64_t k0 = 0; k0 < p.K; k0 += k.kc) {
                    const int kc = int(std::min<int64_t>(k.kc, p.K - k0));
                    const bool last = k0 + kc == p.K;
                    const uint8_t* a;
                    if (hoist) {
                        a = abig + size_t(((mb - m0) / k.mr) * kbs + k0 / k.kc) * ab;
                    } else {
                        k.prep_a(rows, p.x + mb * p.ldx + k0, p.ldx, kc, ap);
                        a = ap;
                    }
                    const uint8_t* bk = b + kern::panel_offset(P.fmt, k0);
                    for (int64_t jb = nc0; jb < nc1; jb += k.nr) {
                        const int nv = int(std::min<int64_t>(k.nr, nc1 - jb));
                        k.ukernel(rows, kc, a, bk + size_t((jb - nc0) / kPanel) * stride, stride,
                                  p.y + mb * p.ldy + jb, p.ldy, nv, k0 > 0, last && p.bias ? p.bias + jb : nullptr);
                    }
                }
            }
            continue;
        }
        for (int64_t k0 = 0; k0 < p.K; k0 += k.kc) {
            const int kc = int(std::min<int64_t>(k.kc, p.K - k0));
            const bool accumulate = k0 > 0, last = k0 + kc == p.K;
            const uint8_t* b;
            size_t stride;
            if (P.packed) {
                stride = P.packed->panel_bytes();
                b = P.packed->data() + size_t(nc0 / kPanel) * stride + kern::panel_offset(P.fmt, k0);
            } else {
                stride = kern::panel_bytes(P.fmt, kc);
                pack_block(P, nc0, ceil_div(nc1 - nc0, kPanel), k0, kc, kc, bbuf, tmp, zeros, k.kc);
                b = bbuf;
            }
            for (int64_t mb = m0; mb < m1; mb += k.mr) {
                const int rows = int(std::min<int64_t>(k.mr, m1 - mb));
                const uint8_t* a;
                if (hoist) {
                    a = abig + size_t(((mb - m0) / k.mr) * kbs + k0 / k.kc) * ab;
                } else {
                    k.prep_a(rows, p.x + mb * p.ldx + k0, p.ldx, kc, ap);
                    a = ap;
                }
                for (int64_t jb = nc0; jb < nc1; jb += k.nr) {
                    const int nv = int(std::min<int64_t>(k.nr, nc1 - jb));
                    k.ukernel(rows, kc, a, b + size_t((jb - nc0) / kPanel) * stride, stride, p.y + mb * p.ldy + jb,
                              p.ldy, nv, accumulate, last && p.bias ? p.bias + jb : nullptr);
                }
            }
        }
    }
}

// Residual int8 activations (kernels/kernels.h): the M rows of x and the M rows of their residuals stacked into one
// 2M-row product (one pass over the weights, row blocks of both kinds sharing every panel), then summed per element.
// The residuals come from the scalar reference (act_block_residual), so every ISA multiplies the same values; each
// row's result is a fixed function of that row, so thread count and path still cannot change a bit. Own per-thread
// buffer: the inner product uses t_scratch on this thread too.
thread_local Scratch t_residual;

void matmul_residual(const float* x, int64_t M, int64_t ldx, const WeightRef& W, const float* bias, float* y,
                     int64_t ldy, ThreadPool* pool) {
    const int64_t N = W.rows, K = W.cols;
    const size_t xbytes = align64(sizeof(float) * size_t(2 * M) * size_t(K));
    uint8_t* buf = t_residual.get(xbytes + sizeof(float) * size_t(2 * M) * size_t(N));
    float* x2 = reinterpret_cast<float*>(buf);
    float* y2 = reinterpret_cast<float*>(buf + xbytes);
    const int tasks = int(std::min<int64_t>(pool ? pool->size() : 1, M));
    run_tasks(pool, tasks, [&](int64_t tb, int64_t te, int) {
        for (int64_t t = tb; t < te; ++t) {
            const Range r = split(M, tasks, int(t));
            for (int64_t m = r.b; m < r.e; ++m) {
                std::memcpy(x2 + m * K, x + m * ldx, sizeof(float) * size_t(K));
                for (int64_t b = 0; b < K; b += 32) act_block_residual(x + m * ldx + b, x2 + (M + m) * K + b);
            }
        }
    });
    WeightRef once = W;
    once.residual_activations = false;
    matmul(x2, 2 * M, K, once, nullptr, y2, N, pool);
    for (int64_t m = 0; m < M; ++m)
        for (int64_t n = 0; n < N; ++n) {
            const float v = y2[m * N + n] + y2[(M + m) * N + n];
            y[m * ldy + n] = bias ? v + bias[n] : v;
        }
}

// matmul's argument checks (throwing tp::Error); false when there is nothing to compute (M or N is 0).
bool check_args(const float* x, int64_t M, int64_t ldx, const WeightRef& W, const float* y, int64_t ldy) {
    const int64_t N = W.rows, K = W.cols;
    if (M < 0 || N < 0 || K < 0) fail("matmul: negative shape M=", M, " N=", N, " K=", K);
    compute_format(W.type);        // throws for unsupported types
    ggml_row_size(W.type, K);      // throws when K is not a multiple of the block size
    if (W.packed && (W.packed->type() != W.type || W.packed->rows() != N || W.packed->cols() != K))
        fail("matmul: pre-packed panels (", ggml_type_name(W.packed->type()), " ", W.packed->rows(), " x ",
             W.packed->cols(), ") do not match the weight (", ggml_type_name(W.type), " ", N, " x ", K, ")");
    if (M == 0 || N == 0) return false;
    if (ldx < K) fail("matmul: ldx=", ldx, " is less than K=", K);
    if (ldy < N) fail("matmul: ldy=", ldy, " is less than N=", N);
    if (!y || (K > 0 && (!x || (!W.data && !W.packed)))) fail("matmul: null x, W.data or y");
    return true;
}

bool residual_path(const WeightRef& W) {
    const ComputeFormat f = compute_format(W.type);
    return W.residual_activations && (f == ComputeFormat::Q8 || f == ComputeFormat::Q4);
}

// Scratch of matmul_serial: the small-M path's prepared activations then its tile scratch, or the one GEMM task's.
size_t serial_scratch_bytes(const Panels& P) {
    if (ceil_div(P.p.M, P.k.mr) <= kSmallMRowBlocks) return align64(small_m_act_bytes(P, P.p.M)) + small_m_scratch(P);
    return gemm_scratch(P, ceil_div(P.p.M, P.k.mr) * P.k.mr, ceil_div(P.p.N, kPanel) * kPanel);
}

// matmul, or (serial != null, pool null) matmul_serial with its caller's scratch.
void matmul_run(const float* x, int64_t M, int64_t ldx, const WeightRef& W, const float* bias, float* y, int64_t ldy,
                ThreadPool* pool, uint8_t* serial) {
    const int64_t N = W.rows, K = W.cols;
    if (!check_args(x, M, ldx, W, y, ldy)) return;
    const ComputeFormat fmt = compute_format(W.type);
    const size_t stride = ggml_row_size(W.type, K);
    if (K == 0) {
        for (int64_t m = 0; m < M; ++m)
            for (int64_t n = 0; n < N; ++n) y[m * ldy + n] = bias ? bias[n] : 0.0f;
        return;
    }

    if (residual_path(W)) {
        if (serial) fail("matmul_serial: residual activations are not supported");
        matmul_residual(x, M, ldx, W, bias, y, ldy, pool);
        return;
    }

    const IsaKernels& isa = kernels_for(active_isa());
    const MatmulProblem p{x, M, ldx, W.type, static_cast<const uint8_t*>(W.data), stride, N, K, bias, y, ldy};

    int T = pool ? pool->size() : 1;
    const double macs = double(M) * double(N) * double(K);
    if (macs < kMinMacsPerThread * T) T = std::max(1, int(macs / kMinMacsPerThread));

    const FormatKernels& k = *isa.fmt[int(fmt)];
    const Panels P{int(fmt), k, *isa.f32, p, W.packed};
    const int64_t panels = ceil_div(N, kPanel), mblocks = ceil_div(M, k.mr);

    if (mblocks <= kSmallMRowBlocks) {
        // Small M: the caller prepares the activations, then chunks of nr-column tiles of about kSmallMChunkBytes
        // of weights each (a grain fixed by the shape, not the thread count) are claimed by whichever thread is
        // free, so a late or descheduled worker costs at most its claimed chunk.
        const size_t act_bytes = small_m_act_bytes(P, M);
        const SmallM s = small_m_prepare(P, serial ? serial : t_act.get(act_bytes));
        const int64_t units = ceil_div(N, k.nr);
        const size_t tile_bytes = kern::panel_bytes(int(fmt), K) * size_t(k.nr / kPanel);
        const int64_t grain = std::max<int64_t>(1, int64_t(kSmallMChunkBytes / tile_bytes));
        const size_t need = small_m_scratch(P);
        auto tiles = [&](int64_t tb, int64_t te, int) {
            uint8_t* scratch = !need ? nullptr : serial ? serial + align64(act_bytes) : t_scratch.get(need);
            small_m(P, s, tb * k.nr, std::min(N, te * k.nr), scratch);
        };
        if (T <= 1 || units <= grain)
            tiles(0, units, 0);
        else
            pool->parallel_for(units, grain, tiles);
        return;
    }

    // GEMM: a grid of nch x mch tiles (in 16-column panels x MR row blocks), chosen to minimise the largest task's
    // cost: its multiply-adds, preparing its rows' activations (every task prepares the rows it covers, so a split
    // of the columns prepares each row once per column part), and reading its columns' weights (packing them,
    // unless pre-packed).
    int nch = 1, mch = 1;
    if (T > 1) {
        double best = -1;
        const double pack_rows = W.packed ? 2.0 : 8.0;  // per weight element, in rows of multiply-adds
        const double prep_cols = 8.0;                    // per activation element, in columns of multiply-adds
        for (int a = 1; a <= T && a <= panels; ++a)
            for (int b = 1; a * b <= T && b <= mblocks; ++b) {
                const double cols = double(ceil_div(panels, a)) * kPanel;
                const double rows = double(ceil_div(mblocks, b)) * k.mr;
                const double cost = cols * (rows + pack_rows) + rows * prep_cols;
                if (best < 0 || cost < best * 0.999) {
                    best = cost;
                    nch = a;
                    mch = b;
                }
            }
    }
    const int tasks = nch * mch;
    const size_t need = gemm_scratch(P, ceil_div(mblocks, mch) * k.mr, ceil_div(panels, nch) * kPanel);
    // The caller's (the tasks run on other threads). Not touched by matmul_serial: a thread's first use of a
    // thread_local with a destructor registers it (__cxa_thread_atexit allocates), so a worker's first serial GEMM
    // inside a steady-state step would allocate.
    Scratch* slots = serial ? nullptr : t_gemm_slots;
    const int n_slots = tasks > 1 && pool ? std::min(pool->size(), kGemmSlots) : 1;
    if (!serial)
        for (int i = 0; i < n_slots; ++i) slots[i].get(need);
    run_tasks(pool, tasks, [&](int64_t tb, int64_t te, int slot) {
        uint8_t* scratch = serial ? serial : slot < n_slots ? slots[slot].get(need) : t_scratch.get(need);
        for (int64_t t = tb; t < te; ++t) {
            const Range rn = split(panels, nch, int(t / mch));
            const Range rm = split(mblocks, mch, int(t % mch));
            const int64_t n0 = rn.b * kPanel, n1 = std::min(N, rn.e * kPanel);
            const int64_t m0 = rm.b * k.mr, m1 = std::min(M, rm.e * k.mr);
            if (n0 < n1 && m0 < m1) gemm(P, m0, m1, n0, n1, scratch);
        }
    });
}

}  // namespace

void matmul(const float* x, int64_t M, int64_t ldx, const WeightRef& W, const float* bias, float* y, int64_t ldy,
            ThreadPool* pool) {
    matmul_run(x, M, ldx, W, bias, y, ldy, pool, nullptr);
}

size_t matmul_serial_scratch_bytes(int64_t M, const WeightRef& W) {
    const int64_t K = W.cols;
    ggml_row_size(W.type, K);  // throws when K is not a multiple of the block size
    const ComputeFormat fmt = compute_format(W.type);
    if (M <= 0 || W.rows <= 0 || K <= 0) return 64;
    const IsaKernels& isa = kernels_for(active_isa());
    const FormatKernels& k = *isa.fmt[int(fmt)];
    // The largest M of each path up to M (the small-M path's scratch is not below the GEMM path's for fewer rows).
    size_t bytes = 0;
    for (int64_t m : {M, std::min<int64_t>(M, kSmallMRowBlocks * k.mr)}) {
        const MatmulProblem p{nullptr, m, K, W.type, nullptr, ggml_row_size(W.type, K), W.rows, K, nullptr, nullptr, 0};
        bytes = std::max(bytes, serial_scratch_bytes(Panels{int(fmt), k, *isa.f32, p, W.packed}));
    }
    return bytes + 64;
}

void matmul_serial(const float* x, int64_t M, int64_t ldx, const WeightRef& W, const float* bias, float* y,
                   int64_t ldy, void* scratch) {
    if (!scratch || reinterpret_cast<uintptr_t>(scratch) % 64 != 0) fail("matmul_serial: scratch is null or not 64-byte aligned");
    matmul_run(x, M, ldx, W, bias, y, ldy, nullptr, static_cast<uint8_t*>(scratch));
}

void matmul_multi(const float* x, int64_t M, int64_t ldx, const MatmulTarget* t, int count, ThreadPool* pool) {
    constexpr int kMaxFused = 4;
    for (int g0 = 0; g0 < count; g0 += kMaxFused) {
        const int n = std::min(kMaxFused, count - g0);
        const MatmulTarget* g = t + g0;
        // One region only when every product takes the small-M path with the same prepared activations.
        bool fuse = n > 1 && M > 0 && g[0].W.cols > 0;
        for (int i = 0; i < n && fuse; ++i)
            fuse = g[i].W.type == g[0].W.type && g[i].W.cols == g[0].W.cols && g[i].W.rows > 0 && !residual_path(g[i].W);
        const ComputeFormat fmt = compute_format(g[0].W.type);
        const IsaKernels& isa = kernels_for(active_isa());
        const FormatKernels& k = *isa.fmt[int(fmt)];
        if (fuse) fuse = ceil_div(M, k.mr) <= kSmallMRowBlocks;
        if (!fuse) {
            for (int i = 0; i < n; ++i) matmul(x, M, ldx, g[i].W, g[i].bias, g[i].y, g[i].ldy, pool);
            continue;
        }
        for (int i = 0; i < n; ++i) check_args(x, M, ldx, g[i].W, g[i].y, g[i].ldy);
        const int64_t K = g[0].W.cols;
        MatmulProblem probs[kMaxFused];
        int64_t units[kMaxFused], total_units = 0;
        double macs = 0;
        size_t need = 0;
        for (int i = 0; i < n; ++i) {
            const WeightRef& W = g[i].W;
            probs[i] = MatmulProblem{x, M, ldx, W.type, static_cast<const uint8_t*>(W.data), ggml_row_size(W.type, K),
                                     W.rows, K, g[i].bias, g[i].y, g[i].ldy};
            units[i] = ceil_div(W.rows, k.nr);
            total_units += units[i];
            macs += double(M) * double(W.rows) * double(K);
            need = std::max(need, small_m_scratch(Panels{int(fmt), k, *isa.f32, probs[i], W.packed}));
        }
        const SmallM s = small_m_prepare(Panels{int(fmt), k, *isa.f32, probs[0], g[0].W.packed},
                                         t_act.get(small_m_act_bytes(Panels{int(fmt), k, *isa.f32, probs[0], nullptr}, M)));
        const size_t tile_bytes = kern::panel_bytes(int(fmt), K) * size_t(k.nr / kPanel);
        const int64_t grain = std::max<int64_t>(1, int64_t(kSmallMChunkBytes / tile_bytes));
        // Units of the products one after another; a chunk may span two.
        auto tiles = [&](int64_t tb, int64_t te, int) {
            uint8_t* scratch = need ? t_scratch.get(need) : nullptr;
            int64_t base = 0;
            for (int i = 0; i < n; base += units[i], ++i) {
                const int64_t lo = std::max(tb, base), hi = std::min(te, base + units[i]);
                if (lo < hi)
                    small_m(Panels{int(fmt), k, *isa.f32, probs[i], g[i].W.packed}, s, (lo - base) * k.nr,
                            std::min(probs[i].N, (hi - base) * k.nr), scratch);
            }
        };
        const int T = pool ? pool->size() : 1;
        if (T <= 1 || macs < 2 * kMinMacsPerThread || total_units <= grain)
            tiles(0, total_units, 0);
        else
            pool->parallel_for(total_units, grain, tiles);
    }
}

std::unique_ptr<PackedWeights> pack_weights(const WeightRef& w, ThreadPool* pool) {
    if (w.type == GGMLType::F16) return nullptr;  // widened per call (f32 panels would double its memory)
    std::unique_ptr<PackedWeights> out;
    pack_weights_into(w, out, pool);
    return out;
}

void pack_weights_into(const WeightRef& w, std::unique_ptr<PackedWeights>& out, ThreadPool* pool) {
    const ComputeFormat fmt = compute_format(w.type);
    if (w.type == GGMLType::F16) fail("pack_weights: f16 matrices are not pre-packed");
    const int64_t N = w.rows, K = w.cols;
    if (N <= 0 || K <= 0) fail("pack_weights: empty matrix ", N, " x ", K);
    if (!w.data) fail("pack_weights: null data");
    const size_t stride = ggml_row_size(w.type, K);
    if (!out) out.reset(new PackedWeights());
    const int64_t np = ceil_div(N, kPanel);
    const size_t panel_bytes = kern::panel_bytes(int(fmt), K);  // a multiple of 64
    const size_t bytes = panel_bytes * size_t(np);
    if (bytes > out->capacity_) {
        std::free(out->data_);
        out->data_ = nullptr;
        out->capacity_ = out->bytes_ = 0;
        out->data_ = kern::alloc_panels(bytes);
        if (!out->data_) throw std::bad_alloc();
        out->capacity_ = bytes;
    }
    out->type_ = w.type;
    out->rows_ = N;
    out->cols_ = K;
    out->panel_bytes_ = panel_bytes;
    out->bytes_ = bytes;

    const IsaKernels& isa = kernels_for(active_isa());
    const FormatKernels& k = *isa.fmt[int(fmt)];
    const MatmulProblem p{nullptr, 0, 0, w.type, static_cast<const uint8_t*>(w.data), stride, N, K, nullptr, nullptr, 0};
    const Panels P{int(fmt), k, *isa.f32, p, nullptr};
    const int tasks = int(std::min<int64_t>(pool ? pool->size() : 1, np));
    const size_t need = f32_tmp_bytes(k) + 64;
    run_tasks(pool, tasks, [&](int64_t tb, int64_t te, int) {
        float* tmp = reinterpret_cast<float*>(t_scratch.get(need));
        float* zeros = tmp + size_t(kPanel) * k.kc;
        std::memset(zeros, 0, sizeof(float) * size_t(k.kc));
        for (int64_t t = tb; t < te; ++t) {
            const Range r = split(np, tasks, int(t));
            if (r.b < r.e)
                pack_block(P, r.b * kPanel, r.e - r.b, 0, K, K, out->data_ + size_t(r.b) * out->panel_bytes_, tmp,
                           zeros, k.kc);
        }
    });
}

}  // namespace tp
