#include "formats/atomic_file.h"

#include <cerrno>
#include <cstdlib>
#include <cstring>
#include <sys/stat.h>
#include <unistd.h>
#include <vector>

#include "base/error.h"

namespace tp {

AtomicFile::AtomicFile(const std::string& target) : target_(target) {
    std::string tmpl = target + ".tmp.XXXXXX";
    std::vector<char> buf(tmpl.begin(), tmpl.end());
    buf.push_back('\0');
    int fd = ::mkstemp(buf.data());
    if (fd < 0) fail(target, ": cannot create temporary file: ", std::strerror(errno));
    tmp_ = buf.data();
    // mkstemp creates the file 0600; give the target the usual permissions (0666 less the umask).
    mode_t mask = ::umask(0);
    ::umask(mask);
    ::fchmod(fd, 0666 & ~mask);
    f_ = ::fdopen(fd, "wb");
    if (!f_) {
        ::close(fd);
        ::unlink(tmp_.c_str());
        fail(target, ": cannot open temporary file");
    }
}

AtomicFile::~AtomicFile() {
    if (f_) std::fclose(f_);
    if (!committed_ && !tmp_.empty()) ::unlink(tmp_.c_str());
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
