// openpi's msgpack-numpy encoding of numpy arrays, read and written with msgpack-cxx (docs/serve.md section 2).
// An array is a msgpack map {"__ndarray__": true, "data": <bin>, "dtype": "<f4", "shape": [d0, ...]} (openpi packs
// these four keys as bin, Python bytes; str keys are accepted too); a numpy scalar is {"__npgeneric__": true,
// "data": <value>, "dtype": ...}. Everything read is checked before use: the marker, the dtype string (one of
// kDtypes, little-endian or byte-order free), the shape (non-negative, at most 8 dims), the byte count against
// shape x item size. Every failure throws RequestError naming the request key.
#pragma once
#include <cstddef>
#include <cstdint>
#include <stdexcept>
#include <string>
#include <vector>

#include <msgpack.hpp>

namespace tp_serve {

// A bad request: the message is what the client receives (as a text message).
struct RequestError : std::runtime_error {
    using std::runtime_error::runtime_error;
};

enum class Dtype { U8, I32, I64, F32, F64 };
const char* dtype_string(Dtype d);  // numpy's dtype.str: "|u1", "<i4", "<i8", "<f4", "<f8"
size_t dtype_size(Dtype d);

// A view of an ndarray inside a decoded message: data points into the message (or the msgpack zone), valid while
// they live.
struct NdArrayView {
    Dtype dtype;
    std::vector<int64_t> shape;
    const char* data;
    size_t bytes;
    int64_t count() const;  // product of the shape (1 for a 0-d array)
};

// Text of a msgpack str or bin object, or false when it is neither (map keys come as either).
bool object_text(const msgpack::object& o, std::string& out);
// The value under key in a msgpack map (str or bin key), or nullptr.
const msgpack::object* map_find(const msgpack::object& map, const std::string& key);

// True when o is a map carrying the "__ndarray__" marker.
bool is_ndarray(const msgpack::object& o);
// Decodes and checks an ndarray map; key names the request field in errors.
NdArrayView decode_ndarray(const msgpack::object& o, const std::string& key);
// The value of a numpy scalar map ({"__npgeneric__": true, "data": v}), or o itself when it is not one.
const msgpack::object& unwrap_npgeneric(const msgpack::object& o);

// A shape as numpy prints it: "(2, 3)", "(15,)", "()".
std::string shape_text(const std::vector<int64_t>& shape);

// Typed checks on a decoded array: each throws RequestError naming key and what was expected.
void expect_dtype(const NdArrayView& a, const std::string& key, std::initializer_list<Dtype> allowed);
// Values as double (f32 or f64 arrays); rejects NaN / Inf naming the flat index.
std::vector<double> finite_doubles(const NdArrayView& a, const std::string& key);
// Values of an f32 array; rejects NaN / Inf naming the flat index.
std::vector<float> finite_floats(const NdArrayView& a, const std::string& key);

// Writers: an ndarray map exactly as openpi's msgpack_numpy.pack_array writes it (bin keys).
void pack_ndarray(msgpack::packer<msgpack::sbuffer>& pk, Dtype dtype, const std::vector<int64_t>& shape,
                  const void* data, size_t bytes);
void pack_str(msgpack::packer<msgpack::sbuffer>& pk, const std::string& s);

// Limits for msgpack::unpack: no container may claim more entries than a request can hold, so a short message
// cannot make the parser allocate much (array 64, map 256, depth 8; str and bin up to max_bytes).
msgpack::unpack_limit request_unpack_limit(size_t max_bytes);

}  // namespace tp_serve
