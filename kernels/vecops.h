// Row-wise vector operations the stages run between matrix products, vectorised per ISA (kernels/vecops_<isa>.cpp,
// chosen with active_isa() like matmul). Isa::Scalar runs the plain references (*_ref), which are the runtime's
// original code; the SIMD versions agree with them within the stated tolerances (tests/kernels_test.cpp) and are
// bitwise deterministic for a given ISA.
#pragma once
#include <cstdint>

namespace tp {

// In place over n > 0 values: e_i = exp(x_i - max x), y_i = e_i * float(1 / sum_i e_i) with the sum in double.
// SIMD exp: a degree-6 polynomial on the reduced argument, within 2 ulp of std::exp (arguments <= 0, to -87).
void softmax_inplace(float* x, int64_t n);
void softmax_ref(float* x, int64_t n);

// In place: x = 0.5 x (1 + erf(x / sqrt 2)), erf from Eigen's float rational approximation (|error| <= 4.2e-7 for
// every float, measured); the reference evaluates it one value at a time, multiply then add.
// SIMD: the same polynomials with fused multiply-adds, within 5e-7 |x| of the reference (tests/kernels_test.cpp).
void gelu_erf_inplace(float* x, int64_t n);
void gelu_erf_ref(float* x, int64_t n);

// y = (x - mean) / sqrt(var + eps) * w + b per row of dim values (w, b may be null), mean and biased variance in
// double, the affine step in double; y may equal x. SIMD: the same per-element double arithmetic, sums in lane order.
void layer_norm_rows(const float* x, float* y, int64_t rows, int64_t dim, const float* w, const float* b, double eps);
void layer_norm_rows_ref(const float* x, float* y, int64_t rows, int64_t dim, const float* w, const float* b,
                         double eps);

// y = x / sqrt(mean(x^2) + eps) * w per row of dim values (w may be null = 1), y may equal x: the sum of squares
// in double, the scaling in double (x * inv * w), then rounded to f32. SIMD: the same per-element double
// arithmetic, the sum in lane order (tests/kernels_test.cpp bounds the difference to the reference).
void rms_norm_rows(const float* x, float* y, int64_t rows, int64_t dim, const float* w, double eps);
void rms_norm_rows_ref(const float* x, float* y, int64_t rows, int64_t dim, const float* w, double eps);

// SwiGLU's elementwise step, in place over n values: g = silu(g) * u = (g / (1 + exp(-g))) * u, rounded after the
// division and after the product. SIMD: the exp of softmax_inplace (within 2 ulp of std::exp).
void silu_mul_inplace(float* g, const float* u, int64_t n);
void silu_mul_ref(float* g, const float* u, int64_t n);

// Depthwise 3x3 convolution with zero padding over an H x W x C (channels last) image: w is [C, 3, 3] (PyTorch's
// [C, 1, 3, 3]), y = b + sum over the in-range taps in (ky, kx) order. SIMD: fused multiply-adds, same tap order.
void dwconv3x3(const float* x, int H, int W, int C, const float* w, const float* b, float* y);
void dwconv3x3_ref(const float* x, int H, int W, int C, const float* w, const float* b, float* y);

}  // namespace tp
