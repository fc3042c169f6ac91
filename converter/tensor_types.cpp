#include "converter/tensor_types.h"

#include <fnmatch.h>

#include <cctype>

#include "base/error.h"
#include "runtime/tensor_table.h"

namespace tp {

std::string TensorTypeOverride::text() const { return pattern + "=" + ggml_type_name(type); }

const std::vector<std::string>& tensor_type_names() {
    static const std::vector<std::string> names = [] {
        std::vector<std::string> v;
        for (GGMLType t : {GGMLType::F32, GGMLType::F16, GGMLType::BF16, GGMLType::Q8_0, GGMLType::Q4_0})
            if (role_allows_type(TensorRole::Matrix, t)) v.push_back(ggml_type_name(t));
        return v;
    }();
    return names;
}

namespace {
std::string allowed_types() {
    std::string s;
    for (const auto& n : tensor_type_names()) s += (s.empty() ? "" : ", ") + n;
    return s;
}
}  // namespace

TensorTypeOverride parse_tensor_type_override(const std::string& arg) {
    const size_t eq = arg.rfind('=');
    if (eq == std::string::npos)
        fail("--tensor-type '", arg, "': expected PATTERN=TYPE, e.g. 't.blk.*=q8_0'");
    TensorTypeOverride o;
    o.pattern = arg.substr(0, eq);
    const std::string type = arg.substr(eq + 1);
    if (o.pattern.empty()) fail("--tensor-type '", arg, "': empty pattern before '='");
    for (char c : o.pattern)
        if (std::isspace(static_cast<unsigned char>(c)) || c == '=')
            fail("--tensor-type '", arg, "': pattern '", o.pattern, "' holds whitespace or '='");
    int depth = 0;
    for (char c : o.pattern) {
        if (c == '[') ++depth;
        if (c == ']' && depth > 0) --depth;
    }
    if (depth != 0) fail("--tensor-type '", arg, "': pattern '", o.pattern, "' has an unclosed '['");
    bool known = false;
    for (const auto& n : tensor_type_names()) known = known || n == type;
    if (!known) fail("--tensor-type '", arg, "': unknown type '", type, "' (allowed: ", allowed_types(), ")");
    o.type = ggml_type_from_name(type);
    return o;
}

bool glob_matches(const std::string& pattern, const std::string& name) {
    return ::fnmatch(pattern.c_str(), name.c_str(), 0) == 0;
}

const TensorTypeOverride* match_tensor_type(const std::vector<TensorTypeOverride>& overrides,
                                            const std::string& gguf_name) {
    for (const TensorTypeOverride& o : overrides)
        if (glob_matches(o.pattern, gguf_name)) return &o;
    return nullptr;
}

const std::vector<QuantPreset>& quant_presets() {
    using T = GGMLType;
    static const std::vector<QuantPreset> presets = {
        {"selector-safe",
         "what feeds the selector's votes at full precision (the vision tower and the image projection f32, the "
         "prompt's and proprio rows of the q8_0 word embedding exact through --embed-f32-rows), the text encoder, "
         "the action head and the context projection q8_0",
         T::Q8_0, T::Q8_0,
         {{"v.*", T::F32}}},
        {"selector-safe-q4",
         "as selector-safe, with the text encoder, the action head and the context projection q4_0",
         T::Q4_0, T::Q8_0,
         {{"v.*", T::F32}}},
    };
    return presets;
}

const QuantPreset& quant_preset(const std::string& name) {
    std::string names;
    for (const QuantPreset& p : quant_presets()) {
        if (name == p.name) return p;
        names += (names.empty() ? "" : ", ") + std::string(p.name);
    }
    fail("--preset '", name, "': no such preset (there are: ", names, ")");
}

}  // namespace tp
