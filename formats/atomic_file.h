// Writes a file so that a failed or interrupted write never leaves a half-written target behind: data goes to a
// temporary file in the target's folder, which is renamed over the target only on commit(). The destructor removes
// the temporary file when commit() was not reached (an exception, an early return).
#pragma once
#include <cstddef>
#include <cstdint>
#include <cstdio>
#include <string>

namespace tp {

class AtomicFile {
public:
    explicit AtomicFile(const std::string& target);  // throws tp::Error naming the target
    ~AtomicFile();
    AtomicFile(const AtomicFile&) = delete;
    AtomicFile& operator=(const AtomicFile&) = delete;

    void write(const void* data, size_t n);  // throws on a short write (disk full), naming the target
    void write_zeros(size_t n);
    uint64_t offset() const { return offset_; }
    void commit();  // flush, fsync, close, rename over the target
    const std::string& target() const { return target_; }

private:
    std::string target_, tmp_;
    FILE* f_ = nullptr;
    uint64_t offset_ = 0;
    bool committed_ = false;
};

}  // namespace tp
