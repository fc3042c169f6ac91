#include "runtime/image.h"

#include <algorithm>
#include <cmath>

#include "base/error.h"

namespace tp {

namespace {

// Tap positions and normalised weights of PyTorch's antialiased bilinear filter for one axis.
struct AxisTaps {
    std::vector<int> start, count;
    std::vector<float> weights;  // count[i] weights at offset i * max_taps
    int max_taps = 0;
};

AxisTaps compute_taps(int in_size, int out_size) {
    // float arithmetic in PyTorch's order (_compute_indices_weights_aa with scalar_t = float)
    AxisTaps t;
    const float scale = static_cast<float>(in_size) / static_cast<float>(out_size);
    const float support = scale >= 1.0f ? 1.0f * scale : 1.0f;  // bilinear: interp_size / 2 = 1
    const float invscale = scale >= 1.0f ? 1.0f / scale : 1.0f;
    t.max_taps = static_cast<int>(std::ceil(support)) * 2 + 1;
    t.start.resize(out_size);
    t.count.resize(out_size);
    t.weights.assign(static_cast<size_t>(out_size) * t.max_taps, 0.0f);
    for (int i = 0; i < out_size; ++i) {
        const float center = scale * (static_cast<float>(i) + 0.5f);
        const int xmin = std::max(static_cast<int>(center - support + 0.5f), 0);
        const int xsize = std::min(static_cast<int>(center + support + 0.5f), in_size) - xmin;
        float* w = &t.weights[static_cast<size_t>(i) * t.max_taps];
        float total = 0.0f;
        const int n = std::min(std::max(xsize, 0), t.max_taps);
        for (int j = 0; j < n; ++j) {
            const float x = (static_cast<float>(j + xmin) - center + 0.5f) * invscale;
            w[j] = std::max(0.0f, 1.0f - std::fabs(x));
            total += w[j];
        }
        if (total != 0.0f)
            for (int j = 0; j < n; ++j) w[j] /= total;
        t.start[i] = xmin;
        t.count[i] = n;
    }
    return t;
}

uint8_t round_to_u8(float v) {
    float r = std::nearbyint(v);  // default rounding mode: half to even, as torch.round
    return static_cast<uint8_t>(std::min(255.0f, std::max(0.0f, r)));
}

}  // namespace

std::vector<float> resize_antialias_f32(const uint8_t* rgb, int width, int height, int out_width, int out_height,
                                        size_t stride) {
    if (stride == 0) stride = static_cast<size_t>(width) * 3;
    std::vector<float> out(static_cast<size_t>(out_width) * out_height * 3);
    const AxisTaps tx = compute_taps(width, out_width), ty = compute_taps(height, out_height);
    // width pass (float), then height pass, then round: the order torch's separable kernel uses
    std::vector<float> tmp(static_cast<size_t>(height) * out_width * 3);
    for (int y = 0; y < height; ++y)
        for (int x = 0; x < out_width; ++x)
            for (int ch = 0; ch < 3; ++ch) {
                float acc = 0.0f;
                const float* w = &tx.weights[static_cast<size_t>(x) * tx.max_taps];
                for (int j = 0; j < tx.count[x]; ++j)
                    acc += w[j] * rgb[static_cast<size_t>(y) * stride + static_cast<size_t>(tx.start[x] + j) * 3 + ch];
                tmp[(static_cast<size_t>(y) * out_width + x) * 3 + ch] = acc;
            }
    for (int y = 0; y < out_height; ++y)
        for (int x = 0; x < out_width; ++x)
            for (int ch = 0; ch < 3; ++ch) {
                float acc = 0.0f;
                const float* w = &ty.weights[static_cast<size_t>(y) * ty.max_taps];
                for (int j = 0; j < ty.count[y]; ++j)
                    acc += w[j] * tmp[(static_cast<size_t>(ty.start[y] + j) * out_width + x) * 3 + ch];
                out[(static_cast<size_t>(y) * out_width + x) * 3 + ch] = acc;
            }
    return out;
}

RgbImage resize_antialias(const uint8_t* rgb, int width, int height, int out_width, int out_height, size_t stride) {
    std::vector<float> f = resize_antialias_f32(rgb, width, height, out_width, out_height, stride);
    RgbImage out;
    out.width = out_width;
    out.height = out_height;
    out.rgb.resize(f.size());
    for (size_t i = 0; i < f.size(); ++i) out.rgb[i] = round_to_u8(f[i]);
    return out;
}

void prepare_image(const uint8_t* rgb, int width, int height, int size, const std::string& what,
                   std::vector<float>& chw, size_t stride) {
    if (!rgb || width <= 0 || height <= 0) fail(what, ": empty image");
    const size_t packed = static_cast<size_t>(width) * 3;
    if (stride == 0) stride = packed;
    if (stride < packed)
        fail(what, ": row stride ", stride, " bytes is less than width x channels = ", packed, " bytes");
    if (width != height)
        fail(what, ": image is ", width, "x", height, " px; the model needs a square image (Florence-2 asserts a "
             "square token grid), crop or pad it to square first");
    RgbImage resized;
    const uint8_t* src = rgb;
    if (width != size) {
        resized = resize_antialias(rgb, width, height, size, size, stride);
        src = resized.rgb.data();
        stride = static_cast<size_t>(size) * 3;
    }
    static const float mean[3] = {0.48145466f, 0.4578275f, 0.40821073f};
    static const float stdv[3] = {0.26862954f, 0.26130258f, 0.27577711f};
    chw.resize(static_cast<size_t>(3) * size * size);
    for (int ch = 0; ch < 3; ++ch)
        for (int y = 0; y < size; ++y)
            for (int x = 0; x < size; ++x)
                chw[(static_cast<size_t>(ch) * size + y) * size + x] =
                    (src[static_cast<size_t>(y) * stride + static_cast<size_t>(x) * 3 + ch] / 255.0f - mean[ch]) / stdv[ch];
}

}  // namespace tp
