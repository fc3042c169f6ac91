// Source checkpoints as the converter sees them: a flat list of named tensors that point into a memory-mapped file,
// plus whatever configuration the file carries. Two readers fill it: safetensors (safetensors.cpp) and PyTorch zip
// checkpoints written by torch.save >= 1.6 / PyTorch Lightning (pytorch.cpp, a restricted unpickler that executes
// nothing). The writers (used by `thinkproprio synth`) produce the same two formats.
#pragma once
#include <cstdint>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "formats/mapped_file.h"

namespace tp {

enum class DType { F32, F16, BF16, F64, I64, I32, I16, I8, U8, BOOL };
const char* dtype_name(DType t);  // safetensors spelling: "F32", "F16", "BF16", ...
size_t dtype_size(DType t);

struct SourceTensor {
    std::string name;
    DType dtype = DType::F32;
    std::vector<int64_t> shape;    // outermost first (PyTorch order)
    std::vector<int64_t> strides;  // in elements, PyTorch order; contiguous row-major when equal to the default
    const uint8_t* data = nullptr; // first element (storage offset already applied); in the mapping
    size_t storage_bytes = 0;      // bytes available from `data` to the end of its storage (bounds already checked)

    int64_t numel() const;
    bool is_contiguous() const;
    // Converts to float32 (f32 / f16 / bf16 / f64 sources; strided sources are gathered). dst holds numel() floats.
    // Throws tp::Error naming the tensor for other dtypes.
    void to_f32(float* dst) const;
};

struct Checkpoint {
    std::string path;
    std::string format;                 // "safetensors" or "pytorch"
    std::vector<SourceTensor> tensors;  // the state dict, in file order (Lightning: checkpoint["state_dict"])
    std::vector<SourceTensor> ema_weights;  // Lightning: checkpoint["callbacks"]["EMA"]["ema_weights"] (list order)
    std::optional<nlohmann::json> config;   // safetensors __metadata__["config"] parsed, or Lightning hyper_parameters
    nlohmann::json metadata = nlohmann::json::object();  // safetensors __metadata__ (string -> string)
    std::vector<std::shared_ptr<MappedFile>> files;       // keep the mappings alive
    // Things the reader skipped without failing (e.g. a hyper_parameters value that is not plain data, a
    // non-tensor entry in a state dict). The converter reports them.
    std::vector<std::string> warnings;

    const SourceTensor* find(const std::string& name) const;
};

struct OpenOptions {
    // PyTorch pickles may only name the globals of formats/pickle.cpp's allow-list; any other is an error naming it.
    // With this set, such globals become inert placeholders instead (nothing is ever called): values built from them
    // are dropped (a hyper_parameters key holding one is skipped) and each global is listed in `warnings`. Meant for
    // Lightning checkpoints whose hyper_parameters / scheduler state hold e.g. OmegaConf objects.
    bool allow_unknown_pickle_globals = false;
};

// Opens a checkpoint, choosing the reader from the file's first bytes (zip "PK\3\4" -> PyTorch, else safetensors).
// Every size, offset, dtype and shape is validated before a tensor is handed out; errors name the file and tensor.
std::unique_ptr<Checkpoint> open_checkpoint(const std::string& path);
std::unique_ptr<Checkpoint> open_checkpoint(const std::string& path, const OpenOptions& options);
std::unique_ptr<Checkpoint> open_safetensors(const std::string& path);
std::unique_ptr<Checkpoint> open_pytorch(const std::string& path);
std::unique_ptr<Checkpoint> open_pytorch(const std::string& path, const OpenOptions& options);

// A tensor to be written: contiguous, row-major, `data` holds numel * dtype_size bytes.
struct TensorToWrite {
    std::string name;
    DType dtype = DType::F32;
    std::vector<int64_t> shape;
    const void* data = nullptr;
};

// safetensors: u64 header length, JSON header (dtype, shape, data_offsets; __metadata__ string map), raw data.
void write_safetensors(const std::string& path, const std::vector<TensorToWrite>& tensors,
                       const nlohmann::json& metadata /* object of strings */);

// What torch.save (zip format, protocol 2 pickle) writes for
//   {"state_dict": OrderedDict(tensors), "hyper_parameters": {...}, ["callbacks": {"EMA": {"ema_weights": [...]}}]}
// so that torch.load can read it and our reader reads torch's own files the same way.
void write_torch_checkpoint(const std::string& path, const std::vector<TensorToWrite>& state_dict,
                            const nlohmann::json& hyper_parameters, const std::vector<TensorToWrite>* ema_weights);

// Knobs of the torch writer, for tests. zip64_threshold: sizes and offsets >= it get zip64 fields (torch/miniz use
// 0xFFFFFFFF; a test lowers it to exercise the > 4 GiB layout on a small file).
struct TorchWriteOptions {
    std::string archive_name = "archive";  // torch >= 2.1 writes "archive/"; torch 1.13 the file's stem
    uint64_t zip64_threshold = 0xFFFFFFFFull;
};
void write_torch_checkpoint(const std::string& path, const std::vector<TensorToWrite>& state_dict,
                            const nlohmann::json& hyper_parameters, const std::vector<TensorToWrite>* ema_weights,
                            const TorchWriteOptions& options);

// Half-precision helpers shared by the readers (exact; subnormals, inf and NaN preserved).
float f16_to_f32(uint16_t h);
float bf16_to_f32(uint16_t h);
// Parses a safetensors dtype name ("F32", ...); false when unknown.
bool parse_dtype_name(const std::string& s, DType* out);

}  // namespace tp
