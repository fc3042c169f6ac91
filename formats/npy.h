// NumPy .npy files (format versions 1.0, 2.0 and 3.0): little-endian '<f4', '<f8', '<i8', '<i4' and '|u1', C order.
// Used for reference activations written by the Python tests and for dumps of intermediate tensors.
#pragma once
#include <cstdint>
#include <string>
#include <vector>

namespace tp {

struct NpyArray {
    std::string descr;            // '<f4', '<f8', '<i8', '<i4', '|u1'
    std::vector<int64_t> shape;   // () for a scalar
    std::vector<uint8_t> bytes;   // numel * itemsize, C order, little-endian

    int64_t numel() const;
};

// Element size of a supported descr; 0 for anything else.
size_t npy_itemsize(const std::string& descr);

// Reads and validates a .npy file (magic, version, header dict, descr, fortran_order False, shape, data size).
// Throws tp::Error naming the file.
NpyArray read_npy(const std::string& path);

// Writes a .npy file (version 1.0, or 2.0 when the header needs it) through tp::AtomicFile. `data` holds
// numel(shape) * itemsize(descr) bytes.
void write_npy(const std::string& path, const std::string& descr, const std::vector<int64_t>& shape, const void* data);

// Reads '<f4' or '<f8' as float32 (f8 rounded); other dtypes are an error. `shape` (optional) receives the shape.
std::vector<float> read_npy_f32(const std::string& path, std::vector<int64_t>* shape = nullptr);

void write_npy_f32(const std::string& path, const std::vector<int64_t>& shape, const float* data);
void write_npy_f64(const std::string& path, const std::vector<int64_t>& shape, const double* data);
void write_npy_i64(const std::string& path, const std::vector<int64_t>& shape, const int64_t* data);

}  // namespace tp
