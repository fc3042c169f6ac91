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

struct Error : std::runtime_error {
    explicit Error(const std::string& what) : std::runtime_error(what) {}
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

// "[3,224,224]": a tensor shape as error messages print it.
inline std::string shape_string(const std::vector<int64_t>& shape) {
    std::string s = "[";
    for (size_t i = 0; i < shape.size(); ++i) s += (i ? "," : "") + std::to_string(shape[i]);
    return s + "]";
}

}  // namespace tp
