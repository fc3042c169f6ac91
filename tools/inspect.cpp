// `thinkproprio inspect FILE.gguf [--json] [--no-tensors] [--verify]`: a GGUF file's header, metadata and tensor table, with
// size totals. The file is fully validated by GGUFReader first, so a corrupt file gives one error line (exit 1).
//
// Text output: long arrays show their first items and the count, long strings are cut (with their byte length),
// control characters and invalid UTF-8 are escaped. Shapes are PyTorch order (outermost first).
//
// A thinkproprio model is also checked against the runtime's tensor table (runtime/tensor_table.h) for the file's own
// configuration: each tensor row shows its role ("-" when the table does not list it), and a summary names the
// absent optional tensors with what the runtime uses instead, missing required ones and tensors the table lacks
// (only counts with --no-tensors). Files without a readable configuration say why they were not checked.
// Each matrix the runtime multiplies through linear() also shows the kernel panel layout Model::load gives it
// ("kernel": docs/gguf-layout.md, "Kernel panel layout"; "-" / null for tensors used as stored); the file itself
// keeps every tensor in its plain GGUF row layout.
//
// --json prints exactly one JSON object:
//   {"file", "version", "alignment", "data_offset", "file_size",
//    "metadata": {key: value, ... in file order},
//    "tensors": [{"name", "type", "shape", "bytes", "offset", "role", "kernel"}, ...]   (left out with --no-tensors),
//    "tensor_table": {"checked": bool, "why_not" (unchecked), "expected", "absent_optional": [{"name", "default"}],
//                     "missing_required": [names], "not_in_table": [names]},
//    "totals": {"tensors", "parameters", "bytes", "bits_per_weight"}}
// Metadata values: integers and bools as JSON numbers / booleans (uint64 and int64 exactly), floats as numbers
// (float32 written with the shortest digits that read back to the same float32), non-finite floats as the strings
// "nan", "inf", "-inf", strings as JSON strings (invalid UTF-8 replaced by U+FFFD). Arrays of at most 16 items are
// JSON arrays; longer ones are abbreviated as {"type": "array", "element_type": T, "count": N, "head": [first 8]}.
// "offset" is relative to the data section (as stored in the file); the file offset is data_offset + offset.
//
// --verify checks every tensor's CRC-32C against the file's thinkproprio.tensor_crc32c (written by convert) and
// prints only that: "FILE: all N tensors match their CRC-32C" (exit 0), or one line per changed tensor on stderr
// (exit 1); a file without checksums is an error (exit 1). With --json: {"file", "tensors", "changed": [{"tensor",
// "type", "bytes", "stored", "actual"}]} (CRCs as "0x%08x" strings), exit 1 when "changed" is not empty.
#include <algorithm>
#include <charconv>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <map>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "base/error.h"
#include "formats/gguf.h"
#include "kernels/kernels.h"
#include "runtime/config.h"
#include "runtime/tensor_table.h"
#include "tools/command.h"

namespace {

using tp::GGUFType;
using tp::GGUFValue;
using Json = nlohmann::ordered_json;

constexpr size_t kArrayFull = 16;   // arrays of up to this many items are shown whole
constexpr size_t kArrayHead = 8;    // longer arrays: this many items, then the count
constexpr size_t kTextString = 96;  // text mode: strings longer than this many bytes are cut

bool is_f32(const GGUFValue& v) { return v.type == GGUFType::FLOAT32; }

// Shortest text that reads back to the same value (float32 values at float32 precision).
std::string float_text(double v, bool f32) {
    if (std::isnan(v)) return "nan";
    if (std::isinf(v)) return v < 0 ? "-inf" : "inf";
    char buf[64];
    std::to_chars_result r = f32 ? std::to_chars(buf, buf + sizeof(buf), static_cast<float>(v))
                                 : std::to_chars(buf, buf + sizeof(buf), v);
    return std::string(buf, r.ptr);
}

// Length of the valid UTF-8 sequence at s[i], or 0 when the byte there does not start one.
size_t utf8_len(const std::string& s, size_t i) {
    const unsigned char c = static_cast<unsigned char>(s[i]);
    size_t n;
    uint32_t cp;
    if (c < 0x80) return 1;
    if (c >= 0xC2 && c <= 0xDF) n = 2, cp = c & 0x1F;
    else if (c >= 0xE0 && c <= 0xEF) n = 3, cp = c & 0x0F;
    else if (c >= 0xF0 && c <= 0xF4) n = 4, cp = c & 0x07;
    else return 0;
    if (i + n > s.size()) return 0;
    for (size_t k = 1; k < n; k++) {
        const unsigned char cc = static_cast<unsigned char>(s[i + k]);
        if ((cc & 0xC0) != 0x80) return 0;
        cp = (cp << 6) | (cc & 0x3F);
    }
    if ((n == 3 && (cp < 0x800 || (cp >= 0xD800 && cp <= 0xDFFF))) || (n == 4 && (cp < 0x10000 || cp > 0x10FFFF)))
        return 0;
    return n;
}

// s with control characters, quotes, backslashes and invalid UTF-8 escaped; cut after about max_bytes (*cut set).
std::string escape(const std::string& s, size_t max_bytes, bool* cut) {
    std::string out;
    size_t i = 0;
    while (i < s.size() && i < max_bytes) {
        const unsigned char c = static_cast<unsigned char>(s[i]);
        const size_t n = utf8_len(s, i);
        if (c == '"' || c == '\\') {
            out += '\\';
            out += static_cast<char>(c);
        } else if (c == '\n') {
            out += "\\n";
        } else if (c == '\t') {
            out += "\\t";
        } else if (c == '\r') {
            out += "\\r";
        } else if (n == 0 || c < 0x20 || c == 0x7F) {
            char esc[8];
            std::snprintf(esc, sizeof(esc), "\\x%02x", c);
            out += esc;
        } else {
            out.append(s, i, n);
            i += n;
            continue;
        }
        i += 1;
    }
    *cut = i < s.size();
    return out;
}

// A double-quoted, escaped string; a long one is cut with its full length noted.
std::string quote(const std::string& s, size_t max_bytes) {
    bool cut = false;
    std::string out = "\"" + escape(s, max_bytes, &cut) + "\"";
    if (cut) out += "... (" + std::to_string(s.size()) + " bytes)";
    return out;
}

std::string type_text(const GGUFValue& v) {
    if (v.type != GGUFType::ARRAY) return tp::gguf_type_name(v.type);
    return std::string("array<") + tp::gguf_type_name(v.array_type) + ">";
}

std::string value_text(const GGUFValue& v) {
    switch (v.type) {
        case GGUFType::UINT8: case GGUFType::UINT16: case GGUFType::UINT32: case GGUFType::UINT64:
            return std::to_string(v.u);
        case GGUFType::INT8: case GGUFType::INT16: case GGUFType::INT32: case GGUFType::INT64:
            return std::to_string(v.i);
        case GGUFType::FLOAT32: case GGUFType::FLOAT64: return float_text(v.f, is_f32(v));
        case GGUFType::BOOL: return v.u ? "true" : "false";
        case GGUFType::STRING: return quote(v.s, kTextString);
        case GGUFType::ARRAY: {
            const size_t n = v.array.size();
            const size_t shown = n <= kArrayFull ? n : kArrayHead;
            std::string out = "[";
            for (size_t k = 0; k < shown; k++) {
                if (k) out += ", ";
                const GGUFValue& item = v.array[k];
                out += item.type == GGUFType::STRING ? quote(item.s, 32) : value_text(item);
            }
            if (shown < n) out += ", ... " + std::to_string(n - shown) + " more";
            out += "] (" + std::to_string(n) + " items)";
            return out;
        }
    }
    return "?";
}

Json value_json(const GGUFValue& v) {
    switch (v.type) {
        case GGUFType::UINT8: case GGUFType::UINT16: case GGUFType::UINT32: case GGUFType::UINT64:
            return Json(v.u);
        case GGUFType::INT8: case GGUFType::INT16: case GGUFType::INT32: case GGUFType::INT64:
            return Json(v.i);
        case GGUFType::FLOAT32: case GGUFType::FLOAT64: {
            if (!std::isfinite(v.f)) return Json(float_text(v.f, false));
            // float32: the shortest decimal of the float, so 0.1f shows as 0.1 (and reads back as 0.1f)
            return Json(is_f32(v) ? std::strtod(float_text(v.f, true).c_str(), nullptr) : v.f);
        }
        case GGUFType::BOOL: return Json(v.u != 0);
        case GGUFType::STRING: return Json(v.s);
        case GGUFType::ARRAY: {
            const size_t n = v.array.size();
            Json items = Json::array();
            const size_t shown = n <= kArrayFull ? n : kArrayHead;
            for (size_t k = 0; k < shown; k++) items.push_back(value_json(v.array[k]));
            if (shown == n) return items;
            Json o = Json::object();
            o["type"] = "array";
            o["element_type"] = tp::gguf_type_name(v.array_type);
            o["count"] = n;
            o["head"] = std::move(items);
            return o;
        }
    }
    return Json();
}

// The file's tensors against the runtime's tensor table for the file's configuration.
struct TableCheck {
    bool checked = false;
    std::string why_not;
    size_t expected = 0;
    std::map<std::string, std::string> role_of;                    // file tensor -> role name
    std::map<std::string, std::string> kernel_of;                  // file tensor -> panel layout at load
    std::vector<std::pair<std::string, std::string>> absent_optional;  // name, what the runtime uses
    std::vector<std::string> missing_required, not_in_table;
};

TableCheck check_tensor_table(const tp::GGUFReader& r) {
    TableCheck out;
    const GGUFValue* arch = r.find("general.architecture");
    if (!arch || arch->type != GGUFType::STRING || arch->s != "thinkproprio") {
        out.why_not = "general.architecture is not 'thinkproprio'";
        return out;
    }
    tp::ModelConfig cfg;
    int n_time_grid = 0;
    try {
        cfg = tp::ModelConfig::from_gguf(r);
        cfg.validate(r.path());
        if (const GGUFValue* g = r.find("thinkproprio.precomputed.t_grid"))
            n_time_grid = static_cast<int>(g->array.size());
        int n_embd_rows = 0;
        if (const GGUFValue* g = r.find("thinkproprio.precomputed.embd_row_ids"))
            n_embd_rows = static_cast<int>(g->array.size());
        out.checked = true;
        for (const tp::ModelTensor& t : tp::model_tensors(cfg, n_time_grid, n_embd_rows)) {
            ++out.expected;
            if (const tp::GGUFTensorInfo* info = r.find_tensor(t.name)) {
                out.role_of[t.name] = tp::role_name(t.rule->role);
                if (tp::used_through_linear(*t.rule)) out.kernel_of[t.name] = tp::kernel_layout(cfg, t.name, info->type);
            } else if (t.required) {
                out.missing_required.push_back(t.name);
            } else {
                out.absent_optional.push_back({t.name, tp::absent_text(t.rule->absent)});
            }
        }
    } catch (const tp::Error& e) {
        out.checked = false;
        out.why_not = e.what();
        return out;
    }
    for (const tp::GGUFTensorInfo& t : r.tensors())
        if (!out.role_of.count(t.name)) out.not_in_table.push_back(t.name);
    return out;
}

const std::string* kernel_layout(const TableCheck& c, const std::string& name) {
    auto it = c.kernel_of.find(name);
    return it == c.kernel_of.end() ? nullptr : &it->second;
}

std::string role_text(const TableCheck& c, const std::string& name) {
    auto it = c.role_of.find(name);
    return it == c.role_of.end() ? "-" : it->second;
}

std::string shape_text(const std::vector<int64_t>& shape) {
    std::string out = "[";
    for (size_t k = 0; k < shape.size(); k++) {
        if (k) out += ", ";
        out += std::to_string(shape[k]);
    }
    return out + "]";
}

std::string crc_text(uint32_t v) {
    char buf[16];
    std::snprintf(buf, sizeof buf, "0x%08x", v);
    return buf;
}

int verify_checksums(const tp::GGUFReader& r, bool json) {
    const std::vector<tp::TensorChecksumMismatch> changed = r.verify_tensor_checksums();
    if (json) {
        Json o = Json::object();
        o["file"] = r.path();
        o["tensors"] = r.tensors().size();
        Json list = Json::array();
        for (const auto& c : changed)
            list.push_back({{"tensor", c.tensor}, {"type", tp::ggml_type_name(c.type)}, {"bytes", c.nbytes},
                            {"stored", crc_text(c.stored)}, {"actual", crc_text(c.actual)}});
        o["changed"] = std::move(list);
        std::printf("%s\n", o.dump(2, ' ', false, Json::error_handler_t::replace).c_str());
    } else if (changed.empty()) {
        std::printf("%s: all %zu tensors match their CRC-32C\n", r.path().c_str(), r.tensors().size());
    } else {
        for (const auto& c : changed)
            std::fprintf(stderr, "%s: tensor '%s' (%s, %zu bytes): CRC-32C %s, the file stores %s: its bytes changed\n",
                         r.path().c_str(), c.tensor.c_str(), tp::ggml_type_name(c.type), c.nbytes,
                         crc_text(c.actual).c_str(), crc_text(c.stored).c_str());
        std::fprintf(stderr, "%s: %zu of %zu tensors changed\n", r.path().c_str(), changed.size(), r.tensors().size());
    }
    return changed.empty() ? 0 : 1;
}

int inspect_main(int argc, char** argv) {
    CLI::App app{"Shows a GGUF file's metadata, tensor table (name, type, PyTorch-order shape, bytes) and totals.",
                 argv[0]};
    std::string path;
    bool json = false, no_tensors = false, verify = false;
    app.add_option("file", path, "GGUF file")->required();
    app.add_flag("--json", json, "print one JSON object instead of text");
    app.add_flag("--no-tensors", no_tensors, "leave out the per-tensor table (totals are still shown)");
    app.add_flag("--verify", verify,
                 "check every tensor's bytes against the CRC-32C stored by convert; name each changed tensor");
    tp_cli::parse_or_exit(app, argc, argv);

    tp::GGUFReader r(path);
    if (verify) return verify_checksums(r, json);
    uint64_t params = 0, bytes = 0;
    for (const tp::GGUFTensorInfo& t : r.tensors()) {
        params += static_cast<uint64_t>(t.n_elements());
        bytes += t.nbytes;
    }
    const double bpw = params ? static_cast<double>(bytes) * 8.0 / static_cast<double>(params) : 0.0;
    const TableCheck table = check_tensor_table(r);

    if (json) {
        Json o = Json::object();
        o["file"] = r.path();
        o["version"] = r.version();
        o["alignment"] = r.alignment();
        o["data_offset"] = r.data_offset();
        o["file_size"] = r.file_size();
        Json md = Json::object();
        for (const auto& kv : r.metadata()) md[kv.first] = value_json(kv.second);
        o["metadata"] = std::move(md);
        if (!no_tensors) {
            Json ts = Json::array();
            for (const tp::GGUFTensorInfo& t : r.tensors()) {
                Json e = Json::object();
                e["name"] = t.name;
                e["type"] = tp::ggml_type_name(t.type);
                e["shape"] = t.torch_shape();
                e["bytes"] = t.nbytes;
                e["offset"] = t.offset;
                e["role"] = role_text(table, t.name);
                const std::string* k = kernel_layout(table, t.name);
                e["kernel"] = k ? Json(*k) : Json(nullptr);
                ts.push_back(std::move(e));
            }
            o["tensors"] = std::move(ts);
        }
        Json tt = Json::object();
        tt["checked"] = table.checked;
        if (!table.checked) {
            tt["why_not"] = table.why_not;
        } else {
            tt["expected"] = table.expected;
            Json absent = Json::array();
            for (const auto& [name, what] : table.absent_optional) absent.push_back({{"name", name}, {"default", what}});
            tt["absent_optional"] = std::move(absent);
            tt["missing_required"] = table.missing_required;
            tt["not_in_table"] = table.not_in_table;
        }
        o["tensor_table"] = std::move(tt);
        Json tot = Json::object();
        tot["tensors"] = r.tensors().size();
        tot["parameters"] = params;
        tot["bytes"] = bytes;
        tot["bits_per_weight"] = bpw;
        o["totals"] = std::move(tot);
        std::string text = o.dump(2, ' ', false, Json::error_handler_t::replace);
        std::printf("%s\n", text.c_str());
        return 0;
    }

    std::printf("file:      %s\n", r.path().c_str());
    std::printf("version:   %u\n", r.version());
    std::printf("alignment: %llu\n", static_cast<unsigned long long>(r.alignment()));
    std::printf("data:      offset %llu, file size %zu bytes\n", static_cast<unsigned long long>(r.data_offset()),
                r.file_size());

    size_t kw = 0, tw = 0;
    for (const auto& kv : r.metadata()) {
        kw = std::max(kw, kv.first.size());
        tw = std::max(tw, type_text(kv.second).size());
    }
    kw = std::min<size_t>(kw, 48);
    std::printf("metadata (%zu keys):\n", r.metadata().size());
    for (const auto& kv : r.metadata()) {
        bool cut = false;
        const std::string key = escape(kv.first, 256, &cut) + (cut ? "..." : "");
        std::printf("  %-*s  %-*s  %s\n", static_cast<int>(kw), key.c_str(), static_cast<int>(tw),
                    type_text(kv.second).c_str(), value_text(kv.second).c_str());
    }

    if (!no_tensors) {
        size_t nw = 4, sw = 5;
        for (const tp::GGUFTensorInfo& t : r.tensors()) {
            nw = std::max(nw, t.name.size());
            sw = std::max(sw, shape_text(t.torch_shape()).size());
        }
        nw = std::min<size_t>(nw, 64);
        std::printf("tensors (%zu):\n", r.tensors().size());
        std::printf("  %-*s  %-5s  %-*s  %12s  %12s  %-6s  %s\n", static_cast<int>(nw), "name", "type",
                    static_cast<int>(sw), "shape", "bytes", "offset", "role", "kernel layout at load");
        for (const tp::GGUFTensorInfo& t : r.tensors()) {
            const std::string* k = kernel_layout(table, t.name);
            std::printf("  %-*s  %-5s  %-*s  %12zu  %12llu  %-6s  %s\n", static_cast<int>(nw), t.name.c_str(),
                        tp::ggml_type_name(t.type), static_cast<int>(sw), shape_text(t.torch_shape()).c_str(),
                        t.nbytes, static_cast<unsigned long long>(t.offset), role_text(table, t.name).c_str(),
                        k ? k->c_str() : "-");
        }
    }
    if (!table.checked) {
        std::printf("tensor table: not checked (%s)\n", table.why_not.c_str());
    } else {
        std::printf("tensor table: %zu tensors for this configuration; %zu absent optional, %zu missing required, %zu "
                    "not in the table\n",
                    table.expected, table.absent_optional.size(), table.missing_required.size(),
                    table.not_in_table.size());
        if (!no_tensors) {
            for (const auto& [name, what] : table.absent_optional)
                std::printf("  absent, optional: %s (the runtime uses: %s)\n", name.c_str(), what.c_str());
            for (const std::string& name : table.missing_required)
                std::printf("  missing, required: %s\n", name.c_str());
            for (const std::string& name : table.not_in_table) std::printf("  not in the table: %s\n", name.c_str());
        }
    }
    std::printf("totals: %zu tensors, %llu parameters, %llu bytes, %.3f bits per weight\n", r.tensors().size(),
                static_cast<unsigned long long>(params), static_cast<unsigned long long>(bytes), bpw);
    return 0;
}

static tp_cli::Command cmd("inspect", "show a GGUF file's metadata, tensors and size totals", &inspect_main);

}  // namespace
