// The one matmul driver: argument checks, path choice (small-M dot products vs packed GEMM), the split of the
// output into tiles over the thread pool, the cache blocking loops and per-thread scratch. The ISA files
// (kernels/matmul_<isa>.cpp) provide only micro-kernels, packing and dequantisation (kernels/matmul_internal.h).
//
// Determinism: each ISA's kernels compute every output element with a fixed sequence of operations that depends
// only on its x row, its W row, K and the path (which depends on M and K alone), never on which tile it falls in.
// So the tile split, and with it the thread count, cannot change any bit of the result.
#include <algorithm>
#include <cstdlib>
#include <cstring>
#include <new>

#include "base/error.h"
#include "kernels/kernels.h"
#include "kernels/matmul_internal.h"

namespace tp {

namespace {

using kern::F32Kernels;
using kern::IsaKernels;
using kern::kPanel;
using kern::MatmulProblem;

// Path choice by shape (measured on Zen 4, AVX-512 and AVX2 alike): the dot-product kernel needs no packing and
// wins for few rows, and up to ~32 rows when K is long enough to amortise its horizontal sums.
bool use_gemv(int64_t M, int64_t K) { return M <= 16 || (M <= 32 && K >= 1024); }
// Below this many multiply-adds per thread, extra threads cost more than they save.
constexpr double kMinMacsPerThread = 1 << 19;
// Weight rows widened together by the small-M path (the widest dot group).
constexpr int kGemvMaxRows = 8;

const IsaKernels& kernels_for(Isa isa) {
    switch (isa) {
        case Isa::AVX512: return kern::kKernelsAvx512;
        case Isa::AVX2: return kern::kKernelsAvx2;
        default: return kern::kKernelsScalar;
    }
}

inline int64_t ceil_div(int64_t a, int64_t b) { return (a + b - 1) / b; }

// A growable 64-byte aligned per-thread buffer.
struct Scratch {
    float* p = nullptr;
    size_t n = 0;
    ~Scratch() { std::free(p); }
    float* get(size_t need) {
        if (need > n) {
            std::free(p);
            p = nullptr;
            n = 0;
            const size_t bytes = (need * sizeof(float) + 63) & ~size_t(63);
            p = static_cast<float*>(std::aligned_alloc(64, bytes));
            if (!p) throw std::bad_alloc();
            n = need;
        }
        return p;
    }
};
thread_local Scratch t_scratch;

bool supported_type(GGMLType t) {
    switch (t) {
        case GGMLType::F32:
        case GGMLType::F16:
        case GGMLType::BF16:
        case GGMLType::Q8_0:
        case GGMLType::Q4_0: return true;
        default: return false;
    }
}

struct Range {
    int64_t b, e;
};
inline Range split(int64_t units, int parts, int i) { return {units * i / parts, units * (i + 1) / parts}; }

void run_tasks(ThreadPool* pool, int tasks, const std::function<void(int64_t, int64_t, int)>& fn) {
    if (tasks <= 1 || !pool) {
        fn(0, tasks, 0);
        return;
    }
    pool->parallel_for(tasks, fn);
}

// ---- small M: dot products against weight rows read once (f32 in place, other types widened into scratch) ----

size_t gemv_scratch_floats(int64_t K) { return size_t(kGemvMaxRows) * size_t(ceil_div(K, 16) * 16) + 64; }

void gemv(const F32Kernels& k, const MatmulProblem& p, int64_t n0, int64_t n1, float* scratch) {
    const int64_t kpad = ceil_div(p.K, 16) * 16;
    const bool wide = p.M <= k.dot_wide_rows;
    const int gn = wide ? 8 : 4;
    const int64_t gmx = wide ? std::max<int64_t>(1, k.dot_wide_rows) : k.dot_max_rows;
    // Near-equal row groups of at most gmx rows (M = 10 runs as 5 + 5, keeping the accumulators busy).
    const int64_t groups = ceil_div(p.M, gmx);
    float out[kGemvMaxRows * 16];
    for (int64_t nb = n0; nb < n1; nb += gn) {
        const int g = int(std::min<int64_t>(gn, n1 - nb));
        const float* rows[kGemvMaxRows];
        for (int j = 0; j < g; ++j) {
            const uint8_t* wr = p.w + size_t(nb + j) * p.w_stride;
            if (p.type == GGMLType::F32) {
                rows[j] = reinterpret_cast<const float*>(wr);
            } else {
                k.dequant(p.type, wr, 0, p.K, scratch + j * kpad);
                rows[j] = scratch + j * kpad;
            }
        }
        int64_t mb = 0;
        for (int64_t gi = 0; gi < groups; ++gi) {
            const int gm = int(ceil_div(p.M - mb, groups - gi));
            for (int j0 = 0; j0 < g; j0 += (g == gn ? gn : 1)) {
                const int w = g == gn ? gn : 1;
                k.dot(gm, w, p.x + mb * p.ldx, p.ldx, rows + j0, p.K, out);
                for (int m = 0; m < gm; ++m) {
                    float* yr = p.y + (mb + m) * p.ldy + nb + j0;
                    for (int n = 0; n < w; ++n)
                        yr[n] = p.bias ? out[m * w + n] + p.bias[nb + j0 + n] : out[m * w + n];
                }
            }
            mb += gm;
        }
    }
}

// ---- large M: GotoBLAS-style blocking over panels packed per call ----

size_t gemm_scratch_floats(const F32Kernels& k) {
    return size_t(k.kc) * size_t(k.nc)            // B block: nc / 16 panels of kc x 16
           + size_t(kPanel) * size_t(k.kc)        // one panel's rows widened to f32
           + size_t(k.mr) * size_t(k.kc)          // A block
           + size_t(k.kc) + 64;                   // zero row
}

// Packs weight columns [nb0, nb1) x depth [k0, k0 + kc) into consecutive kc x 16 panels (zero past nb1).
void pack_b(const F32Kernels& k, const MatmulProblem& p, int64_t nb0, int64_t nb1, int64_t k0, int kc, float* bp,
            float* tmp, const float* zeros) {
    const size_t seg_bytes = p.w_stride * size_t(kc) / size_t(p.K);  // bytes of one row's [k0, k0 + kc)
    const size_t seg_off = p.w_stride * size_t(k0) / size_t(p.K);
    for (int64_t jb = nb0; jb < nb1; jb += kPanel) {
        // Prefetch the next panel's row segments: short strided reads are too irregular for the hardware
        // prefetcher, and the weights usually come from L3 or DRAM.
        for (int64_t n = jb + kPanel; n < jb + 2 * kPanel && n < nb1; ++n) {
            const char* s = reinterpret_cast<const char*>(p.w + size_t(n) * p.w_stride + seg_off);
            for (size_t b = 0; b < seg_bytes; b += 64) __builtin_prefetch(s + b);
        }
        const float* rows[kPanel];
        for (int j = 0; j < kPanel; ++j) {
            const int64_t n = jb + j;
            if (n >= nb1) {
                rows[j] = zeros;
            } else {
                // f32 rows are copied too: transposing straight from W reads 16 rows a (often 4 KiB-multiple)
                // stride apart, which thrashes L1 sets.
                k.dequant(p.type, p.w + size_t(n) * p.w_stride, k0, kc, tmp + j * k.kc);
                rows[j] = tmp + j * k.kc;
            }
        }
        k.transpose_panel(rows, kc, bp + ((jb - nb0) / kPanel) * int64_t(kc) * kPanel);
    }
}

void gemm(const F32Kernels& k, const MatmulProblem& p, int64_t m0, int64_t m1, int64_t n0, int64_t n1,
          float* scratch) {
    float* bp = scratch;
    float* tmp = bp + size_t(k.kc) * k.nc;
    float* ap = tmp + size_t(kPanel) * k.kc;
    float* zeros = ap + size_t(k.mr) * k.kc;
    std::memset(zeros, 0, sizeof(float) * size_t(k.kc));
    for (int64_t nc0 = n0; nc0 < n1; nc0 += k.nc) {
        const int64_t nc1 = std::min<int64_t>(nc0 + k.nc, n1);
        for (int64_t k0 = 0; k0 < p.K; k0 += k.kc) {
            const int kc = int(std::min<int64_t>(k.kc, p.K - k0));
            const bool accumulate = k0 > 0, last = k0 + kc == p.K;
            pack_b(k, p, nc0, nc1, k0, kc, bp, tmp, zeros);
            for (int64_t mb = m0; mb < m1; mb += k.mr) {
                const int rows = int(std::min<int64_t>(k.mr, m1 - mb));
                k.pack_a(rows, p.x + mb * p.ldx + k0, p.ldx, kc, ap);
                for (int64_t jb = nc0; jb < nc1; jb += k.nr) {
                    const int nv = int(std::min<int64_t>(k.nr, nc1 - jb));
                    const float* bias = (last && p.bias) ? p.bias + jb : nullptr;
                    k.ukernel(rows, kc, ap, bp + ((jb - nc0) / kPanel) * int64_t(kc) * kPanel,
                              size_t(kc) * kPanel, p.y + mb * p.ldy + jb, p.ldy, nv, accumulate, bias);
                }
            }
        }
    }
}

}  // namespace

void matmul(const float* x, int64_t M, int64_t ldx, const WeightRef& W, const float* bias, float* y, int64_t ldy,
            ThreadPool* pool) {
    const int64_t N = W.rows, K = W.cols;
    if (M < 0 || N < 0 || K < 0) fail("matmul: negative shape M=", M, " N=", N, " K=", K);
    if (!supported_type(W.type))
        fail("matmul: weight type ", ggml_type_name(W.type), " (id ", uint32_t(W.type), ") is not supported");
    const size_t stride = ggml_row_size(W.type, K);  // throws when K is not a multiple of the block size
    if (M == 0 || N == 0) return;
    if (ldx < K) fail("matmul: ldx=", ldx, " is less than K=", K);
    if (ldy < N) fail("matmul: ldy=", ldy, " is less than N=", N);
    if (!y || (K > 0 && (!x || !W.data))) fail("matmul: null x, W.data or y");
    if (K == 0) {
        for (int64_t m = 0; m < M; ++m)
            for (int64_t n = 0; n < N; ++n) y[m * ldy + n] = bias ? bias[n] : 0.0f;
        return;
    }

    const F32Kernels& ks = kernels_for(active_isa()).f32;
    const MatmulProblem p{x, M, ldx, W.type, static_cast<const uint8_t*>(W.data), stride, N, K, bias, y, ldy};

    int T = pool ? pool->size() : 1;
    const double macs = double(M) * double(N) * double(K);
    if (macs < kMinMacsPerThread * T) T = std::max(1, int(macs / kMinMacsPerThread));

    if (use_gemv(M, K)) {
        // Columns in groups of kGemvMaxRows, contiguous ranges per task.
        const int64_t units = ceil_div(N, kGemvMaxRows);
        const int tasks = int(std::min<int64_t>(T, units));
        const size_t need = gemv_scratch_floats(K);
        run_tasks(pool, tasks, [&](int64_t tb, int64_t te, int) {
            float* scratch = t_scratch.get(need);
            for (int64_t t = tb; t < te; ++t) {
                const Range r = split(units, tasks, int(t));
                const int64_t n0 = r.b * kGemvMaxRows, n1 = std::min(N, r.e * kGemvMaxRows);
                if (n0 < n1) gemv(ks, p, n0, n1, scratch);
            }
        });
        return;
    }

    // GEMM: a grid of nch x mch tiles (in 16-column panels x MR row blocks), chosen to minimise the largest task's
    // cost (its multiply-adds plus the weight packing every task does for its columns).
    const int64_t panels = ceil_div(N, kPanel), mblocks = ceil_div(M, ks.mr);
    int nch = 1, mch = 1;
    if (T > 1) {
        double best = -1;
        const double pack_rows = 8.0;  // packing one weight element costs about as much as 8 rows of FMAs
        for (int a = 1; a <= T && a <= panels; ++a)
            for (int b = 1; a * b <= T && b <= mblocks; ++b) {
                const double cols = double(ceil_div(panels, a)) * kPanel;
                const double rows = double(ceil_div(mblocks, b)) * ks.mr;
                const double cost = cols * (rows + pack_rows);
                if (best < 0 || cost < best * 0.999) {
                    best = cost;
                    nch = a;
                    mch = b;
                }
            }
    }
    const int tasks = nch * mch;
    const size_t need = gemm_scratch_floats(ks);
    run_tasks(pool, tasks, [&](int64_t tb, int64_t te, int) {
        float* scratch = t_scratch.get(need);
        for (int64_t t = tb; t < te; ++t) {
            const Range rn = split(panels, nch, int(t / mch));
            const Range rm = split(mblocks, mch, int(t % mch));
            const int64_t n0 = rn.b * kPanel, n1 = std::min(N, rn.e * kPanel);
            const int64_t m0 = rm.b * ks.mr, m1 = std::min(M, rm.e * ks.mr);
            if (n0 < n1 && m0 < m1) gemm(ks, p, m0, m1, n0, n1, scratch);
        }
    });
}

}  // namespace tp
