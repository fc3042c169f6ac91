#include "formats/atomic_file.h"

#include <dirent.h>
#include <pthread.h>
#include <limits.h>
#include <signal.h>
#include <sys/stat.h>
#include <unistd.h>

#include <atomic>
#include <cctype>
#include <cerrno>
#include <cstdlib>
#include <cstring>
#include <vector>

#include "base/error.h"

namespace tp {

namespace {

constexpr int kCleanupSignals[] = {SIGINT, SIGTERM, SIGHUP, SIGQUIT};

// Temporaries being written, for the signal handler: fixed slots (no allocation, no locks in the handler).
// state: 0 free, 1 being filled or emptied, 2 holds a path the handler may unlink.
constexpr int kSlots = 64;
struct Slot {
    std::atomic<int> state{0};
    char path[PATH_MAX];
};
Slot g_slots[kSlots];

int register_temporary(const std::string& path) {
    if (path.size() >= PATH_MAX) return -1;
    for (int i = 0; i < kSlots; ++i) {
        int expected = 0;
        if (g_slots[i].state.compare_exchange_strong(expected, 1)) {
            std::memcpy(g_slots[i].path, path.c_str(), path.size() + 1);
            g_slots[i].state.store(2, std::memory_order_release);
            return i;
        }
    }
    return -1;  // more than kSlots open at once: only the next run's stale-temporary cleanup covers the rest
}

void unregister_temporary(int slot) {
    if (slot < 0) return;
    g_slots[slot].state.store(1);
    g_slots[slot].state.store(0, std::memory_order_release);
}

extern "C" void remove_temporaries_and_die(int sig) {
    for (int i = 0; i < kSlots; ++i)
        if (g_slots[i].state.load(std::memory_order_acquire) == 2) ::unlink(g_slots[i].path);
    ::signal(sig, SIG_DFL);
    ::raise(sig);
}

// "<base>.tmp.<pid>.XXXXXX" -> pid, or -1 when `name` is not a temporary of `base`.
long temporary_pid(const std::string& name, const std::string& base) {
    const std::string prefix = base + ".tmp.";
    if (name.size() <= prefix.size() || name.compare(0, prefix.size(), prefix) != 0) return -1;
    size_t i = prefix.size(), digits = 0;
    long pid = 0;
    while (i < name.size() && name[i] >= '0' && name[i] <= '9' && digits < 10) {
        pid = pid * 10 + (name[i] - '0');
        ++i;
        ++digits;
    }
    if (digits == 0 || pid <= 0 || i >= name.size() || name[i] != '.') return -1;
    ++i;
    if (name.size() - i != 6) return -1;  // mkstemp's six characters
    for (; i < name.size(); ++i)
        if (!std::isalnum(static_cast<unsigned char>(name[i]))) return -1;
    return pid;
}

void split_path(const std::string& target, std::string* dir, std::string* base) {
    const size_t slash = target.rfind('/');
    *dir = slash == std::string::npos ? std::string(".") : (slash == 0 ? std::string("/") : target.substr(0, slash));
    *base = slash == std::string::npos ? target : target.substr(slash + 1);
}

}  // namespace

std::vector<std::string> stale_temporaries(const std::string& target) {
    std::string dir, base;
    split_path(target, &dir, &base);
    std::vector<std::string> out;
    DIR* d = ::opendir(dir.c_str());
    if (!d) return out;
    while (dirent* e = ::readdir(d)) {
        const std::string name = e->d_name;
        const long pid = temporary_pid(name, base);
        if (pid < 0 || pid == static_cast<long>(::getpid())) continue;
        // ESRCH: no such process (EPERM means it exists under another user: not stale)
        if (::kill(static_cast<pid_t>(pid), 0) != 0 && errno == ESRCH)
            out.push_back(dir == "/" ? "/" + name : dir + "/" + name);
    }
    ::closedir(d);
    return out;
}

void install_atomic_file_signal_cleanup() {
    for (int sig : kCleanupSignals) {
        struct sigaction old {};
        if (::sigaction(sig, nullptr, &old) != 0 || old.sa_handler != SIG_DFL) continue;  // keep what the host set
        struct sigaction sa {};
        sa.sa_handler = remove_temporaries_and_die;
        sigemptyset(&sa.sa_mask);
        ::sigaction(sig, &sa, nullptr);
    }
}

AtomicFile::AtomicFile(const std::string& target) : target_(target) {
    for (const std::string& stale : stale_temporaries(target)) ::unlink(stale.c_str());
    std::string tmpl = target + ".tmp." + std::to_string(::getpid()) + ".XXXXXX";
    std::vector<char> buf(tmpl.begin(), tmpl.end());
    buf.push_back('\0');
    // The cleanup signals wait while the file is created and registered: one arriving in between (a kill sent the
    // moment the file appears) would otherwise leave it behind.
    sigset_t cleanup_signals, before;
    sigemptyset(&cleanup_signals);
    for (int sig : kCleanupSignals) sigaddset(&cleanup_signals, sig);
    ::pthread_sigmask(SIG_BLOCK, &cleanup_signals, &before);
    const int fd = ::mkstemp(buf.data());
    const int mkstemp_errno = errno;
    if (fd >= 0) {
        tmp_ = buf.data();
        slot_ = register_temporary(tmp_);
    }
    ::pthread_sigmask(SIG_SETMASK, &before, nullptr);
    if (fd < 0) fail(target, ": cannot create temporary file: ", std::strerror(mkstemp_errno));
    // mkstemp creates the file 0600; give the target the usual permissions (0666 less the umask).
    mode_t mask = ::umask(0);
    ::umask(mask);
    ::fchmod(fd, 0666 & ~mask);
    f_ = ::fdopen(fd, "wb");
    if (!f_) {
        ::close(fd);
        ::unlink(tmp_.c_str());
        unregister_temporary(slot_);
        fail(target, ": cannot open temporary file");
    }
}

AtomicFile::~AtomicFile() {
    if (f_) std::fclose(f_);
    if (!committed_ && !tmp_.empty()) ::unlink(tmp_.c_str());
    unregister_temporary(slot_);
}

void AtomicFile::write(const void* data, size_t n) {
    if (n == 0) return;
    if (std::fwrite(data, 1, n, f_) != n) fail(target_, ": write failed: ", std::strerror(errno));
    offset_ += n;
}

void AtomicFile::write_zeros(size_t n) {
    static const char zeros[256] = {};
    while (n > 0) {
        size_t k = n < sizeof(zeros) ? n : sizeof(zeros);
        write(zeros, k);
        n -= k;
    }
}

void AtomicFile::write_at(uint64_t offset, const void* data, size_t n) {
    if (offset > offset_ || n > offset_ - offset)
        fail(target_, ": internal error: write_at(", offset, ", ", n, ") beyond the ", offset_, " bytes written");
    if (std::fflush(f_) != 0) fail(target_, ": flush failed: ", std::strerror(errno));
    const uint8_t* p = static_cast<const uint8_t*>(data);
    while (n > 0) {
        const ssize_t k = ::pwrite(::fileno(f_), p, n, static_cast<off_t>(offset));
        if (k < 0 && errno == EINTR) continue;
        if (k <= 0) fail(target_, ": write failed: ", std::strerror(errno));
        p += k;
        n -= static_cast<size_t>(k);
        offset += static_cast<uint64_t>(k);
    }
}

void AtomicFile::commit() {
    if (std::fflush(f_) != 0) fail(target_, ": flush failed: ", std::strerror(errno));
    ::fsync(::fileno(f_));
    if (std::fclose(f_) != 0) {
        f_ = nullptr;
        fail(target_, ": close failed: ", std::strerror(errno));
    }
    f_ = nullptr;
    if (::rename(tmp_.c_str(), target_.c_str()) != 0) fail(target_, ": rename failed: ", std::strerror(errno));
    committed_ = true;
}

}  // namespace tp
