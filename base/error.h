// The base layer, which every folder may use: one error type for the whole C++ code base. The message always names
// what was wrong: the file, the tensor, the key or the argument. The C API turns it into a status code plus the
// context's last-error text.
#pragma once
#include <cstdint>
#include <sstream>
#include <stdexcept>
#include <string>
#include <vector>

namespace tp {

// What kind of failure, where a caller must tell them apart (the C API's status codes for a model file). Most
// errors are Generic; the file readers mark the others where they detect them.
enum class ErrorKind {
    Generic,
    NotFound,     // the file does not exist or cannot be opened
    WrongFormat,  // not the expected format (not a GGUF file; a GGUF file of another architecture)
    Unsupported,  // the expected format, in a version or type this build does not read
    Corrupt,      // the expected format with a broken structure (truncated, offsets or sizes out of range)
};

struct Error : std::runtime_error {
    explicit Error(const std::string& what, ErrorKind kind = ErrorKind::Generic)
        : std::runtime_error(what), kind(kind) {}
    ErrorKind kind;
};

namespace detail {
inline void append(std::ostringstream&) {}
template <typename T, typename... Rest>
void append(std::ostringstream& os, const T& v, const Rest&... rest) { os << v; append(os, rest...); }
}  // namespace detail

// fail("file ", path, ": tensor ", name, " has ", n, " dims") throws tp::Error with the concatenated message.
template <typename... Args>
[[noreturn]] void fail(const Args&... args) {
    std::ostringstream os;
    detail::append(os, args...);
    throw Error(os.str());
}

// fail_as(ErrorKind::NotFound, ...): the same with a kind.
template <typename... Args>
[[noreturn]] void fail_as(ErrorKind kind, const Args&... args) {
    std::ostringstream os;
    detail::append(os, args...);
    throw Error(os.str(), kind);
}

// "[3,224,224]": a tensor shape as error messages print it.
inline std::string shape_string(const std::vector<int64_t>& shape) {
    std::string s = "[";
    for (size_t i = 0; i < shape.size(); ++i) s += (i ? "," : "") + std::to_string(shape[i]);
    return s + "]";
}

}  // namespace tp
