// Plain scalar reference for tp::matmul, one branch per compute format (kernels/kernels.h):
//  F32 / F16: each weight row dequantised with the reference dequantiser, then a naive f32 dot product in k order
//    (no FMA, no reassociation), then + bias.
//  BF16: activations rounded with round_bf16, weights with subnormals flushed, then per k pair
//    acc = (acc + x[k+1] w[k+1]) + x[k] w[k] (the pad of an odd K included), then + bias.
//  Q8_0 / Q4_0: activations quantised per 32-block with quantize_act_block, then per block
//    acc = fma(float(sum qx qw), dx * dw, acc), then + bias. With residual_activations: that product (no bias) of x
//    and of its residuals (act_block_residual), summed, then + bias.
#include <cmath>
#include <cstring>
#include <vector>

#include "base/error.h"
#include "kernels/kernels.h"

namespace tp {

namespace {

float bf16_bits(uint16_t h) {
    const uint32_t u = uint32_t(h) << 16;
    float f;
    std::memcpy(&f, &u, 4);
    return f;
}

void ref_f32(const float* x, int64_t M, int64_t ldx, const WeightRef& W, const float* bias, float* y, int64_t ldy) {
    const int64_t N = W.rows, K = W.cols;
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

// GCC 12.2's loop vectorizer turns the in-order pair sum below into a wrong two-lane fold (measured: x = 0.52,
// w = -0.5, K = 1 gave -0.52), so the reference is compiled without it.
__attribute__((optimize("no-tree-vectorize"))) void ref_bf16(const float* x, int64_t M, int64_t ldx,
                                                              const WeightRef& W, const float* bias, float* y,
                                                              int64_t ldy) {
    const int64_t N = W.rows, K = W.cols, K2 = (K + 1) / 2 * 2;
    std::vector<float> xa(size_t(M * K2), 0.0f), wr(size_t(K2), 0.0f);
    for (int64_t m = 0; m < M; ++m)
        for (int64_t k = 0; k < K; ++k) xa[size_t(m * K2 + k)] = bf16_bits(round_bf16(x[m * ldx + k]));
    const uint8_t* w = static_cast<const uint8_t*>(W.data);
    for (int64_t n = 0; n < N; ++n) {
        for (int64_t k = 0; k < K; ++k) {
            uint16_t h;
            std::memcpy(&h, w + (size_t(n) * size_t(K) + size_t(k)) * 2, 2);
            if ((h & 0x7F80u) == 0) h &= 0x8000u;  // subnormal -> +-0
            wr[size_t(k)] = bf16_bits(h);
        }
        for (int64_t m = 0; m < M; ++m) {
            const float* a = &xa[size_t(m * K2)];
            float acc = 0.0f;
            for (int64_t k = 0; k < K2; k += 2) {
                acc = acc + a[k + 1] * wr[size_t(k + 1)];  // products of bf16 values are exact in f32
                acc = acc + a[k] * wr[size_t(k)];
            }
            y[m * ldy + n] = bias ? acc + bias[n] : acc;
        }
    }
}

void ref_q(const float* x, int64_t M, int64_t ldx, const WeightRef& W, const float* bias, float* y, int64_t ldy) {
    const int64_t N = W.rows, K = W.cols, nb = K / 32;
    const bool q8 = W.type == GGMLType::Q8_0;
    std::vector<int8_t> qx(size_t(M * K));
    std::vector<float> dx(size_t(M * nb));
    for (int64_t m = 0; m < M; ++m)
        for (int64_t b = 0; b < nb; ++b)
            quantize_act_block(x + m * ldx + 32 * b, &qx[size_t(m * K + 32 * b)], &dx[size_t(m * nb + b)]);
    const size_t stride = ggml_row_size(W.type, K);
    std::vector<int> qw(static_cast<size_t>(K));
    std::vector<float> dw(static_cast<size_t>(nb));
    for (int64_t n = 0; n < N; ++n) {
        const uint8_t* row = static_cast<const uint8_t*>(W.data) + size_t(n) * stride;
        for (int64_t b = 0; b < nb; ++b) {
            if (q8) {
                const BlockQ8_0* blk = reinterpret_cast<const BlockQ8_0*>(row) + b;
                dw[size_t(b)] = fp16_to_fp32(blk->d);
                for (int i = 0; i < 32; ++i) qw[size_t(32 * b + i)] = blk->qs[i];
            } else {
                const BlockQ4_0* blk = reinterpret_cast<const BlockQ4_0*>(row) + b;
                dw[size_t(b)] = fp16_to_fp32(blk->d);
                for (int i = 0; i < 16; ++i) {
                    qw[size_t(32 * b + i)] = (blk->qs[i] & 0x0F) - 8;
                    qw[size_t(32 * b + 16 + i)] = (blk->qs[i] >> 4) - 8;
                }
            }
        }
        for (int64_t m = 0; m < M; ++m) {
            float acc = 0.0f;
            for (int64_t b = 0; b < nb; ++b) {
                int isum = 0;
                for (int i = 0; i < 32; ++i) isum += int(qx[size_t(m * K + 32 * b + i)]) * qw[size_t(32 * b + i)];
                acc = std::fma(float(isum), dx[size_t(m * nb + b)] * dw[size_t(b)], acc);
            }
            y[m * ldy + n] = bias ? acc + bias[n] : acc;
        }
    }
}

}  // namespace

void matmul_ref(const float* x, int64_t M, int64_t ldx, const WeightRef& W, const float* bias, float* y,
                int64_t ldy) {
    const int64_t N = W.rows, K = W.cols;
    if (M < 0 || N < 0 || K < 0) fail("matmul_ref: negative shape M=", M, " N=", N, " K=", K);
    const ComputeFormat f = compute_format(W.type);
    ggml_row_size(W.type, K);  // throws when K is not a multiple of the block size
    if (M == 0 || N == 0) return;
    if (ldx < K || ldy < N) fail("matmul_ref: ldx=", ldx, " < K=", K, " or ldy=", ldy, " < N=", N);
    switch (f) {
        case ComputeFormat::F32: ref_f32(x, M, ldx, W, bias, y, ldy); return;
        case ComputeFormat::BF16: ref_bf16(x, M, ldx, W, bias, y, ldy); return;
        case ComputeFormat::Q8:
        case ComputeFormat::Q4:
            if (W.residual_activations) {
                std::vector<float> r(size_t(M * K)), y1(size_t(M * N)), y2(size_t(M * N));
                for (int64_t m = 0; m < M; ++m)
                    for (int64_t b = 0; b < K; b += 32) act_block_residual(x + m * ldx + b, &r[size_t(m * K + b)]);
                ref_q(x, M, ldx, W, nullptr, y1.data(), N);
                ref_q(r.data(), M, K, W, nullptr, y2.data(), N);
                for (int64_t m = 0; m < M; ++m)
                    for (int64_t n = 0; n < N; ++n) {
                        const float v = y1[size_t(m * N + n)] + y2[size_t(m * N + n)];
                        y[m * ldy + n] = bias ? v + bias[n] : v;
                    }
                return;
            }
            ref_q(x, M, ldx, W, bias, y, ldy);
            return;
    }
}

}  // namespace tp
