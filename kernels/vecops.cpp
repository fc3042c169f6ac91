// Dispatch and plain references of kernels/vecops.h (baseline ISA).
#include "kernels/vecops.h"

#include <cmath>

#include "kernels/kernels.h"
#include "kernels/vecops_internal.h"

namespace tp {

void softmax_ref(float* x, int64_t n) {
    float mx = x[0];
    for (int64_t i = 1; i < n; ++i) mx = x[i] > mx ? x[i] : mx;
    double sum = 0.0;
    for (int64_t i = 0; i < n; ++i) {
        x[i] = std::exp(x[i] - mx);
        sum += x[i];
    }
    const float inv = static_cast<float>(1.0 / sum);
    for (int64_t i = 0; i < n; ++i) x[i] *= inv;
}

namespace kern {

// Eigen's generic_fast_erf_float (unsupported/Eigen/src/SpecialFunctions), multiply then add at each step.
float erf_approx(float a) {
    const float x = a < -4.0f ? -4.0f : a > 4.0f ? 4.0f : a;
    const float x2 = x * x;
    float p = x2 * -2.72614225801306e-10f + 2.77068142495902e-08f;
    p = x2 * p + -2.10102402082508e-06f;
    p = x2 * p + -5.69250639462346e-05f;
    p = x2 * p + -7.34990630326855e-04f;
    p = x2 * p + -2.95459980854025e-03f;
    p = x2 * p + -1.60960333262415e-02f;
    p = x * p;
    float q = x2 * -1.45660718464996e-05f + -2.13374055278905e-04f;
    q = x2 * q + -1.68282697438203e-03f;
    q = x2 * q + -7.37332916720468e-03f;
    q = x2 * q + -1.42647390514189e-02f;
    return p / q;
}

}  // namespace kern

void gelu_erf_ref(float* x, int64_t n) {
    for (int64_t i = 0; i < n; ++i) x[i] = 0.5f * x[i] * (1.0f + kern::erf_approx(x[i] * 0.70710678118654752f));
}

void layer_norm_rows_ref(const float* x, float* y, int64_t rows, int64_t dim, const float* w, const float* b,
                         double eps) {
    for (int64_t r = 0; r < rows; ++r) {
        const float* xr = x + r * dim;
        float* yr = y + r * dim;
        double mean = 0.0;
        for (int64_t i = 0; i < dim; ++i) mean += xr[i];
        mean /= dim;
        double var = 0.0;
        for (int64_t i = 0; i < dim; ++i) {
            const double d = xr[i] - mean;
            var += d * d;
        }
        var /= dim;
        const double inv = 1.0 / std::sqrt(var + eps);
        for (int64_t i = 0; i < dim; ++i) {
            double v = (xr[i] - mean) * inv;
            if (w) v *= w[i];
            if (b) v += b[i];
            yr[i] = static_cast<float>(v);
        }
    }
}

void rms_norm_rows_ref(const float* x, float* y, int64_t rows, int64_t dim, const float* w, double eps) {
    for (int64_t r = 0; r < rows; ++r) {
        const float* xr = x + r * dim;
        float* yr = y + r * dim;
        double ss = 0.0;
        for (int64_t i = 0; i < dim; ++i) ss += static_cast<double>(xr[i]) * xr[i];
        const double inv = 1.0 / std::sqrt(ss / dim + eps);
        for (int64_t i = 0; i < dim; ++i) yr[i] = static_cast<float>(xr[i] * inv * (w ? w[i] : 1.0f));
    }
}

void silu_mul_ref(float* g, const float* u, int64_t n) {
    for (int64_t i = 0; i < n; ++i) {
        const float s = g[i] / (1.0f + std::exp(-g[i]));
        g[i] = s * u[i];
    }
}

void dwconv3x3_ref(const float* x, int H, int W, int C, const float* w, const float* b, float* y) {
    for (int h = 0; h < H; ++h) {
        for (int wx = 0; wx < W; ++wx) {
            float* out = y + (static_cast<size_t>(h) * W + wx) * C;
            for (int c = 0; c < C; ++c) out[c] = b[c];
            for (int ky = 0; ky < 3; ++ky) {
                const int iy = h + ky - 1;
                if (iy < 0 || iy >= H) continue;
                for (int kx = 0; kx < 3; ++kx) {
                    const int ix = wx + kx - 1;
                    if (ix < 0 || ix >= W) continue;
                    const float* in = x + (static_cast<size_t>(iy) * W + ix) * C;
                    for (int c = 0; c < C; ++c) out[c] += w[c * 9 + ky * 3 + kx] * in[c];
                }
            }
        }
    }
}

namespace {

const kern::VecKernels& vec_kernels() {
    const Isa isa = active_isa();
    if (int(isa) >= int(Isa::AVX512)) return kern::kVecAvx512;
    if (isa == Isa::AVX2) return kern::kVecAvx2;
    return kern::kVecScalar;
}

}  // namespace

namespace kern {
extern const VecKernels kVecScalar = {&softmax_ref,   &gelu_erf_ref,      &layer_norm_rows_ref,
                                     &dwconv3x3_ref, &rms_norm_rows_ref, &silu_mul_ref};
}

void softmax_inplace(float* x, int64_t n) {
    if (n > 0) vec_kernels().softmax(x, n);
}
void gelu_erf_inplace(float* x, int64_t n) {
    if (n > 0) vec_kernels().gelu(x, n);
}
void layer_norm_rows(const float* x, float* y, int64_t rows, int64_t dim, const float* w, const float* b,
                     double eps) {
    if (rows > 0 && dim > 0) vec_kernels().layer_norm(x, y, rows, dim, w, b, eps);
}
void dwconv3x3(const float* x, int H, int W, int C, const float* w, const float* b, float* y) {
    if (H > 0 && W > 0 && C > 0) vec_kernels().dwconv(x, H, W, C, w, b, y);
}
void rms_norm_rows(const float* x, float* y, int64_t rows, int64_t dim, const float* w, double eps) {
    if (rows > 0 && dim > 0) vec_kernels().rms_norm(x, y, rows, dim, w, eps);
}
void silu_mul_inplace(float* g, const float* u, int64_t n) {
    if (n > 0) vec_kernels().silu_mul(g, u, n);
}

}  // namespace tp
