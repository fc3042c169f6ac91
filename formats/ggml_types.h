// ggml tensor types as GGUF v3 stores them: the type ids, block sizes and block layouts are ggml's published ones,
// so our files open in any GGUF reader. Reference (plain scalar) quantize / dequantize routines live in quant.cpp;
// the fast kernels in kernels/ are tested against them.
#pragma once
#include <cstddef>
#include <cstdint>
#include <string>

namespace tp {

enum class GGMLType : uint32_t {
    F32 = 0,
    F16 = 1,
    Q4_0 = 2,
    Q8_0 = 8,
    Q4_K = 12,  // reserved: block layout known, quantizer not implemented yet
    Q6_K = 14,  // reserved: block layout known, quantizer not implemented yet
    BF16 = 30,
};

constexpr int QK4_0 = 32;
constexpr int QK8_0 = 32;
constexpr int QK_K = 256;

// ggml's block_q8_0: fp16 scale d, then 32 int8; x = d * q.
struct BlockQ8_0 {
    uint16_t d;
    int8_t qs[QK8_0];
};
static_assert(sizeof(BlockQ8_0) == 34, "block_q8_0 must be 34 bytes");

// ggml's block_q4_0: fp16 scale d, then 16 bytes; byte j holds element j in its low nibble and element j+16 in its
// high nibble; x = d * (q - 8).
struct BlockQ4_0 {
    uint16_t d;
    uint8_t qs[QK4_0 / 2];
};
static_assert(sizeof(BlockQ4_0) == 18, "block_q4_0 must be 18 bytes");

struct GGMLTypeInfo {
    const char* name;   // "f32", "q8_0", ...
    int block_size;     // elements per block (1 for plain types)
    size_t type_size;   // bytes per block
    bool implemented;   // we can quantize / dequantize it
};

// Returns nullptr for a type id we do not know.
const GGMLTypeInfo* ggml_type_info(uint32_t type_id);
const char* ggml_type_name(GGMLType t);
// Parses "f32", "f16", "bf16", "q8_0", "q4_0" (case-insensitive); throws tp::Error naming the text otherwise.
GGMLType ggml_type_from_name(const std::string& name);

// Bytes of a row of n elements; throws when n is not a multiple of the block size.
size_t ggml_row_size(GGMLType t, int64_t n);

// Scalar half / bfloat16 conversions (round to nearest even, as ggml and torch do).
float fp16_to_fp32(uint16_t h);
uint16_t fp32_to_fp16(float f);
float bf16_to_fp32(uint16_t h);
uint16_t fp32_to_bf16(float f);

// Reference quantizers over a whole row of n elements (n a multiple of the block size for block types).
// dst must hold ggml_row_size(t, n) bytes.
void quantize_row_ref(GGMLType t, const float* src, void* dst, int64_t n);
void dequantize_row_ref(GGMLType t, const void* src, float* dst, int64_t n);

}  // namespace tp
