// .npy reader / writer. Format: "\x93NUMPY", major, minor, header length (u16 for 1.x, u32 for 2.x/3.x), then a
// Python dict literal {'descr': '<f4', 'fortran_order': False, 'shape': (2, 3), } padded with spaces and a final
// '\n' so that the data starts at a multiple of 64 bytes, then the raw data.
#include "formats/npy.h"

#include <cctype>
#include <cstring>
#include <limits>

#include "base/error.h"
#include "formats/atomic_file.h"
#include "formats/mapped_file.h"

namespace tp {

namespace {

// A tiny parser for the header's Python literal.
class HeaderParser {
public:
    HeaderParser(const std::string& s, const std::string& path) : s_(s), path_(path) {}

    void parse(std::string* descr, bool* fortran, std::vector<int64_t>* shape) {
        bool have_descr = false, have_fortran = false, have_shape = false;
        expect('{');
        while (true) {
            ws();
            if (peek() == '}') {
                ++i_;
                break;
            }
            const std::string key = quoted();
            ws();
            expect(':');
            ws();
            if (key == "descr") {
                if (peek() != '\'' && peek() != '"') bad("'descr' is not a simple type string (structured dtypes are not supported)");
                *descr = quoted();
                have_descr = true;
            } else if (key == "fortran_order") {
                if (word("True")) *fortran = true;
                else if (word("False")) *fortran = false;
                else bad("'fortran_order' is not True or False");
                have_fortran = true;
            } else if (key == "shape") {
                expect('(');
                shape->clear();
                while (true) {
                    ws();
                    if (peek() == ')') {
                        ++i_;
                        break;
                    }
                    shape->push_back(integer());
                    ws();
                    if (peek() == ',') ++i_;
                    else if (peek() != ')') bad("malformed shape tuple");
                }
                have_shape = true;
            } else {
                bad("unexpected key '" + key + "'");
            }
            ws();
            if (peek() == ',') ++i_;
            else if (peek() != '}') bad("expected ',' or '}'");
        }
        while (i_ < s_.size()) {
            if (!std::isspace(static_cast<unsigned char>(s_[i_]))) bad("trailing characters after the header dict");
            ++i_;
        }
        if (!have_descr || !have_fortran || !have_shape) bad("header lacks 'descr', 'fortran_order' or 'shape'");
    }

private:
    [[noreturn]] void bad(const std::string& why) const { fail(path_, ": bad .npy header: ", why); }
    char peek() const { return i_ < s_.size() ? s_[i_] : '\0'; }
    void ws() {
        while (i_ < s_.size() && std::isspace(static_cast<unsigned char>(s_[i_]))) ++i_;
    }
    void expect(char c) {
        ws();
        if (peek() != c) bad(std::string("expected '") + c + "'");
        ++i_;
    }
    bool word(const char* w) {
        size_t n = std::strlen(w);
        if (s_.compare(i_, n, w) == 0) {
            i_ += n;
            return true;
        }
        return false;
    }
    std::string quoted() {
        char q = peek();
        if (q != '\'' && q != '"') bad("expected a quoted string");
        ++i_;
        std::string r;
        while (i_ < s_.size() && s_[i_] != q) r.push_back(s_[i_++]);
        if (i_ >= s_.size()) bad("unterminated string");
        ++i_;
        return r;
    }
    int64_t integer() {
        if (!std::isdigit(static_cast<unsigned char>(peek()))) bad("shape entry is not a non-negative integer");
        int64_t v = 0;
        while (std::isdigit(static_cast<unsigned char>(peek()))) {
            if (v > (std::numeric_limits<int64_t>::max() - 9) / 10) bad("shape entry too large");
            v = v * 10 + (s_[i_++] - '0');
        }
        if (peek() == 'L') ++i_;  // Python 2 long
        return v;
    }
    const std::string& s_;
    const std::string& path_;
    size_t i_ = 0;
};

uint64_t checked_numel(const std::vector<int64_t>& shape, size_t itemsize, const std::string& path) {
    unsigned __int128 n = itemsize;
    for (int64_t d : shape) {
        if (d < 0) fail(path, ": negative dimension in shape");
        n *= static_cast<uint64_t>(d);
        if (n > (static_cast<unsigned __int128>(1) << 62)) fail(path, ": array is too large");
    }
    return static_cast<uint64_t>(n);
}

std::string shape_str(const std::vector<int64_t>& shape) {
    std::string s = "(";
    for (size_t i = 0; i < shape.size(); ++i) {
        if (i) s += ", ";
        s += std::to_string(shape[i]);
    }
    if (shape.size() == 1) s += ",";
    return s + ")";
}

}  // namespace

int64_t NpyArray::numel() const {
    int64_t n = 1;
    for (int64_t d : shape) n *= d;
    return n;
}

size_t npy_itemsize(const std::string& descr) {
    if (descr == "<f4" || descr == "<i4") return 4;
    if (descr == "<f8" || descr == "<i8") return 8;
    if (descr == "|u1") return 1;
    return 0;
}

NpyArray read_npy(const std::string& path) {
    MappedFile f(path);
    const uint8_t* p = f.data();
    const size_t size = f.size();
    if (size < 10 || std::memcmp(p, "\x93NUMPY", 6) != 0) fail(path, ": not a .npy file (bad magic)");
    const int major = p[6], minor = p[7];
    if (major < 1 || major > 3 || minor != 0) fail(path, ": unsupported .npy format version ", major, ".", minor);
    size_t hlen, hstart;
    if (major == 1) {
        hlen = p[8] | (p[9] << 8);
        hstart = 10;
    } else {
        if (size < 12) fail(path, ": truncated .npy header");
        hlen = size_t(p[8]) | (size_t(p[9]) << 8) | (size_t(p[10]) << 16) | (size_t(p[11]) << 24);
        hstart = 12;
    }
    if (hlen > size - hstart) fail(path, ": .npy header length ", hlen, " exceeds the file size (truncated?)");
    const std::string header(reinterpret_cast<const char*>(p + hstart), hlen);
    NpyArray a;
    bool fortran = false;
    HeaderParser(header, path).parse(&a.descr, &fortran, &a.shape);
    if (fortran) fail(path, ": fortran_order arrays are not supported (save a C-contiguous array)");
    const size_t isz = npy_itemsize(a.descr);
    if (isz == 0) {
        if (!a.descr.empty() && a.descr[0] == '>')
            fail(path, ": big-endian dtype '", a.descr, "' is not supported");
        fail(path, ": unsupported dtype '", a.descr, "' (supported: <f4 <f8 <i8 <i4 |u1)");
    }
    const uint64_t need = checked_numel(a.shape, isz, path);
    const uint64_t have = size - hstart - hlen;
    if (have != need)
        fail(path, ": shape ", shape_str(a.shape), " of ", a.descr, " needs ", need, " data bytes but the file has ", have);
    a.bytes.assign(p + hstart + hlen, p + size);
    return a;
}

void write_npy(const std::string& path, const std::string& descr, const std::vector<int64_t>& shape, const void* data) {
    const size_t isz = npy_itemsize(descr);
    if (isz == 0) fail(path, ": unsupported .npy dtype '", descr, "'");
    const uint64_t n = checked_numel(shape, isz, path);
    if (n > 0 && !data) fail(path, ": no data");
    std::string dict = "{'descr': '" + descr + "', 'fortran_order': False, 'shape': " + shape_str(shape) + ", }";
    // numpy: pad with spaces so that magic + length + header + '\n' is a multiple of 64.
    std::string prefix;
    size_t total = 10 + dict.size() + 1;
    int major = 1;
    if ((total + 63) / 64 * 64 - 10 > 0xffff) {
        major = 2;
        total = 12 + dict.size() + 1;
    }
    const size_t padded = (total + 63) / 64 * 64;
    dict.append(padded - total, ' ');
    dict.push_back('\n');
    prefix.append("\x93NUMPY", 6);
    prefix.push_back(static_cast<char>(major));
    prefix.push_back(0);
    const size_t hl = dict.size();
    prefix.push_back(static_cast<char>(hl & 0xff));
    prefix.push_back(static_cast<char>((hl >> 8) & 0xff));
    if (major == 2) {
        prefix.push_back(static_cast<char>((hl >> 16) & 0xff));
        prefix.push_back(static_cast<char>((hl >> 24) & 0xff));
    }
    AtomicFile out(path);
    out.write(prefix.data(), prefix.size());
    out.write(dict.data(), dict.size());
    if (n) out.write(data, static_cast<size_t>(n));
    out.commit();
}

std::vector<float> read_npy_f32(const std::string& path, std::vector<int64_t>* shape) {
    NpyArray a = read_npy(path);
    const size_t n = static_cast<size_t>(a.numel());
    std::vector<float> out(n);
    if (a.descr == "<f4") {
        if (n) std::memcpy(out.data(), a.bytes.data(), n * 4);
    } else if (a.descr == "<f8") {
        for (size_t i = 0; i < n; ++i) {
            double d;
            std::memcpy(&d, a.bytes.data() + 8 * i, 8);
            out[i] = static_cast<float>(d);
        }
    } else {
        fail(path, ": dtype '", a.descr, "' is not a float array (expected <f4 or <f8)");
    }
    if (shape) *shape = a.shape;
    return out;
}

void write_npy_f32(const std::string& path, const std::vector<int64_t>& shape, const float* data) {
    write_npy(path, "<f4", shape, data);
}
void write_npy_f64(const std::string& path, const std::vector<int64_t>& shape, const double* data) {
    write_npy(path, "<f8", shape, data);
}
void write_npy_i64(const std::string& path, const std::vector<int64_t>& shape, const int64_t* data) {
    write_npy(path, "<i8", shape, data);
}

}  // namespace tp
