// Internal interface between the matmul dispatcher (kernels/matmul.cpp, baseline ISA) and the per-ISA kernel files
// (kernels/matmul_avx2.cpp, kernels/matmul_avx512.cpp, compiled with their own -m flags).
//
// This header must stay free of inline functions and templates: the ISA files include it, and an inline function
// compiled there with AVX-512 enabled could be the copy the linker keeps for the whole program. For the same reason
// the ISA files use no standard-library templates; all scratch memory is allocated by the dispatcher.
#pragma once
#include <cstddef>
#include <cstdint>

#include "formats/ggml_types.h"

namespace tp {
namespace kern {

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

// Every element's arithmetic is a fixed function of its x row and W row (a fixed K-loop order inside a fixed code
// path per ISA), so the tile split chosen by the dispatcher never changes results.
struct IsaKernels {
    const char* name;
    // GEMM blocking: micro-tile MR x NR, K block KC, N block NC (multiple of NR, B panel = KC x NC floats).
    int mr, nr, kc, nc;
    // Large-M path over output rows [m0, m1) and columns [n0, n1); n0 is a multiple of nr (n1 too unless == N).
    // scratch: at least gemm_scratch_floats(kernels) floats, 64-byte aligned.
    void (*gemm)(const MatmulProblem& p, int64_t m0, int64_t m1, int64_t n0, int64_t n1, float* scratch);
    // Small-M path (GEMV style, weights dequantised on the fly and read once): all M rows, columns [n0, n1).
    // scratch: at least gemv_scratch_floats(K) floats, 64-byte aligned.
    void (*gemv)(const MatmulProblem& p, int64_t n0, int64_t n1, float* scratch);
};

// Scratch sizes (in floats) shared by all ISAs (generous upper bounds over every kernel table).
size_t gemm_scratch_floats(const IsaKernels& k);
size_t gemv_scratch_floats(int64_t K);
constexpr int kGemvMaxRows = 8;  // weight rows dequantised together by a gemv kernel

// Defined in the ISA files as constant-initialised data (no code runs to create them), so naming them is safe on
// any CPU; their functions are called only when the dispatcher selected that ISA.
extern const IsaKernels kKernelsGeneric;
extern const IsaKernels kKernelsAvx2;
extern const IsaKernels kKernelsAvx512;

}  // namespace kern
}  // namespace tp
