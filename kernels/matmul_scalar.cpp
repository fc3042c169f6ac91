// Portable matmul kernels (baseline x86-64 or any CPU), called when the dispatcher chose Isa::Scalar.
// F32: GCC/Clang generic 4-lane vectors (SSE2 on x86-64, no FMA: every step is a rounded multiply then a rounded
// add). BF16 and int8: plain loops doing exactly the reference sequence (kernels/kernels.h), so they match the SIMD
// kernels bit for bit.
#include <cmath>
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

void pack_a(int rows, const float* x, int64_t ldx, int kc, void* out) {
    float* ap = static_cast<float*>(out);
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

void ukernel(int rows, int kc, const void* a, const uint8_t* b, size_t panel_stride, float* c, int64_t ldc, int nv,
             bool accumulate, const float* bias) {
    (void)panel_stride;  // nr = one panel
    const float* ap = static_cast<const float*>(a);
    const float* bp = reinterpret_cast<const float*>(b);
    switch (rows) {
        case 3: ukernel_r<3>(kc, ap, bp, c, ldc, nv, accumulate, bias); break;
        case 2: ukernel_r<2>(kc, ap, bp, c, ldc, nv, accumulate, bias); break;
        default: ukernel_r<1>(kc, ap, bp, c, ldc, nv, accumulate, bias); break;
    }
}

// ---- BF16 (emulated exactly: products of bf16 values are exact in f32, so multiply-then-add is VDPBF16PS) ----

constexpr int MR_BF16 = 4;

inline float bf16_bits(uint32_t h) {
    const uint32_t u = h << 16;
    float f;
    std::memcpy(&f, &u, 4);
    return f;
}

// float [p][rows][2]: the bf16-rounded activations of each pair, widened.
void prep_bf16(int rows, const float* x, int64_t ldx, int kc, void* out) {
    float* ap = static_cast<float*>(out);
    const int pairs = (kc + 1) / 2;
    for (int p = 0; p < pairs; ++p)
        for (int i = 0; i < rows; ++i)
            for (int h = 0; h < 2; ++h) {
                const int k = 2 * p + h;
                ap[(p * rows + i) * 2 + h] = k < kc ? bf16_bits(round_bf16(x[i * ldx + k])) : 0.0f;
            }
}

void ukernel_bf16(int rows, int kc, const void* a, const uint8_t* b, size_t panel_stride, float* c, int64_t ldc,
                  int nv, bool accumulate, const float* bias) {
    const float* ap = static_cast<const float*>(a);
    const uint32_t* bp = reinterpret_cast<const uint32_t*>(b);
    const int pairs = (kc + 1) / 2;
    float acc[MR_BF16][kPanel];
    for (int i = 0; i < rows; ++i)
        for (int j = 0; j < kPanel; ++j) acc[i][j] = accumulate && j < nv ? c[i * ldc + j] : 0.0f;
    for (int p = 0; p < pairs; ++p) {
        float lo[kPanel], hi[kPanel];
        for (int j = 0; j < kPanel; ++j) {
            lo[j] = bf16_bits(bp[p * kPanel + j] & 0xFFFFu);
            hi[j] = bf16_bits(bp[p * kPanel + j] >> 16);
        }
        for (int i = 0; i < rows; ++i) {
            const float a0 = ap[(p * rows + i) * 2], a1 = ap[(p * rows + i) * 2 + 1];
            for (int j = 0; j < kPanel; ++j) {
                acc[i][j] = acc[i][j] + a1 * hi[j];
                acc[i][j] = acc[i][j] + a0 * lo[j];
            }
        }
    }
    (void)panel_stride;  // nr = one panel
    for (int i = 0; i < rows; ++i)
        for (int j = 0; j < nv; ++j) c[i * ldc + j] = bias ? acc[i][j] + bias[j] : acc[i][j];
}

// ---- int8 (Q8_0 / Q4_0 weights x activations quantised per 32-block) ----

constexpr int MR_Q = 4;

// Per 32-block: int32 corr[rows] (-offset * sum q), float d[rows], int8 [group][rows][4].
template <int OFFSET>
void prep_q(int rows, const float* x, int64_t ldx, int kc, void* out) {
    uint8_t* ap = static_cast<uint8_t*>(out);
    for (int b = 0; b < kc / 32; ++b) {
        int32_t* corr = reinterpret_cast<int32_t*>(ap);
        float* d = reinterpret_cast<float*>(ap + 4 * rows);
        int8_t* q = reinterpret_cast<int8_t*>(ap + 8 * rows);
        for (int i = 0; i < rows; ++i) {
            int8_t qb[32];
            corr[i] = -OFFSET * quantize_act_block(x + i * ldx + 32 * b, qb, &d[i]);
            for (int g = 0; g < 8; ++g)
                for (int kk = 0; kk < 4; ++kk) q[(g * rows + i) * 4 + kk] = qb[4 * g + kk];
        }
        ap += size_t(rows) * 40;
    }
}

template <bool Q8>
void ukernel_q(int rows, int kc, const void* a, const uint8_t* bp, size_t panel_stride, float* c, int64_t ldc, int nv,
               bool accumulate, const float* bias) {
    const uint8_t* ap = static_cast<const uint8_t*>(a);
    const size_t data = Q8 ? kQ8BlockData : kQ4BlockData, rec = kQRecordHeader + 2 * data;
    float acc[MR_Q][kPanel];
    for (int i = 0; i < rows; ++i)
        for (int j = 0; j < kPanel; ++j) acc[i][j] = accumulate && j < nv ? c[i * ldc + j] : 0.0f;
    for (int b = 0; b < kc / 32; ++b) {
        const uint8_t* ab = ap + size_t(b) * rows * 40;
        const int32_t* corr = reinterpret_cast<const int32_t*>(ab);
        const float* dx = reinterpret_cast<const float*>(ab + 4 * rows);
        const int8_t* q = reinterpret_cast<const int8_t*>(ab + 8 * rows);
        const uint8_t* r = bp + size_t(b / 2) * rec;
        const uint16_t* scales = reinterpret_cast<const uint16_t*>(r) + (b % 2) * kPanel;
        const uint8_t* w = r + kQRecordHeader + size_t(b % 2) * data;
        for (int j = 0; j < kPanel; ++j) {
            const float dw = fp16_to_fp32(scales[j]);
            for (int i = 0; i < rows; ++i) {
                int32_t isum = corr[i];
                for (int g = 0; g < 8; ++g)
                    for (int kk = 0; kk < 4; ++kk) {
                        const int u = Q8 ? w[g * 64 + j * 4 + kk]
                                         : (w[(g / 2) * 64 + j * 4 + kk] >> (4 * (g % 2))) & 0x0F;
                        isum += u * q[(g * rows + i) * 4 + kk];
                    }
                acc[i][j] = std::fma(float(isum), dw * dx[i], acc[i][j]);
            }
        }
    }
    (void)panel_stride;  // nr = one panel
    for (int i = 0; i < rows; ++i)
        for (int j = 0; j < nv; ++j) c[i * ldc + j] = bias ? acc[i][j] + bias[j] : acc[i][j];
}

}  // namespace

extern const FormatKernels kScalarF32 = {MR, NR, KC, NC, 128, &pack_a, &ukernel};
extern const FormatKernels kScalarBf16 = {MR_BF16, kPanel, KC, NC, 128, &prep_bf16, &ukernel_bf16};
extern const FormatKernels kScalarQ8 = {MR_Q, kPanel, KC, NC, 40, &prep_q<128>, &ukernel_q<true>};
extern const FormatKernels kScalarQ4 = {MR_Q, kPanel, KC, NC, 40, &prep_q<8>, &ukernel_q<false>};
extern const F32Helpers kScalarF32Helpers = {&dequant, &transpose_panel};
extern const IsaKernels kKernelsScalar = {
    "scalar", {&kScalarF32, &kScalarBf16, &kScalarQ8, &kScalarQ4}, &kScalarF32Helpers};

}  // namespace kern
}  // namespace tp
