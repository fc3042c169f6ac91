// Shared parts of the checkpoint readers: dtypes, SourceTensor (numel, contiguity, conversion to f32), the
// format dispatch of open_checkpoint and Checkpoint::find.
#include <cstring>

#include "base/error.h"
#include "formats/checkpoint.h"

namespace tp {

const char* dtype_name(DType t) {
    switch (t) {
        case DType::F32: return "F32";
        case DType::F16: return "F16";
        case DType::BF16: return "BF16";
        case DType::F64: return "F64";
        case DType::I64: return "I64";
        case DType::I32: return "I32";
        case DType::I16: return "I16";
        case DType::I8: return "I8";
        case DType::U8: return "U8";
        case DType::BOOL: return "BOOL";
    }
    return "?";
}

size_t dtype_size(DType t) {
    switch (t) {
        case DType::F64:
        case DType::I64: return 8;
        case DType::F32:
        case DType::I32: return 4;
        case DType::F16:
        case DType::BF16:
        case DType::I16: return 2;
        case DType::I8:
        case DType::U8:
        case DType::BOOL: return 1;
    }
    return 0;
}

bool parse_dtype_name(const std::string& s, DType* out) {
    static const struct { const char* name; DType t; } table[] = {
        {"F32", DType::F32}, {"F16", DType::F16}, {"BF16", DType::BF16}, {"F64", DType::F64},
        {"I64", DType::I64}, {"I32", DType::I32}, {"I16", DType::I16},   {"I8", DType::I8},
        {"U8", DType::U8},   {"BOOL", DType::BOOL},
    };
    for (const auto& e : table) {
        if (s == e.name) {
            *out = e.t;
            return true;
        }
    }
    return false;
}

float f16_to_f32(uint16_t h) {
    const uint32_t sign = static_cast<uint32_t>(h & 0x8000u) << 16;
    const uint32_t exp = (h >> 10) & 0x1fu;
    const uint32_t mant = h & 0x3ffu;
    uint32_t bits;
    if (exp == 0) {
        // zero or subnormal: mant * 2^-24 is exact in float
        float v = static_cast<float>(mant) * 5.9604644775390625e-8f;
        std::memcpy(&bits, &v, 4);
        bits |= sign;
    } else if (exp == 31) {
        bits = sign | 0x7f800000u | (mant << 13);
    } else {
        bits = sign | ((exp + 112u) << 23) | (mant << 13);
    }
    float out;
    std::memcpy(&out, &bits, 4);
    return out;
}

float bf16_to_f32(uint16_t h) {
    uint32_t bits = static_cast<uint32_t>(h) << 16;
    float out;
    std::memcpy(&out, &bits, 4);
    return out;
}

int64_t SourceTensor::numel() const {
    int64_t n = 1;
    for (int64_t d : shape) n *= d;
    return n;
}

bool SourceTensor::is_contiguous() const {
    if (strides.empty()) return true;
    if (strides.size() != shape.size()) return false;
    int64_t expected = 1;
    for (size_t k = shape.size(); k-- > 0;) {
        if (shape[k] == 0) return true;
        if (shape[k] != 1 && strides[k] != expected) return false;
        expected *= shape[k];
    }
    return true;
}

namespace {

inline float load_f32(DType t, const uint8_t* p) {
    switch (t) {
        case DType::F32: {
            float v;
            std::memcpy(&v, p, 4);
            return v;
        }
        case DType::F16: {
            uint16_t h;
            std::memcpy(&h, p, 2);
            return f16_to_f32(h);
        }
        case DType::BF16: {
            uint16_t h;
            std::memcpy(&h, p, 2);
            return bf16_to_f32(h);
        }
        case DType::F64: {
            double v;
            std::memcpy(&v, p, 8);
            return static_cast<float>(v);
        }
        default: return 0.0f;
    }
}

void convert_run(DType t, const uint8_t* src, int64_t stride_bytes, int64_t n, float* dst) {
    if (t == DType::F32 && stride_bytes == 4) {
        std::memcpy(dst, src, static_cast<size_t>(n) * 4);
        return;
    }
    for (int64_t i = 0; i < n; ++i) dst[i] = load_f32(t, src + i * stride_bytes);
}

}  // namespace

void SourceTensor::to_f32(float* dst) const {
    if (dtype != DType::F32 && dtype != DType::F16 && dtype != DType::BF16 && dtype != DType::F64)
        fail("tensor ", name, ": cannot convert dtype ", dtype_name(dtype), " to float32");
    const int64_t n = numel();
    if (n == 0) return;
    if (!data) fail("tensor ", name, ": no data");
    const int64_t es = static_cast<int64_t>(dtype_size(dtype));
    if (is_contiguous()) {
        if (static_cast<uint64_t>(n) * static_cast<uint64_t>(es) > storage_bytes)
            fail("tensor ", name, ": ", n, " elements exceed its storage of ", storage_bytes, " bytes");
        convert_run(dtype, data, es, n, dst);
        return;
    }
    // Strided: check the furthest element once, then walk the index space with the last dim as the inner run.
    const size_t nd = shape.size();
    int64_t max_index = 0;
    for (size_t k = 0; k < nd; ++k) max_index += (shape[k] - 1) * strides[k];
    if (static_cast<uint64_t>(max_index + 1) * static_cast<uint64_t>(es) > storage_bytes)
        fail("tensor ", name, ": strided view reaches past its storage of ", storage_bytes, " bytes");
    const int64_t inner = shape[nd - 1];
    const int64_t inner_stride = strides[nd - 1] * es;
    std::vector<int64_t> idx(nd, 0);
    int64_t written = 0;
    while (written < n) {
        int64_t off = 0;
        for (size_t k = 0; k + 1 < nd; ++k) off += idx[k] * strides[k];
        convert_run(dtype, data + off * es, inner_stride, inner, dst + written);
        written += inner;
        for (size_t k = nd - 1; k-- > 0;) {
            if (++idx[k] < shape[k]) break;
            idx[k] = 0;
        }
    }
}

const SourceTensor* Checkpoint::find(const std::string& name) const {
    for (const auto& t : tensors)
        if (t.name == name) return &t;
    return nullptr;
}

std::unique_ptr<Checkpoint> open_checkpoint(const std::string& path) { return open_checkpoint(path, OpenOptions{}); }

std::unique_ptr<Checkpoint> open_checkpoint(const std::string& path, const OpenOptions& options) {
    auto file = std::make_shared<MappedFile>(path);
    const uint8_t* p = file->data();
    if (file->size() >= 4 && std::memcmp(p, "PK\x03\x04", 4) == 0) return open_pytorch(path, options);
    // Legacy torch.save: a pickle starting with PROTO 2 and LONG1 of the 10-byte magic number 0x1950a86a20f9469cfc6c.
    if (file->size() >= 4 && p[0] == 0x80 && p[1] == 0x02 && p[2] == 0x8a && p[3] == 0x0a)
        fail(path, ": looks like a legacy (pre-1.6, non-zip) torch.save file; re-save it with torch >= 1.6");
    return open_safetensors(path);
}

}  // namespace tp
