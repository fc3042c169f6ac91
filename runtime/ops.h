// Row-wise building blocks shared by the stages: norms, activations, softmax, linear layers, embedding rows.
// The heavy lifting goes through kernels/: matmul for products; layer norm, GELU and softmax are the vectorised
// kernels of kernels/vecops.h. Norm statistics are accumulated in double so the f32 path stays close to the
// float64 reference.
#pragma once
#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "formats/ggml_types.h"
#include "kernels/kernels.h"

namespace tp {

// A tensor inside the mapped GGUF file: type, PyTorch-order shape, pointer to its bytes. data == nullptr means the
// tensor is absent (optional tensors, e.g. selector norms that default to 1).
struct Tensor {
    std::string name;
    GGMLType type = GGMLType::F32;
    std::vector<int64_t> shape;
    const void* data = nullptr;
    // The matrix in the kernels' panel layout, made once at model load (null: not pre-packed; matmul packs per
    // call). Shared by the copies of this Tensor.
    std::shared_ptr<const PackedWeights> packed;
    // WeightRef::residual_activations (set at model load: uses_residual_activations in runtime/tensor_table.h).
    bool residual_activations = false;

    bool present() const { return data != nullptr; }
    int64_t numel() const;
    const float* f32() const;      // throws naming the tensor unless type is F32
    WeightRef matrix() const;      // a 2-D (or 4-D conv, flattened to [out, rest]) weight for matmul
    // Row r of a 2-D table as f32 (dequantized when the table is quantized).
    void row_f32(int64_t r, float* dst) const;
};

// y = x W^T + b for M rows (x: M x in, y: M x out). bias may be absent.
void linear(const float* x, int64_t M, const Tensor& W, const Tensor* bias, float* y, ThreadPool* pool);

void layer_norm(float* x, int64_t rows, int64_t dim, const float* w, const float* b, double eps);
void layer_norm_to(const float* x, float* y, int64_t rows, int64_t dim, const float* w, const float* b, double eps);
// y = x / sqrt(mean(x^2) + eps) * w (w may be null = 1): kernels/vecops.h rms_norm_rows.
void rms_norm_to(const float* x, float* y, int64_t rows, int64_t dim, const float* w, double eps);
// FLOWER's stateless_norm: (v - mean) / sqrt(var_biased + eps), no affine.
void layer_norm0(float* x, int64_t dim, double eps);

void gelu_erf(float* x, int64_t n);  // exact GELU: 0.5 x (1 + erf(x / sqrt 2))
void silu(float* x, int64_t n);
void softmax_row(float* x, int64_t n);

void add_inplace(float* y, const float* x, int64_t n);

// Per-worker workspaces of tasks spread over a pool (attention heads, windows): `floats` floats then `matmul_bytes`
// of matmul_serial scratch per worker, each worker's 64-byte aligned. The tasks' products run through
// matmul_serial with this scratch, so no thread grows a thread-local buffer in whichever task it happens to get (a
// steady-state step must not allocate: runtime/policy.h). size_workspaces resizes ws and returns the stride between
// workers in floats; workspace returns worker w's floats (its matmul scratch starts (floats + 15) / 16 * 16 later).
size_t size_workspaces(std::vector<float>& ws, int workers, size_t floats, size_t matmul_bytes);
float* workspace(std::vector<float>& ws, size_t stride, int worker);
void* workspace_matmul_scratch(float* worker_floats, size_t floats);

}  // namespace tp
