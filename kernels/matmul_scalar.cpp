// Portable matmul kernels (baseline x86-64 or any CPU): GCC/Clang generic 4-lane vectors (SSE2 on x86-64, no FMA:
// every step is a rounded multiply then a rounded add). Called when the dispatcher chose Isa::Scalar.
#include <cstring>
#include <vector>

#include "kernels/matmul_internal.h"

namespace tp {
namespace kern {
namespace {

constexpr int MR = 3;  // 3 rows x 16 columns = 12 vector accumulators
constexpr int NR = kPanel;
constexpr int KC = 256;
constexpr int NC = 512;

typedef float v4 __attribute__((vector_size(16)));

inline v4 ld4(const float* p) {
    v4 v;
    std::memcpy(&v, p, sizeof v);
    return v;
}
inline void st4(float* p, v4 v) { std::memcpy(p, &v, sizeof v); }
inline v4 splat4(float a) { return v4{a, a, a, a}; }

// All 65536 halves widened once (exact, from the reference conversion): CPUs without F16C convert by lookup.
const float* f16_table() {
    static const std::vector<float> table = [] {
        std::vector<float> t(65536);
        for (uint32_t h = 0; h < 65536; ++h) t[h] = fp16_to_fp32(uint16_t(h));
        return t;
    }();
    return table.data();
}

void dequant(GGMLType t, const uint8_t* row, int64_t k0, int64_t len, float* dst) {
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

void transpose_panel(const float* const* rows, int kc, float* dst) {
    for (int j = 0; j < NR; ++j)
        for (int k = 0; k < kc; ++k) dst[k * NR + j] = rows[j][k];
}

void pack_a(int rows, const float* x, int64_t ldx, int kc, float* ap) {
    for (int i = 0; i < rows; ++i)
        for (int k = 0; k < kc; ++k) ap[k * rows + i] = x[i * ldx + k];
}

template <int R>
void ukernel_r(int kc, const float* ap, const float* bp, float* c, int64_t ldc, int nv, bool accumulate,
               const float* bias) {
    v4 t[R][4];
    for (int i = 0; i < R; ++i) {
        float row[NR] = {};
        if (accumulate)
            for (int j = 0; j < nv; ++j) row[j] = c[i * ldc + j];
        for (int q = 0; q < 4; ++q) t[i][q] = ld4(row + 4 * q);
    }
    for (int k = 0; k < kc; ++k) {
        v4 b[4];
        for (int q = 0; q < 4; ++q) b[q] = ld4(bp + k * NR + 4 * q);
        for (int i = 0; i < R; ++i) {
            const v4 a = splat4(ap[k * R + i]);
            for (int q = 0; q < 4; ++q) t[i][q] += a * b[q];
        }
    }
    float bb[NR] = {};
    if (bias)
        for (int j = 0; j < nv; ++j) bb[j] = bias[j];
    for (int i = 0; i < R; ++i) {
        float row[NR];
        for (int q = 0; q < 4; ++q) st4(row + 4 * q, bias ? t[i][q] + ld4(bb + 4 * q) : t[i][q]);
        for (int j = 0; j < nv; ++j) c[i * ldc + j] = row[j];
    }
}

void ukernel(int rows, int kc, const float* ap, const float* bp, size_t panel_stride, float* c, int64_t ldc, int nv,
             bool accumulate, const float* bias) {
    (void)panel_stride;  // nr = one panel
    switch (rows) {
        case 3: ukernel_r<3>(kc, ap, bp, c, ldc, nv, accumulate, bias); break;
        case 2: ukernel_r<2>(kc, ap, bp, c, ldc, nv, accumulate, bias); break;
        default: ukernel_r<1>(kc, ap, bp, c, ldc, nv, accumulate, bias); break;
    }
}

// Dot products of one x row with GN weight rows: 8 lane partial sums per element (lane l takes k = l mod 8; the
// tail is zero-padded), then a fixed tree: (l0 + l4) + (l2 + l6) + ((l1 + l5) + (l3 + l7)).
template <int GN>
void dot_row(const float* x, const float* const* w, int64_t K, float* out) {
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

void dot(int gm, int gn, const float* x, int64_t ldx, const float* const* w, int64_t K, float* out) {
    for (int m = 0; m < gm; ++m) {
        const float* xr = x + m * ldx;
        float* o = out + m * gn;
        if (gn == 8) {
            dot_row<4>(xr, w, K, o);
            dot_row<4>(xr, w + 4, K, o + 4);
        } else if (gn == 4) {
            dot_row<4>(xr, w, K, o);
        } else {
            dot_row<1>(xr, w, K, o);
        }
    }
}

}  // namespace

extern const IsaKernels kKernelsScalar = {
    "scalar",
    {MR, NR, KC, NC, &dequant, &transpose_panel, &pack_a, &ukernel, &dot, 6, 0},
};

}  // namespace kern
}  // namespace tp
