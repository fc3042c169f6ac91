// A read-only memory-mapped file. The GGUF and checkpoint readers hand out pointers into it instead of copying
// tensor data (the runtime then copies only the matrices it pre-packs, runtime/model.h).
#pragma once
#include <cstddef>
#include <cstdint>
#include <string>

namespace tp {

class MappedFile {
public:
    MappedFile() = default;
    explicit MappedFile(const std::string& path);  // throws tp::Error naming the path
    ~MappedFile();
    MappedFile(const MappedFile&) = delete;
    MappedFile& operator=(const MappedFile&) = delete;
    MappedFile(MappedFile&& o) noexcept;
    MappedFile& operator=(MappedFile&& o) noexcept;

    const uint8_t* data() const { return data_; }
    size_t size() const { return size_; }
    const std::string& path() const { return path_; }

private:
    void release();
    std::string path_;
    const uint8_t* data_ = nullptr;
    size_t size_ = 0;
};

}  // namespace tp
