#include "runtime/ops.h"

#include <algorithm>
#include <cmath>

#include <cstring>

#include "base/error.h"
#include "kernels/vecops.h"

namespace tp {

int64_t Tensor::numel() const {
    int64_t n = 1;
    for (int64_t d : shape) n *= d;
    return n;
}

const float* Tensor::f32() const {
    if (!data) fail("tensor '", name, "' is absent");
    if (type != GGMLType::F32) fail("tensor '", name, "' must be f32, file has ", ggml_type_name(type));
    return static_cast<const float*>(data);
}

WeightRef Tensor::matrix() const {
    if (!data) fail("tensor '", name, "' is absent");
    if (shape.size() < 2) fail("tensor '", name, "' is not a matrix");
    WeightRef w;
    w.type = type;
    w.data = data;
    w.rows = shape[0];
    w.cols = numel() / shape[0];
    w.packed = packed.get();
    w.residual_activations = residual_activations;
    return w;
}

void Tensor::row_f32(int64_t r, float* dst) const {
    if (!data) fail("tensor '", name, "' is absent");
    if (shape.size() != 2 || r < 0 || r >= shape[0]) fail("tensor '", name, "': row ", r, " out of range");
    const int64_t cols = shape[1];
    const size_t row_bytes = ggml_row_size(type, cols);
    const uint8_t* src = static_cast<const uint8_t*>(data) + static_cast<size_t>(r) * row_bytes;
    if (type == GGMLType::F32)
        std::memcpy(dst, src, sizeof(float) * cols);
    else
        dequantize_row_ref(type, src, dst, cols);
}

void linear(const float* x, int64_t M, const Tensor& W, const Tensor* bias, float* y, ThreadPool* pool) {
    WeightRef w = W.matrix();
    const float* b = (bias && bias->present()) ? bias->f32() : nullptr;
    matmul(x, M, w.cols, w, b, y, w.rows, pool);
}

void layer_norm_to(const float* x, float* y, int64_t rows, int64_t dim, const float* w, const float* b, double eps) {
    layer_norm_rows(x, y, rows, dim, w, b, eps);
}

void layer_norm(float* x, int64_t rows, int64_t dim, const float* w, const float* b, double eps) {
    layer_norm_to(x, x, rows, dim, w, b, eps);
}

void rms_norm_to(const float* x, float* y, int64_t rows, int64_t dim, const float* w, double eps) {
    rms_norm_rows(x, y, rows, dim, w, eps);
}

void layer_norm0(float* x, int64_t dim, double eps) { layer_norm_to(x, x, 1, dim, nullptr, nullptr, eps); }

void gelu_erf(float* x, int64_t n) { gelu_erf_inplace(x, n); }

void silu(float* x, int64_t n) {
    for (int64_t i = 0; i < n; ++i) x[i] = x[i] / (1.0f + std::exp(-x[i]));
}

void softmax_row(float* x, int64_t n) { softmax_inplace(x, n); }

size_t size_workspaces(std::vector<float>& ws, int workers, size_t floats, size_t matmul_bytes) {
    const size_t stride = (floats + 15) / 16 * 16 + (matmul_bytes + 63) / 64 * 16;
    ws.resize(stride * workers + 16);
    return stride;
}
float* workspace(std::vector<float>& ws, size_t stride, int worker) {
    const uintptr_t base = (reinterpret_cast<uintptr_t>(ws.data()) + 63) & ~uintptr_t(63);
    return reinterpret_cast<float*>(base) + stride * worker;
}
void* workspace_matmul_scratch(float* worker_floats, size_t floats) { return worker_floats + (floats + 15) / 16 * 16; }

void add_inplace(float* y, const float* x, int64_t n) {
    for (int64_t i = 0; i < n; ++i) y[i] += x[i];
}

}  // namespace tp
