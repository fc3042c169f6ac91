// Plain scalar reference for tp::matmul: each weight row dequantised with the reference dequantiser, then a naive
// f32 dot product in k order (no FMA, no reassociation), then + bias.
#include <vector>

#include "base/error.h"
#include "kernels/kernels.h"

namespace tp {

void matmul_ref(const float* x, int64_t M, int64_t ldx, const WeightRef& W, const float* bias, float* y,
                int64_t ldy) {
    const int64_t N = W.rows, K = W.cols;
    if (M < 0 || N < 0 || K < 0) fail("matmul_ref: negative shape M=", M, " N=", N, " K=", K);
    if (M == 0 || N == 0) return;
    if (ldx < K || ldy < N) fail("matmul_ref: ldx=", ldx, " < K=", K, " or ldy=", ldy, " < N=", N);
    const size_t stride = ggml_row_size(W.type, K);
    std::vector<float> w(size_t(K > 0 ? K : 1));
    for (int64_t n = 0; n < N; ++n) {
        if (K > 0) dequantize_row_ref(W.type, static_cast<const uint8_t*>(W.data) + size_t(n) * stride, w.data(), K);
        for (int64_t m = 0; m < M; ++m) {
            const float* xr = x + m * ldx;
            float acc = 0.0f;
            for (int64_t k = 0; k < K; ++k) acc += xr[k] * w[size_t(k)];
            y[m * ldy + n] = bias ? acc + bias[n] : acc;
        }
    }
}

}  // namespace tp
