// Internal interface between the one matmul driver (kernels/matmul.cpp, baseline ISA) and the per-ISA kernel files
// (kernels/matmul_<isa>.cpp, compiled with their own -m flags). The driver owns every loop: argument checks, path
// choice, the split over threads, the cache blocking (NC x KC blocks of weight panels, MR-row blocks of activations),
// per-thread scratch. An ISA file provides only what needs its instructions: micro-kernels, packing and
// dequantisation, gathered in one constant table per ISA. A new ISA or weight format is one table entry and its
// functions.
//
// This header must stay free of inline functions and templates: the ISA files include it, and an inline function
// compiled there with AVX-512 enabled could be the copy the linker keeps for the whole program. For the same reason
// the ISA files use no standard-library templates; all scratch memory is allocated by the driver.
#pragma once
#include <cstddef>
#include <cstdint>

#include "formats/ggml_types.h"

namespace tp {
namespace kern {

// Weight panels: kPanel output columns, k-major inside (panel[k * kPanel + j] = W[n0 + j, k]), zero past the last
// column. Every ISA reads the same layout; a micro-kernel covers one or two adjacent panels.
constexpr int kPanel = 16;

// One y = x W^T (+ bias) problem; see tp::matmul.
struct MatmulProblem {
    const float* x;
    int64_t M, ldx;
    GGMLType type;
    const uint8_t* w;   // row n starts at w + n * w_stride
    size_t w_stride;    // bytes per weight row (ggml_row_size(type, K))
    int64_t N, K;
    const float* bias;  // may be null
    float* y;
    int64_t ldy;
};

// f32 arithmetic (weights of any type widened to f32). Every element's result is a fixed function of its x row, its
// W row and K within one path (a fixed k order in a fixed code path per ISA), so the tile and thread split chosen by
// the driver never changes a bit.
struct F32Kernels {
    // GEMM blocking: micro-tile mr rows x nr columns (nr = kPanel or 2 kPanel), K block kc, N block nc (a multiple
    // of nr).
    int mr, nr, kc, nc;
    // Widens elements [k0, k0 + len) of one weight row to f32 (block types: k0, len multiples of 32).
    void (*dequant)(GGMLType t, const uint8_t* row, int64_t k0, int64_t len, float* dst);
    // dst[k * kPanel + j] = rows[j][k] for j < kPanel, k < kc.
    void (*transpose_panel)(const float* const* rows, int kc, float* dst);
    // ap[k * rows + i] = x[i * ldx + k] for i < rows <= mr, k < kc.
    void (*pack_a)(int rows, const float* x, int64_t ldx, int kc, float* ap);
    // c[i, j] (i < rows <= mr, j < nv <= nr) = (accumulate ? c : 0) + sum_k ap[k * rows + i] * B[k, j], one
    // multiply-add per k in k order, then + bias[j] when bias is given. B columns 0..15 are the panel at bp, 16..31
    // (read only when nv > 16) the one at bp + panel_stride floats.
    void (*ukernel)(int rows, int kc, const float* ap, const float* bp, size_t panel_stride, float* c, int64_t ldc,
                    int nv, bool accumulate, const float* bias);
    // Small-M dot products: out[m * gn + n] = dot(x row m, w[n]) over K, for m < gm <= dot_max_rows, gn in
    // {1, 4, 8}, with the ISA's fixed lane split and horizontal reduction.
    void (*dot)(int gm, int gn, const float* x, int64_t ldx, const float* const* w, int64_t K, float* out);
    int dot_max_rows;   // gm limit when gn = 4
    int dot_wide_rows;  // M up to which gn = 8 is used (with gm <= this)
};

struct IsaKernels {
    const char* name;
    F32Kernels f32;
};

// Defined in the ISA files as constant-initialised data (no code runs to create them), so naming them is safe on
// any CPU; their functions are called only when the dispatcher selected that ISA.
extern const IsaKernels kKernelsScalar;
extern const IsaKernels kKernelsAvx2;
extern const IsaKernels kKernelsAvx512;

}  // namespace kern
}  // namespace tp
