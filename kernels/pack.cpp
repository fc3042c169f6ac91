// Weight panel layouts (sizes, offsets, portable packing of BF16 / Q8_0 / Q4_0 rows into panels) and the reference
// activation rounding / quantisation of the BF16 and int8 compute formats. Baseline ISA; see
// kernels/matmul_internal.h for the layouts.
#include <cmath>
#include <cstdlib>
#include <cstring>

#if defined(__linux__)
#include <sys/mman.h>
#endif

#include "base/error.h"
#include "kernels/kernels.h"
#include "kernels/matmul_internal.h"

namespace tp {

ComputeFormat compute_format(GGMLType t) {
    switch (t) {
        case GGMLType::F32:
        case GGMLType::F16: return ComputeFormat::F32;
        case GGMLType::BF16: return ComputeFormat::BF16;
        case GGMLType::Q8_0: return ComputeFormat::Q8;
        case GGMLType::Q4_0: return ComputeFormat::Q4;
        default: fail("matmul: weight type ", ggml_type_name(t), " (id ", uint32_t(t), ") is not supported");
    }
}

void act_block_residual(const float* x, float* r) {
    int8_t q[32];
    float d;
    quantize_act_block(x, q, &d);
    for (int i = 0; i < 32; ++i) r[i] = x[i] - d * float(q[i]);
}

uint16_t round_bf16(float x) {
    uint32_t u;
    std::memcpy(&u, &x, 4);
    if ((u & 0x7F800000u) == 0) return uint16_t((u >> 16) & 0x8000u);                // zero, subnormal: +-0
    if ((u & 0x7FFFFFFFu) > 0x7F800000u) return uint16_t((u >> 16) | 0x0040u);      // NaN: quiet NaN
    u += 0x7FFFu + ((u >> 16) & 1u);                                                // nearest, ties to even
    return uint16_t(u >> 16);
}

int quantize_act_block(const float* x, int8_t* q, float* d) {
    float amax = 0.0f;
    bool finite = true;
    for (int i = 0; i < 32; ++i) {
        const float a = std::fabs(x[i]);
        if (!(a <= 3.40282347e38f)) finite = false;
        amax = a > amax ? a : amax;
    }
    if (!finite) {
        std::memset(q, 0, 32);
        *d = NAN;
        return 0;
    }
    float dd = amax / 127.0f;
    // Below the smallest normal the reciprocal could overflow: such a block (|x| < 1.5e-36) counts as zero.
    if (!(dd >= 1.17549435e-38f)) dd = 0.0f;
    const float id = dd != 0.0f ? 1.0f / dd : 0.0f;
    int sum = 0;
    for (int i = 0; i < 32; ++i) {
        const int v = int(std::nearbyint(x[i] * id));  // |x * id| <= 127.00002: no clamping needed
        q[i] = int8_t(v);
        sum += v;
    }
    *d = dd;
    return sum;
}

namespace kern {

size_t panel_bytes(int fmt, int64_t kc) {
    switch (ComputeFormat(fmt)) {
        case ComputeFormat::F32: return size_t(kc) * 64;
        case ComputeFormat::BF16: return size_t((kc + 1) / 2) * 64;
        case ComputeFormat::Q8:
        case ComputeFormat::Q4: {
            const int64_t blocks = kc / 32;
            const size_t data = ComputeFormat(fmt) == ComputeFormat::Q8 ? kQ8BlockData : kQ4BlockData;
            return size_t(blocks / 2) * (kQRecordHeader + 2 * data) + size_t(blocks % 2) * (kQRecordHeader + data);
        }
    }
    return 0;
}

size_t panel_offset(int fmt, int64_t k0) { return panel_bytes(fmt, k0); }

namespace {

// bf16 with subnormals flushed to +-0 (VDPBF16PS treats them as zero; flushing here makes every ISA agree).
inline uint16_t flush_bf16(uint16_t h) { return (h & 0x7F80u) == 0 ? uint16_t(h & 0x8000u) : h; }

// Both bf16 halves of a pair with subnormals flushed.
inline uint32_t flush_pair(uint32_t v) {
    return uint32_t(flush_bf16(uint16_t(v & 0xFFFFu))) | (uint32_t(flush_bf16(uint16_t(v >> 16))) << 16);
}

void pack_bf16(const uint8_t* w, size_t w_stride, int64_t N, int64_t n0, int64_t panels, int64_t k0, int64_t kc,
               uint8_t* dst) {
    const int64_t pairs = (kc + 1) / 2, full = kc / 2;  // a pair (k, k + 1) is 4 adjacent bytes of the row
    const size_t pb = panel_bytes(int(ComputeFormat::BF16), kc);
    for (int64_t pi = 0; pi < panels; ++pi) {
        uint32_t* out = reinterpret_cast<uint32_t*>(dst + size_t(pi) * pb);
        const uint8_t* rows[kPanel];
        for (int j = 0; j < kPanel; ++j) {
            const int64_t n = n0 + pi * kPanel + j;
            rows[j] = n < N ? w + size_t(n) * w_stride + 2 * size_t(k0) : nullptr;
        }
        for (int64_t p = 0; p < full; ++p)
            for (int j = 0; j < kPanel; ++j) {
                uint32_t v = 0;
                if (rows[j]) std::memcpy(&v, rows[j] + 4 * p, 4);
                out[p * kPanel + j] = flush_pair(v);
            }
        if (pairs > full)  // odd kc: the last pair's high half is zero
            for (int j = 0; j < kPanel; ++j) {
                uint16_t lo = 0;
                if (rows[j]) std::memcpy(&lo, rows[j] + 4 * full, 2);
                out[full * kPanel + j] = flush_bf16(lo);
            }
    }
}

void pack_q(GGMLType t, const uint8_t* w, size_t w_stride, int64_t N, int64_t n0, int64_t panels, int64_t k0,
            int64_t kc, uint8_t* dst) {
    const bool q8 = t == GGMLType::Q8_0;
    const int fmt = int(q8 ? ComputeFormat::Q8 : ComputeFormat::Q4);
    const size_t pb = panel_bytes(fmt, kc), data = q8 ? kQ8BlockData : kQ4BlockData;
    const size_t rec = kQRecordHeader + 2 * data, blk_bytes = q8 ? sizeof(BlockQ8_0) : sizeof(BlockQ4_0);
    const int64_t blocks = kc / 32, b0 = k0 / 32;
    for (int64_t pi = 0; pi < panels; ++pi) {
        uint8_t* panel = dst + size_t(pi) * pb;
        for (int64_t b = 0; b < blocks; ++b) {
            uint8_t* r = panel + size_t(b / 2) * rec;
            uint16_t* scales = reinterpret_cast<uint16_t*>(r) + (b % 2) * kPanel;
            uint8_t* out = r + kQRecordHeader + size_t(b % 2) * data;
            for (int j = 0; j < kPanel; ++j) {
                const int64_t n = n0 + pi * kPanel + j;
                if (n >= N) {  // zero column: scale 0, q = 0
                    scales[j] = 0;
                    for (int g = 0; g < (q8 ? 8 : 4); ++g)
                        for (int kk = 0; kk < 4; ++kk) out[g * 64 + j * 4 + kk] = q8 ? 0x80 : 0x88;
                    continue;
                }
                const uint8_t* src = w + size_t(n) * w_stride + size_t(b0 + b) * blk_bytes;
                std::memcpy(&scales[j], src, 2);
                const uint8_t* qs = src + 2;
                uint32_t g4[8];  // 4-byte groups of the block's quants (Q8: 8 groups; Q4: 4 x 4 nibble bytes)
                std::memcpy(g4, qs, q8 ? 32 : 16);
                if (q8) {
                    for (int g = 0; g < 8; ++g) {
                        const uint32_t v = g4[g] ^ 0x80808080u;  // q + 128 per byte
                        std::memcpy(out + g * 64 + j * 4, &v, 4);
                    }
                } else {
                    // Element e sits in byte e % 16, low nibble for e < 16. Pair jp holds elements 8 jp + kk (low)
                    // and 8 jp + 4 + kk (high): bytes 0..15's low nibbles for jp < 2, their high nibbles after.
                    for (int jp = 0; jp < 4; ++jp) {
                        const uint32_t a = g4[(jp % 2) * 2], b = g4[(jp % 2) * 2 + 1];
                        const uint32_t v = jp < 2 ? (a & 0x0F0F0F0Fu) | ((b & 0x0F0F0F0Fu) << 4)
                                                  : ((a >> 4) & 0x0F0F0F0Fu) | (b & 0xF0F0F0F0u);
                        std::memcpy(out + jp * 64 + j * 4, &v, 4);
                    }
                }
            }
        }
    }
}

}  // namespace

void pack_panels(GGMLType t, const uint8_t* w, size_t w_stride, int64_t N, int64_t n0, int64_t panels, int64_t k0,
                 int64_t kc, uint8_t* dst) {
    switch (t) {
        case GGMLType::BF16: pack_bf16(w, w_stride, N, n0, panels, k0, kc, dst); return;
        case GGMLType::Q8_0:
        case GGMLType::Q4_0: pack_q(t, w, w_stride, N, n0, panels, k0, kc, dst); return;
        default: fail("pack_panels: type ", ggml_type_name(t), " has no portable packer");
    }
}

}  // namespace kern

PackedWeights::~PackedWeights() { std::free(data_); }

namespace kern {

// Panels of 2 MiB or more are 2 MiB aligned and marked for transparent huge pages: first-touch page faults dominate
// packing at model load otherwise (measured in a Firecracker VM: about half the time of packing an f32 matrix).
uint8_t* alloc_panels(size_t bytes) {
    constexpr size_t kHuge = size_t(2) << 20;
    const size_t align = bytes >= kHuge ? kHuge : 64;
    void* p = std::aligned_alloc(align, (bytes + align - 1) / align * align);
    if (!p) return nullptr;
#ifdef MADV_HUGEPAGE
    if (align == kHuge) madvise(p, (bytes + align - 1) / align * align, MADV_HUGEPAGE);  // advice only
#endif
    return static_cast<uint8_t*>(p);
}

}  // namespace kern

const char* PackedWeights::layout_name(GGMLType t) {
    switch (t) {
        case GGMLType::F32: return "panel16 f32";
        case GGMLType::BF16: return "panel16 bf16x2";
        case GGMLType::Q8_0: return "panel16 q8 u8x4";
        case GGMLType::Q4_0: return "panel16 q4 u4x4";
        case GGMLType::F16: return "rows (f16, widened per call)";
        default: return "rows";
    }
}

}  // namespace tp
