// Writes a file so that a failed or interrupted write never leaves a half-written target behind: data goes to a
// temporary file in the target's folder, which is renamed over the target only on commit(). The destructor removes
// the temporary file when commit() was not reached (an exception, an early return).
//
// Temporaries are named "<target>.tmp.<pid>.XXXXXX" (pid of the writing process). A process killed while writing
// (SIGKILL, a crash, a power cut) leaves its temporary behind; the next AtomicFile for the same target removes every
// such temporary whose process no longer exists (same host). With install_atomic_file_signal_cleanup(), SIGINT,
// SIGTERM, SIGHUP and SIGQUIT also remove the temporaries being written before the process dies.
#pragma once
#include <cstddef>
#include <cstdint>
#include <cstdio>
#include <string>
#include <vector>

namespace tp {

class AtomicFile {
public:
    explicit AtomicFile(const std::string& target);  // throws tp::Error naming the target
    ~AtomicFile();
    AtomicFile(const AtomicFile&) = delete;
    AtomicFile& operator=(const AtomicFile&) = delete;

    void write(const void* data, size_t n);  // throws on a short write (disk full), naming the target
    void write_zeros(size_t n);
    // Overwrites n bytes already written at `offset` (< offset()), e.g. a header field known only at the end.
    void write_at(uint64_t offset, const void* data, size_t n);
    uint64_t offset() const { return offset_; }
    void commit();  // flush, fsync, close, rename over the target
    const std::string& target() const { return target_; }
    const std::string& temporary() const { return tmp_; }

private:
    std::string target_, tmp_;
    FILE* f_ = nullptr;
    uint64_t offset_ = 0;
    bool committed_ = false;
    int slot_ = -1;  // in the signal-cleanup registry
};

// Temporaries of `target` ("<target>.tmp.<pid>.XXXXXX") whose writing process no longer exists; the AtomicFile
// constructor removes them. Exposed for tests.
std::vector<std::string> stale_temporaries(const std::string& target);

// Installs handlers for SIGINT, SIGTERM, SIGHUP and SIGQUIT (only where the disposition is the default) that remove
// the temporaries of every AtomicFile still open, then die of the same signal. For programs (the CLI), not
// libraries: a library must not take its host's signals.
void install_atomic_file_signal_cleanup();

}  // namespace tp
