// Internal interface between kernels/vecops.cpp (dispatch, references) and kernels/vecops_<isa>.cpp. Like
// kernels/matmul_internal.h: no inline functions or templates here, constant-initialised tables only.
#pragma once
#include <cstdint>

namespace tp {
namespace kern {

struct VecKernels {
    void (*softmax)(float* x, int64_t n);
    void (*gelu)(float* x, int64_t n);
    void (*layer_norm)(const float* x, float* y, int64_t rows, int64_t dim, const float* w, const float* b,
                       double eps);
    void (*dwconv)(const float* x, int H, int W, int C, const float* w, const float* b, float* y);
    void (*rms_norm)(const float* x, float* y, int64_t rows, int64_t dim, const float* w, double eps);
    void (*silu_mul)(float* g, const float* u, int64_t n);
};

extern const VecKernels kVecScalar;
extern const VecKernels kVecAvx2;
extern const VecKernels kVecAvx512;

// The scalar erf of gelu_erf_ref (kernels/vecops.cpp), for the SIMD files' tails.
float erf_approx(float x);

}  // namespace kern
}  // namespace tp
