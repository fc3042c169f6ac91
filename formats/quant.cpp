// ggml type table, scalar fp16 / bf16 conversions and the reference quantizers. The quantizers reproduce ggml's
// quantize_row_q8_0_ref / quantize_row_q4_0_ref (ggml-quants.c) operation for operation, so a row quantized here
// is bit-identical to what ggml (and llama.cpp's convert / quantize tools) would store.
#include "formats/ggml_types.h"

#include <cctype>
#include <cmath>
#include <cstring>

#include "base/error.h"

namespace tp {

namespace {

const GGMLTypeInfo kF32{"f32", 1, 4, true};
const GGMLTypeInfo kF16{"f16", 1, 2, true};
const GGMLTypeInfo kQ4_0{"q4_0", QK4_0, sizeof(BlockQ4_0), true};
const GGMLTypeInfo kQ8_0{"q8_0", QK8_0, sizeof(BlockQ8_0), true};
// ggml's block_q4_K: fp16 d, fp16 dmin, 12 bytes of 6-bit scales / mins, 128 bytes of nibbles = 144 bytes.
const GGMLTypeInfo kQ4_K{"q4_K", QK_K, 2 + 2 + 12 + QK_K / 2, false};
// ggml's block_q6_K: 128 bytes low 4 bits, 64 bytes high 2 bits, 16 int8 scales, fp16 d = 210 bytes.
const GGMLTypeInfo kQ6_K{"q6_K", QK_K, QK_K / 2 + QK_K / 4 + QK_K / 16 + 2, false};
const GGMLTypeInfo kBF16{"bf16", 1, 2, true};

static_assert(2 + 2 + 12 + QK_K / 2 == 144, "block_q4_K is 144 bytes");
static_assert(QK_K / 2 + QK_K / 4 + QK_K / 16 + 2 == 210, "block_q6_K is 210 bytes");

uint32_t f32_bits(float f) {
    uint32_t u;
    std::memcpy(&u, &f, 4);
    return u;
}
float bits_f32(uint32_t u) {
    float f;
    std::memcpy(&f, &u, 4);
    return f;
}

const GGMLTypeInfo& info_or_fail(GGMLType t, const char* what) {
    const GGMLTypeInfo* info = ggml_type_info(static_cast<uint32_t>(t));
    if (!info) fail(what, ": unknown ggml type id ", static_cast<uint32_t>(t));
    return *info;
}

// ggml converts float -> int8 with a plain C cast, which on x86 (cvttss2si) yields 0 for NaN. Finite inputs always
// land well inside the int8 range here; this keeps the NaN case defined behaviour and identical to ggml on x86.
inline int trunc_to_int(float v) { return (v > -129.0f && v < 128.0f) ? static_cast<int>(v) : 0; }

void quantize_q8_0(const float* x, BlockQ8_0* y, int64_t nb) {
    for (int64_t i = 0; i < nb; i++) {
        float amax = 0.0f;  // absolute max
        for (int j = 0; j < QK8_0; j++) {
            const float v = x[i * QK8_0 + j];
            const float av = std::fabs(v);
            amax = amax > av ? amax : av;  // ggml: MAX(amax, fabsf(v)), same NaN behaviour
        }
        const float d = amax / ((1 << 7) - 1);
        const float id = d ? 1.0f / d : 0.0f;
        y[i].d = fp32_to_fp16(d);
        for (int j = 0; j < QK8_0; ++j) {
            const float x0 = x[i * QK8_0 + j] * id;
            y[i].qs[j] = static_cast<int8_t>(trunc_to_int(std::round(x0)));  // roundf: half away from zero
        }
    }
}

void quantize_q4_0(const float* x, BlockQ4_0* y, int64_t nb) {
    constexpr int qk = QK4_0;
    for (int64_t i = 0; i < nb; i++) {
        float amax = 0.0f;  // absolute max
        float max = 0.0f;   // the value with that magnitude, sign kept (first one wins)
        for (int j = 0; j < qk; j++) {
            const float v = x[i * qk + j];
            if (amax < std::fabs(v)) {
                amax = std::fabs(v);
                max = v;
            }
        }
        const float d = max / -8;
        const float id = d ? 1.0f / d : 0.0f;
        y[i].d = fp32_to_fp16(d);
        for (int j = 0; j < qk / 2; ++j) {
            const float x0 = x[i * qk + 0 + j] * id;
            const float x1 = x[i * qk + qk / 2 + j] * id;
            // ggml: MIN(15, (int8_t)(x0 + 8.5f)) -- truncation toward zero of a value >= 0.5
            int q0 = static_cast<int8_t>(trunc_to_int(x0 + 8.5f));
            int q1 = static_cast<int8_t>(trunc_to_int(x1 + 8.5f));
            const uint8_t xi0 = static_cast<uint8_t>(q0 < 15 ? q0 : 15);
            const uint8_t xi1 = static_cast<uint8_t>(q1 < 15 ? q1 : 15);
            y[i].qs[j] = static_cast<uint8_t>(xi0 | (xi1 << 4));
        }
    }
}

void dequantize_q8_0(const BlockQ8_0* x, float* y, int64_t nb) {
    for (int64_t i = 0; i < nb; i++) {
        const float d = fp16_to_fp32(x[i].d);
        for (int j = 0; j < QK8_0; ++j) y[i * QK8_0 + j] = x[i].qs[j] * d;
    }
}

void dequantize_q4_0(const BlockQ4_0* x, float* y, int64_t nb) {
    constexpr int qk = QK4_0;
    for (int64_t i = 0; i < nb; i++) {
        const float d = fp16_to_fp32(x[i].d);
        for (int j = 0; j < qk / 2; ++j) {
            const int x0 = (x[i].qs[j] & 0x0F) - 8;
            const int x1 = (x[i].qs[j] >> 4) - 8;
            y[i * qk + j + 0] = x0 * d;
            y[i * qk + j + qk / 2] = x1 * d;
        }
    }
}

}  // namespace

const GGMLTypeInfo* ggml_type_info(uint32_t type_id) {
    switch (type_id) {
        case 0: return &kF32;
        case 1: return &kF16;
        case 2: return &kQ4_0;
        case 8: return &kQ8_0;
        case 12: return &kQ4_K;
        case 14: return &kQ6_K;
        case 30: return &kBF16;
        default: return nullptr;
    }
}

const char* ggml_type_name(GGMLType t) {
    const GGMLTypeInfo* info = ggml_type_info(static_cast<uint32_t>(t));
    return info ? info->name : "unknown";
}

GGMLType ggml_type_from_name(const std::string& name) {
    std::string s;
    for (char c : name) s += static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
    if (s == "f32") return GGMLType::F32;
    if (s == "f16") return GGMLType::F16;
    if (s == "bf16") return GGMLType::BF16;
    if (s == "q8_0") return GGMLType::Q8_0;
    if (s == "q4_0") return GGMLType::Q4_0;
    fail("unknown tensor type '", name, "' (expected one of f32, f16, bf16, q8_0, q4_0)");
}

size_t ggml_row_size(GGMLType t, int64_t n) {
    const GGMLTypeInfo& info = info_or_fail(t, "ggml_row_size");
    if (n < 0) fail("ggml_row_size: ", info.name, " row of ", n, " elements (negative)");
    if (n % info.block_size != 0)
        fail("ggml_row_size: ", info.name, " row of ", n, " elements is not a multiple of the block size ",
             info.block_size);
    const uint64_t blocks = static_cast<uint64_t>(n) / static_cast<uint64_t>(info.block_size);
    if (blocks > SIZE_MAX / info.type_size) fail("ggml_row_size: ", info.name, " row of ", n, " elements overflows");
    return static_cast<size_t>(blocks) * info.type_size;
}

float fp16_to_fp32(uint16_t h) {
    const uint32_t sign = static_cast<uint32_t>(h & 0x8000u) << 16;
    const uint32_t exp = (h >> 10) & 0x1Fu;
    const uint32_t man = h & 0x3FFu;
    if (exp == 0x1F) return bits_f32(sign | 0x7F800000u | (man << 13));  // inf / NaN (payload kept)
    if (exp == 0) {
        if (man == 0) return bits_f32(sign);  // +-0
        const float v = static_cast<float>(man) * (1.0f / 16777216.0f);  // subnormal: man * 2^-24, exact
        return sign ? -v : v;
    }
    return bits_f32(sign | ((exp + 112u) << 23) | (man << 13));
}

uint16_t fp32_to_fp16(float f) {
    const uint32_t x = f32_bits(f);
    const uint16_t sign = static_cast<uint16_t>((x >> 16) & 0x8000u);
    const uint32_t ax = x & 0x7FFFFFFFu;
    if (ax > 0x7F800000u) {  // NaN: keep it a (quiet) NaN, keep the sign and the top payload bits
        return static_cast<uint16_t>(sign | 0x7C00u | 0x0200u | ((ax >> 13) & 0x3FFu));
    }
    if (ax >= 0x477FF000u) return static_cast<uint16_t>(sign | 0x7C00u);  // >= 65520 rounds to inf (and inf)
    if (ax < 0x38800000u) {                                              // below 2^-14: half subnormal or zero
        if (ax <= 0x33000000u) return sign;                              // <= 2^-25 rounds (ties to even) to 0
        const uint32_t e = ax >> 23;                                     // 102 .. 112
        const uint32_t m = (ax & 0x7FFFFFu) | 0x800000u;
        const uint32_t shift = 126u - e;  // value / 2^-24 = m >> shift
        uint32_t q = m >> shift;
        const uint32_t rem = m & ((1u << shift) - 1u), half = 1u << (shift - 1u);
        if (rem > half || (rem == half && (q & 1u))) q++;  // may carry into the smallest normal: still correct
        return static_cast<uint16_t>(sign | q);
    }
    const uint32_t r = ax - 0x38000000u;  // rebias the exponent from 127 to 15
    uint32_t q = r >> 13;
    const uint32_t rem = r & 0x1FFFu;
    if (rem > 0x1000u || (rem == 0x1000u && (q & 1u))) q++;  // carry into the exponent is correct rounding
    return static_cast<uint16_t>(sign | q);
}

float bf16_to_fp32(uint16_t h) { return bits_f32(static_cast<uint32_t>(h) << 16); }

uint16_t fp32_to_bf16(float f) {
    const uint32_t u = f32_bits(f);
    if ((u & 0x7FFFFFFFu) > 0x7F800000u) return static_cast<uint16_t>((u >> 16) | 64u);  // NaN: force quiet
    return static_cast<uint16_t>((u + (0x7FFFu + ((u >> 16) & 1u))) >> 16);           // round to nearest even
}

void quantize_row_ref(GGMLType t, const float* src, void* dst, int64_t n) {
    const GGMLTypeInfo& info = info_or_fail(t, "quantize_row_ref");
    ggml_row_size(t, n);  // validates n
    switch (t) {
        case GGMLType::F32: std::memcpy(dst, src, static_cast<size_t>(n) * sizeof(float)); return;
        case GGMLType::F16: {
            uint16_t* d = static_cast<uint16_t*>(dst);
            for (int64_t i = 0; i < n; i++) d[i] = fp32_to_fp16(src[i]);
            return;
        }
        case GGMLType::BF16: {
            uint16_t* d = static_cast<uint16_t*>(dst);
            for (int64_t i = 0; i < n; i++) d[i] = fp32_to_bf16(src[i]);
            return;
        }
        case GGMLType::Q8_0: quantize_q8_0(src, static_cast<BlockQ8_0*>(dst), n / QK8_0); return;
        case GGMLType::Q4_0: quantize_q4_0(src, static_cast<BlockQ4_0*>(dst), n / QK4_0); return;
        default: break;
    }
    fail("quantize_row_ref: quantizing to ", info.name, " is not implemented");
}

void dequantize_row_ref(GGMLType t, const void* src, float* dst, int64_t n) {
    const GGMLTypeInfo& info = info_or_fail(t, "dequantize_row_ref");
    ggml_row_size(t, n);
    switch (t) {
        case GGMLType::F32: std::memcpy(dst, src, static_cast<size_t>(n) * sizeof(float)); return;
        case GGMLType::F16: {
            const uint16_t* s = static_cast<const uint16_t*>(src);
            for (int64_t i = 0; i < n; i++) dst[i] = fp16_to_fp32(s[i]);
            return;
        }
        case GGMLType::BF16: {
            const uint16_t* s = static_cast<const uint16_t*>(src);
            for (int64_t i = 0; i < n; i++) dst[i] = bf16_to_fp32(s[i]);
            return;
        }
        case GGMLType::Q8_0: dequantize_q8_0(static_cast<const BlockQ8_0*>(src), dst, n / QK8_0); return;
        case GGMLType::Q4_0: dequantize_q4_0(static_cast<const BlockQ4_0*>(src), dst, n / QK4_0); return;
        default: break;
    }
    fail("dequantize_row_ref: dequantizing ", info.name, " is not implemented");
}

}  // namespace tp
