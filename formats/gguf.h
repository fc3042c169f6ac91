// GGUF v3, exactly as ggml publishes it: magic "GGUF", version 3, tensor count, metadata count, typed key/values
// (13 value types), tensor info table (name, n_dims, dims with ne0 first, type, offset relative to the data blob),
// padding to general.alignment, then the data blob with every tensor aligned.
#pragma once
#include <cstdint>
#include <functional>
#include <memory>
#include <string>
#include <unordered_map>
#include <utility>
#include <vector>

#include "formats/ggml_types.h"
#include "formats/mapped_file.h"

namespace tp {

// Per-tensor CRC-32C checksums (formats/crc32c.h), a thinkproprio convention other GGUF readers ignore: an array of
// uint32 under this key, one per tensor in the file's tensor-info order, each the CRC-32C of that tensor's nbytes
// of data (not the alignment padding). Written by GGUFWriter::set_tensor_checksums (the converter always asks for
// them); checked by GGUFReader::verify_tensor_checksums (`inspect --verify`, opt-in at load). docs/gguf-layout.md.
constexpr const char* kTensorChecksumKey = "thinkproprio.tensor_crc32c";

// A tensor whose bytes no longer have the CRC-32C the file stores for them.
struct TensorChecksumMismatch {
    std::string tensor;
    GGMLType type;
    size_t nbytes;
    uint32_t stored, actual;
};

enum class GGUFType : uint32_t {
    UINT8 = 0, INT8 = 1, UINT16 = 2, INT16 = 3, UINT32 = 4, INT32 = 5, FLOAT32 = 6, BOOL = 7,
    STRING = 8, ARRAY = 9, UINT64 = 10, INT64 = 11, FLOAT64 = 12,
};
const char* gguf_type_name(GGUFType t);

// One metadata value. Integers are held widened (u / i), floats as double, so no precision is lost for any type;
// `type` says what is written to / was read from the file.
struct GGUFValue {
    GGUFType type = GGUFType::UINT32;
    uint64_t u = 0;      // UINT8/16/32/64, BOOL
    int64_t i = 0;       // INT8/16/32/64
    double f = 0.0;      // FLOAT32/64
    std::string s;       // STRING
    GGUFType array_type = GGUFType::UINT32;  // ARRAY: element type (never ARRAY of ARRAY in our files, but read)
    std::vector<GGUFValue> array;

    static GGUFValue u8(uint8_t v), i8(int8_t v), u16(uint16_t v), i16(int16_t v), u32(uint32_t v), i32(int32_t v),
        u64(uint64_t v), i64(int64_t v), f32(float v), f64(double v), boolean(bool v), str(std::string v);
    static GGUFValue arr(GGUFType elem, std::vector<GGUFValue> items);
    static GGUFValue arr_f32(const std::vector<float>& v);
    static GGUFValue arr_i32(const std::vector<int32_t>& v);
    static GGUFValue arr_str(const std::vector<std::string>& v);

    bool is_integer() const;
    bool is_float() const;
};

struct GGUFTensorInfo {
    std::string name;
    GGMLType type = GGMLType::F32;
    std::vector<int64_t> dims;  // ne0 (innermost, contiguous) first, as GGUF stores them
    uint64_t offset = 0;        // relative to the start of the data blob
    size_t nbytes = 0;
    const uint8_t* data = nullptr;  // into the mapping (reader only)

    int64_t n_elements() const;
    // The PyTorch-style shape (outermost first), e.g. an nn.Linear weight [out, in].
    std::vector<int64_t> torch_shape() const { return std::vector<int64_t>(dims.rbegin(), dims.rend()); }
};

// Opens and fully validates a GGUF file before any tensor is used: magic, version, counts against the file size,
// string lengths, value and tensor types, dims (no overflow), alignment, offsets, and that every tensor lies inside
// the file. Errors are tp::Error naming the file and the offending key or tensor.
class GGUFReader {
public:
    explicit GGUFReader(const std::string& path);

    const std::string& path() const { return file_.path(); }
    uint32_t version() const { return version_; }
    uint64_t alignment() const { return alignment_; }
    uint64_t data_offset() const { return data_offset_; }
    size_t file_size() const { return file_.size(); }

    const std::vector<std::pair<std::string, GGUFValue>>& metadata() const { return kv_; }
    const GGUFValue* find(const std::string& key) const;  // nullptr if absent
    // Typed getters: throw tp::Error naming the file and key when absent or of the wrong type.
    const GGUFValue& get(const std::string& key) const;
    uint64_t get_u64(const std::string& key) const;  // any unsigned / non-negative integer type
    int64_t get_i64(const std::string& key) const;   // any integer type
    double get_f64(const std::string& key) const;    // any float or integer type
    bool get_bool(const std::string& key) const;
    std::string get_string(const std::string& key) const;
    std::vector<float> get_f32_array(const std::string& key) const;
    std::vector<int64_t> get_i64_array(const std::string& key) const;
    std::vector<std::string> get_string_array(const std::string& key) const;

    const std::vector<GGUFTensorInfo>& tensors() const { return tensors_; }
    const GGUFTensorInfo* find_tensor(const std::string& name) const;  // nullptr if absent
    const GGUFTensorInfo& tensor(const std::string& name) const;       // throws naming file and tensor

    // kTensorChecksumKey is present (whether or not its values are right).
    bool has_tensor_checksums() const { return find(kTensorChecksumKey) != nullptr; }
    // Recomputes every tensor's CRC-32C and returns the tensors whose value differs from the stored one, in file
    // order (empty: every tensor is intact). Throws tp::Error naming the file and the key when there are no
    // checksums, and (ErrorKind::Corrupt) when the key is not an array of uint32 with one value per tensor.
    std::vector<TensorChecksumMismatch> verify_tensor_checksums() const;
    // The same, as one error (ErrorKind::Corrupt) naming the file and the first changed tensor, and how many more.
    void check_tensor_checksums() const;

private:
    MappedFile file_;
    uint32_t version_ = 0;
    uint64_t alignment_ = 32;
    uint64_t data_offset_ = 0;
    std::vector<std::pair<std::string, GGUFValue>> kv_;
    std::vector<GGUFTensorInfo> tensors_;
    std::unordered_map<std::string, size_t> kv_index_, tensor_index_;  // name -> position in kv_ / tensors_
};

// Collects metadata and tensors, then writes the file in one pass through tp::AtomicFile (temporary file + rename).
// Tensor data is produced on demand, one tensor at a time, so a converter can stream from a mapped checkpoint and
// never hold more than one converted tensor in memory.
class GGUFWriter {
public:
    using Producer = std::function<void(uint8_t* dst, size_t nbytes)>;  // must fill exactly nbytes

    GGUFWriter();  // sets general.alignment = 32
    void set(const std::string& key, GGUFValue v);  // insertion order kept; a second set of a key replaces it
    void set_alignment(uint32_t a);                 // power of two, multiple of 8
    // dims ne0 first. nbytes is derived from type and dims (throws when ne0 is not a multiple of the block size).
    void add_tensor(const std::string& name, GGMLType type, std::vector<int64_t> dims, Producer produce);
    // Copies the tensor's bytes (nbytes, from type and dims) out of `data` now: data may change or be freed after
    // the call. For large tensors prefer add_tensor, which produces the bytes only while writing.
    void add_tensor_copy(const std::string& name, GGMLType type, std::vector<int64_t> dims, const void* data);
    // With on, write() stores kTensorChecksumKey (the CRC-32C of every tensor's bytes as produced) after the other
    // metadata; set() refuses that key, so a copied stale value can never be written.
    void set_tensor_checksums(bool on) { checksums_ = on; }
    // progress(i, n) is called after each tensor is written (for a progress bar).
    void write(const std::string& path, const std::function<void(size_t, size_t)>& progress = {}) const;

    size_t n_tensors() const { return tensors_.size(); }

private:
    struct Pending {
        GGUFTensorInfo info;
        Producer produce;
    };
    std::vector<std::pair<std::string, GGUFValue>> kv_;
    std::vector<Pending> tensors_;
    uint32_t alignment_ = 32;
    bool checksums_ = false;
    std::unordered_map<std::string, size_t> tensor_index_;  // name -> position in tensors_
};

}  // namespace tp
