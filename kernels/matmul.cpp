// matmul dispatch: argument checks, path choice (small-M GEMV style vs packed GEMM), the split of the output into
// tiles over the thread pool, per-thread scratch, and the portable (baseline x86-64 / any CPU) kernels.
//
// Determinism: each ISA's kernels compute every output element with a fixed sequence of operations that depends
// only on its x row, its W row, K and the path (which depends on M alone), never on which tile it falls in. So the
// tile split, and with it the thread count, cannot change any bit of the result.
#include <algorithm>
#include <cstdlib>
#include <cstring>
#include <new>
#include <vector>

#include "base/error.h"
#include "kernels/kernels.h"
#include "kernels/matmul_internal.h"

namespace tp {
namespace kern {

size_t gemm_scratch_floats(const IsaKernels& k) {
    return size_t(k.kc) * size_t(k.nc) + size_t(k.nr + k.mr + 1) * size_t(k.kc) + 64;
}
size_t gemv_scratch_floats(int64_t K) { return size_t(kGemvMaxRows) * size_t((K + 15) & ~int64_t(15)) + 64; }

namespace {

// ---------------------------------------------------------------------------------------------------------------
// Portable kernels: the same two algorithms with GCC/Clang generic 4-lane vectors (SSE2 on x86-64, no FMA:
// every step is a rounded multiply then a rounded add).

constexpr int GMR = 6;
constexpr int GNR = 8;
constexpr int GKC = 256;
constexpr int GNC = 512;

typedef float v4 __attribute__((vector_size(16)));

inline v4 ld4(const float* p) {
    v4 v;
    std::memcpy(&v, p, sizeof v);
    return v;
}
inline void st4(float* p, v4 v) { std::memcpy(p, &v, sizeof v); }
inline v4 splat4(float a) { return v4{a, a, a, a}; }

inline int64_t imin(int64_t a, int64_t b) { return a < b ? a : b; }

// All 65536 halves widened once (exact, from the reference conversion): CPUs without F16C convert by lookup.
const float* f16_table() {
    static const std::vector<float> table = [] {
        std::vector<float> t(65536);
        for (uint32_t h = 0; h < 65536; ++h) t[h] = fp16_to_fp32(uint16_t(h));
        return t;
    }();
    return table.data();
}

void g_dequant_segment(GGMLType t, const uint8_t* row, int64_t k0, int64_t len, float* dst) {
    switch (t) {
        case GGMLType::F32:
            std::memcpy(dst, reinterpret_cast<const float*>(row) + k0, size_t(len) * sizeof(float));
            return;
        case GGMLType::F16: {
            const float* tab = f16_table();
            const uint8_t* s = row + 2 * size_t(k0);
            for (int64_t i = 0; i < len; ++i) {
                uint16_t h;
                std::memcpy(&h, s + 2 * i, 2);
                dst[i] = tab[h];
            }
            return;
        }
        case GGMLType::BF16: {
            const uint8_t* s = row + 2 * size_t(k0);
            for (int64_t i = 0; i < len; ++i) {
                uint16_t h;
                std::memcpy(&h, s + 2 * i, 2);
                const uint32_t u = uint32_t(h) << 16;
                std::memcpy(dst + i, &u, 4);
            }
            return;
        }
        default: dequantize_row_ref(t, row + ggml_row_size(t, k0), dst, len); return;
    }
}

void g_pack_b(const MatmulProblem& p, int64_t nb0, int64_t nb1, int64_t k0, int kc, float* bp, float* tmp) {
    for (int64_t jb = nb0; jb < nb1; jb += GNR) {
        float* dst = bp + ((jb - nb0) / GNR) * int64_t(kc) * GNR;
        for (int j = 0; j < GNR; ++j) {
            const int64_t n = jb + j;
            if (n >= nb1) {
                for (int k = 0; k < kc; ++k) dst[k * GNR + j] = 0.0f;
                continue;
            }
            g_dequant_segment(p.type, p.w + size_t(n) * p.w_stride, k0, kc, tmp);
            for (int k = 0; k < kc; ++k) dst[k * GNR + j] = tmp[k];
        }
    }
}

// c[i, j] (i < R, j < nv) = (accumulate ? c : 0) + sum_k x[i, k] * bp[k, j] in k order, + bias[j].
template <int R>
void g_ukernel(int kc, const float* x, int64_t ldx, const float* bp, float* c, int64_t ldc, int nv, bool accumulate,
               const float* bias) {
    v4 t0[R], t1[R];
    for (int i = 0; i < R; ++i) {
        float row[GNR] = {};
        if (accumulate)
            for (int j = 0; j < nv; ++j) row[j] = c[i * ldc + j];
        t0[i] = ld4(row);
        t1[i] = ld4(row + 4);
    }
    for (int k = 0; k < kc; ++k) {
        const v4 b0 = ld4(bp + k * GNR), b1 = ld4(bp + k * GNR + 4);
        for (int i = 0; i < R; ++i) {
            const v4 a = splat4(x[i * ldx + k]);
            t0[i] += a * b0;
            t1[i] += a * b1;
        }
    }
    float bb[GNR] = {};
    if (bias)
        for (int j = 0; j < nv; ++j) bb[j] = bias[j];
    for (int i = 0; i < R; ++i) {
        float row[GNR];
        st4(row, bias ? t0[i] + ld4(bb) : t0[i]);
        st4(row + 4, bias ? t1[i] + ld4(bb + 4) : t1[i]);
        for (int j = 0; j < nv; ++j) c[i * ldc + j] = row[j];
    }
}

void g_gemm(const MatmulProblem& p, int64_t m0, int64_t m1, int64_t n0, int64_t n1, float* scratch) {
    float* bp = scratch;
    float* tmp = bp + GKC * GNC;
    for (int64_t nc0 = n0; nc0 < n1; nc0 += GNC) {
        const int64_t nc1 = imin(nc0 + GNC, n1);
        for (int64_t k0 = 0; k0 < p.K; k0 += GKC) {
            const int kc = int(imin(GKC, p.K - k0));
            const bool accumulate = k0 > 0, last = k0 + kc == p.K;
            g_pack_b(p, nc0, nc1, k0, kc, bp, tmp);
            for (int64_t mb = m0; mb < m1; mb += GMR) {
                const int64_t r = imin(GMR, m1 - mb);
                const float* xa = p.x + mb * p.ldx + k0;
                for (int64_t jb = nc0; jb < nc1; jb += GNR) {
                    const int nv = int(imin(GNR, nc1 - jb));
                    const float* b = bp + ((jb - nc0) / GNR) * int64_t(kc) * GNR;
                    float* c = p.y + mb * p.ldy + jb;
                    const float* bias = (last && p.bias) ? p.bias + jb : nullptr;
                    switch (r) {
                        case 6: g_ukernel<6>(kc, xa, p.ldx, b, c, p.ldy, nv, accumulate, bias); break;
                        case 5: g_ukernel<5>(kc, xa, p.ldx, b, c, p.ldy, nv, accumulate, bias); break;
                        case 4: g_ukernel<4>(kc, xa, p.ldx, b, c, p.ldy, nv, accumulate, bias); break;
                        case 3: g_ukernel<3>(kc, xa, p.ldx, b, c, p.ldy, nv, accumulate, bias); break;
                        case 2: g_ukernel<2>(kc, xa, p.ldx, b, c, p.ldy, nv, accumulate, bias); break;
                        default: g_ukernel<1>(kc, xa, p.ldx, b, c, p.ldy, nv, accumulate, bias); break;
                    }
                }
            }
        }
    }
}

// Dot products of one x row with GN weight rows: 8 lane partial sums per element (lane l takes k = l mod 8; the
// tail is zero-padded), then a fixed tree: (l0 + l4) + (l2 + l6) + ((l1 + l5) + (l3 + l7)).
template <int GN>
void g_dot(const float* x, const float* const* w, int64_t K, float* out) {
    v4 lo[GN], hi[GN];
    for (int n = 0; n < GN; ++n) lo[n] = hi[n] = v4{0, 0, 0, 0};
    int64_t k = 0;
    for (; k + 8 <= K; k += 8) {
        const v4 x0 = ld4(x + k), x1 = ld4(x + k + 4);
        for (int n = 0; n < GN; ++n) {
            lo[n] += x0 * ld4(w[n] + k);
            hi[n] += x1 * ld4(w[n] + k + 4);
        }
    }
    if (k < K) {
        float xt[8] = {}, wt[8];
        for (int64_t l = 0; k + l < K; ++l) xt[l] = x[k + l];
        for (int n = 0; n < GN; ++n) {
            for (int64_t l = 0; l < 8; ++l) wt[l] = k + l < K ? w[n][k + l] : 0.0f;
            lo[n] += ld4(xt) * ld4(wt);
            hi[n] += ld4(xt + 4) * ld4(wt + 4);
        }
    }
    for (int n = 0; n < GN; ++n) {
        float s[4];
        st4(s, lo[n] + hi[n]);
        out[n] = (s[0] + s[2]) + (s[1] + s[3]);
    }
}

void g_gemv(const MatmulProblem& p, int64_t n0, int64_t n1, float* scratch) {
    constexpr int GN = 4;
    const int64_t kpad = (p.K + 15) & ~int64_t(15);
    for (int64_t nb = n0; nb < n1; nb += GN) {
        const int g = int(imin(GN, n1 - nb));
        const float* rows[GN];
        for (int j = 0; j < g; ++j) {
            const uint8_t* wr = p.w + size_t(nb + j) * p.w_stride;
            if (p.type == GGMLType::F32) {
                rows[j] = reinterpret_cast<const float*>(wr);
            } else {
                g_dequant_segment(p.type, wr, 0, p.K, scratch + j * kpad);
                rows[j] = scratch + j * kpad;
            }
        }
        for (int64_t m = 0; m < p.M; ++m) {
            const float* xr = p.x + m * p.ldx;
            float* yr = p.y + m * p.ldy + nb;
            float out[GN];
            if (g == GN) {
                g_dot<GN>(xr, rows, p.K, out);
            } else {
                for (int j = 0; j < g; ++j) g_dot<1>(xr, rows + j, p.K, out + j);
            }
            for (int j = 0; j < g; ++j) yr[j] = p.bias ? out[j] + p.bias[nb + j] : out[j];
        }
    }
}

}  // namespace

extern const IsaKernels kKernelsGeneric = {"scalar", GMR, GNR, GKC, GNC, &g_gemm, &g_gemv};

}  // namespace kern

// -------------------------------------------------------------------------------------------------------------------

namespace {

using kern::IsaKernels;
using kern::MatmulProblem;

// Path choice by shape (measured on Zen 4, AVX-512 and AVX2 alike): the dot-product kernel needs no packing and
// wins for few rows, and up to ~32 rows when K is long enough to amortise its horizontal sums.
bool use_gemv(int64_t M, int64_t K) { return M <= 16 || (M <= 32 && K >= 1024); }
// Below this many multiply-adds per thread, extra threads cost more than they save.
constexpr double kMinMacsPerThread = 1 << 19;

const IsaKernels& kernels_for(Isa isa) {
    switch (isa) {
        case Isa::AVX512: return kern::kKernelsAvx512;
        case Isa::AVX2: return kern::kKernelsAvx2;
        default: return kern::kKernelsGeneric;
    }
}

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

void run_tasks(ThreadPool* pool, int tasks, FunctionRef<void(int64_t, int64_t, int)> fn) {
    if (tasks <= 1 || !pool) {
        fn(0, tasks, 0);
        return;
    }
    pool->parallel_for(tasks, fn);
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

    const IsaKernels& ks = kernels_for(active_isa());
    const MatmulProblem p{x, M, ldx, W.type, static_cast<const uint8_t*>(W.data), stride, N, K, bias, y, ldy};

    int T = pool ? pool->size() : 1;
    const double macs = double(M) * double(N) * double(K);
    if (macs < kMinMacsPerThread * T) T = std::max(1, int(macs / kMinMacsPerThread));

    if (use_gemv(M, K)) {
        // Columns in groups of kGemvMaxRows, contiguous ranges per task.
        const int64_t units = (N + kern::kGemvMaxRows - 1) / kern::kGemvMaxRows;
        const int tasks = int(std::min<int64_t>(T, units));
        const size_t need = kern::gemv_scratch_floats(K);
        run_tasks(pool, tasks, [&](int64_t tb, int64_t te, int) {
            float* scratch = t_scratch.get(need);
            for (int64_t t = tb; t < te; ++t) {
                const Range r = split(units, tasks, int(t));
                const int64_t n0 = r.b * kern::kGemvMaxRows, n1 = std::min(N, r.e * kern::kGemvMaxRows);
                if (n0 < n1) ks.gemv(p, n0, n1, scratch);
            }
        });
        return;
    }

    // GEMM: a grid of nch x mch tiles (in NR panels x MR row blocks), chosen to minimise the largest task's cost
    // (its multiply-adds plus the weight packing every task does for its columns).
    const int64_t panels = (N + ks.nr - 1) / ks.nr, mblocks = (M + ks.mr - 1) / ks.mr;
    int nch = 1, mch = 1;
    if (T > 1) {
        double best = -1;
        const double pack_rows = 8.0;  // packing one weight element costs about as much as 8 rows of FMAs
        for (int a = 1; a <= T && a <= panels; ++a)
            for (int b = 1; a * b <= T && b <= mblocks; ++b) {
                const double cols = double((panels + a - 1) / a) * ks.nr;
                const double rows = double((mblocks + b - 1) / b) * ks.mr;
                const double cost = cols * (rows + pack_rows);
                if (best < 0 || cost < best * 0.999) {
                    best = cost;
                    nch = a;
                    mch = b;
                }
            }
    }
    const int tasks = nch * mch;
    const size_t need = kern::gemm_scratch_floats(ks);
    run_tasks(pool, tasks, [&](int64_t tb, int64_t te, int) {
        float* scratch = t_scratch.get(need);
        for (int64_t t = tb; t < te; ++t) {
            const Range rn = split(panels, nch, int(t / mch));
            const Range rm = split(mblocks, mch, int(t % mch));
            const int64_t n0 = rn.b * ks.nr, n1 = std::min(N, rn.e * ks.nr);
            const int64_t m0 = rm.b * ks.mr, m1 = std::min(M, rm.e * ks.mr);
            if (n0 < n1 && m0 < m1) ks.gemm(p, m0, m1, n0, n1, scratch);
        }
    });
}

}  // namespace tp
