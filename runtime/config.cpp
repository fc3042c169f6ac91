// ModelConfig: the flat configuration JSON of model-spec section 10.1 <-> struct <-> GGUF metadata.
// One table (kFields) lists every key once with its kind and member, so JSON parsing, JSON output, GGUF writing and
// GGUF reading can never disagree about the key set.
#include "runtime/config.h"

#include <cmath>
#include <limits>
#include <set>
#include <sstream>
#include <variant>

#include "base/error.h"
#include "formats/gguf.h"

namespace tp {
namespace {

using IntM = int ModelConfig::*;
using DblM = double ModelConfig::*;
using StrM = std::string ModelConfig::*;
using BoolM = bool ModelConfig::*;
using IntsM = std::vector<int> ModelConfig::*;
using BoolsM = std::vector<bool> ModelConfig::*;
using DblsM = std::vector<double> ModelConfig::*;
using Member = std::variant<IntM, DblM, StrM, BoolM, IntsM, BoolsM, DblsM>;

struct Field {
    const char* key;
    Member member;
    // Smallest allowed value for ints / list elements (impossible values are rejected at parse time).
    int min_int = 1;
};

const std::vector<Field>& fields() {
    static const std::vector<Field> f = {
        // vision
        {"davit_dims", &ModelConfig::davit_dims},
        {"davit_depths", &ModelConfig::davit_depths},
        {"davit_heads", &ModelConfig::davit_heads},
        {"davit_groups", &ModelConfig::davit_groups},
        {"window_size", &ModelConfig::window_size},
        {"patch_size", &ModelConfig::patch_size},
        {"patch_stride", &ModelConfig::patch_stride},
        {"patch_padding", &ModelConfig::patch_padding, 0},
        {"patch_prenorm", &ModelConfig::patch_prenorm},
        {"mlp_ratio", &ModelConfig::mlp_ratio},
        {"pos_embed_rows", &ModelConfig::pos_embed_rows},
        {"temporal_max", &ModelConfig::temporal_max},
        {"image_size", &ModelConfig::image_size},
        // text encoder
        {"text_d", &ModelConfig::text_d},
        {"text_layers", &ModelConfig::text_layers},
        {"text_heads", &ModelConfig::text_heads},
        {"text_ffn", &ModelConfig::text_ffn},
        {"vocab_rows", &ModelConfig::vocab_rows},
        {"max_positions", &ModelConfig::max_positions},
        {"pos_offset", &ModelConfig::pos_offset, 0},
        {"max_text_length", &ModelConfig::max_text_length},
        {"eps_ln", &ModelConfig::eps_ln},
        // action head
        {"dit_dim", &ModelConfig::dit_dim},
        {"dit_layers", &ModelConfig::dit_layers},
        {"dit_heads", &ModelConfig::dit_heads},
        {"dit_head_dim", &ModelConfig::dit_head_dim},
        {"dit_mlp_hidden", &ModelConfig::dit_mlp_hidden},
        {"lora_dim", &ModelConfig::lora_dim},
        {"freq_emb_size", &ModelConfig::freq_emb_size},
        {"query_seq_len", &ModelConfig::query_seq_len},
        {"rope_theta", &ModelConfig::rope_theta},
        {"act_window", &ModelConfig::act_window},
        {"action_dim", &ModelConfig::action_dim},
        {"action_type", &ModelConfig::action_type},
        {"n_action_spaces", &ModelConfig::n_action_spaces},
        {"num_sampling_steps", &ModelConfig::num_sampling_steps},
        {"frequency_value", &ModelConfig::frequency_value},
        {"eps_rms", &ModelConfig::eps_rms},
        // proprio
        {"d_q", &ModelConfig::d_q},
        {"proprio_mean", &ModelConfig::proprio_mean},
        {"proprio_std", &ModelConfig::proprio_std},
        {"q_min", &ModelConfig::q_min},
        {"q_max", &ModelConfig::q_max},
        {"n_bins", &ModelConfig::n_bins},
        {"vocab_V", &ModelConfig::vocab_V},
        // mode
        {"flower_mode", &ModelConfig::flower_mode},
    };
    return f;
}

// Keys that describe where a checkpoint came from; accepted and ignored (name is kept as ModelConfig::name).
bool is_informational(const std::string& k) {
    static const std::set<std::string> s = {"name", "seed", "n_tensors", "n_values", "batch", "lr"};
    return s.count(k) || k.rfind("train_", 0) == 0;
}

std::string type_of(const nlohmann::json& v) {
    if (v.is_boolean()) return "a boolean";
    if (v.is_number_integer() || v.is_number_unsigned()) return "an integer";
    if (v.is_number_float()) return "a number";
    if (v.is_string()) return "a string";
    if (v.is_array()) return "a list";
    if (v.is_object()) return "an object";
    if (v.is_null()) return "null";
    return "?";
}

std::string shorten(const nlohmann::json& v) {
    std::string s = v.dump();
    if (s.size() > 60) s = s.substr(0, 57) + "...";
    return s;
}

[[noreturn]] void type_error(const std::string& source, const std::string& key, const char* want,
                             const nlohmann::json& v) {
    fail("config ", source, ": key '", key, "' must be ", want, ", got ", type_of(v), " ", shorten(v));
}

int parse_int(const nlohmann::json& v, const std::string& source, const std::string& key, int min_value) {
    int64_t x = 0;
    if (v.is_number_integer() || v.is_number_unsigned()) {
        if (v.is_number_unsigned() && v.get<uint64_t>() > static_cast<uint64_t>(std::numeric_limits<int>::max()))
            fail("config ", source, ": key '", key, "' = ", shorten(v), " is out of range");
        x = v.get<int64_t>();
    } else if (v.is_number_float()) {
        // Python tools sometimes write 64.0 for an integer; accept integral floats only.
        double d = v.get<double>();
        if (!std::isfinite(d) || std::floor(d) != d || std::fabs(d) > 2147483647.0)
            type_error(source, key, "an integer", v);
        x = static_cast<int64_t>(d);
    } else {
        type_error(source, key, "an integer", v);
    }
    if (x < min_value || x > std::numeric_limits<int>::max())
        fail("config ", source, ": key '", key, "' = ", x, " is impossible (must be >= ", min_value, ")");
    return static_cast<int>(x);
}

double parse_double(const nlohmann::json& v, const std::string& source, const std::string& key) {
    if (!v.is_number()) type_error(source, key, "a number", v);
    double d = v.get<double>();
    if (!std::isfinite(d)) fail("config ", source, ": key '", key, "' is not finite");
    return d;
}

void check_positive(double d, const std::string& source, const std::string& key) {
    if (!(d > 0)) fail("config ", source, ": key '", key, "' = ", d, " is impossible (must be > 0)");
}

// Keys whose value must be strictly positive (scalars).
bool must_be_positive(const std::string& k) {
    return k == "mlp_ratio" || k == "eps_ln" || k == "eps_rms" || k == "rope_theta" || k == "frequency_value";
}

template <typename T>
std::string list_str(const std::vector<T>& v) {
    std::ostringstream os;
    os << "[";
    for (size_t i = 0; i < v.size(); ++i) os << (i ? "," : "") << v[i];
    os << "]";
    return os.str();
}

}  // namespace

ModelConfig ModelConfig::full() { return ModelConfig(); }

ModelConfig ModelConfig::tiny() {
    ModelConfig c;
    c.davit_dims = {16, 32, 64, 128};
    c.davit_depths = {1, 1, 2, 1};
    c.davit_heads = {1, 2, 4, 8};
    c.davit_groups = {1, 2, 4, 8};
    c.text_d = 64;
    c.text_layers = 2;
    c.text_heads = 4;
    c.text_ffn = 128;
    c.dit_dim = 64;
    c.dit_layers = 2;
    c.dit_heads = 4;
    c.dit_head_dim = 16;
    c.dit_mlp_hidden = 256;
    c.lora_dim = 16;
    c.name = "tiny";
    return c;
}

ModelConfig ModelConfig::from_json(const nlohmann::json& j, const std::string& source,
                                   std::vector<std::string>* warnings) {
    if (!j.is_object()) fail("config ", source, ": expected a JSON object, got ", type_of(j));
    ModelConfig c;
    std::set<std::string> known;
    for (const Field& f : fields()) known.insert(f.key);
    for (auto it = j.begin(); it != j.end(); ++it) {
        const std::string& k = it.key();
        if (known.count(k) || is_informational(k)) continue;
        if (warnings) warnings->push_back("config " + source + ": unknown key '" + k + "' ignored");
    }
    if (j.contains("name")) {
        const auto& v = j["name"];
        if (v.is_string()) c.name = v.get<std::string>();
        else if (!v.is_null()) c.name = v.dump();
    }
    for (const Field& f : fields()) {
        auto it = j.find(f.key);
        if (it == j.end()) continue;
        const nlohmann::json& v = *it;
        const std::string key = f.key;
        std::visit(
            [&](auto m) {
                using M = decltype(m);
                if constexpr (std::is_same_v<M, IntM>) {
                    c.*m = parse_int(v, source, key, f.min_int);
                } else if constexpr (std::is_same_v<M, DblM>) {
                    double d = parse_double(v, source, key);
                    if (must_be_positive(key)) check_positive(d, source, key);
                    c.*m = d;
                } else if constexpr (std::is_same_v<M, StrM>) {
                    if (!v.is_string()) type_error(source, key, "a string", v);
                    c.*m = v.get<std::string>();
                } else if constexpr (std::is_same_v<M, BoolM>) {
                    if (!v.is_boolean()) type_error(source, key, "a boolean (true/false)", v);
                    c.*m = v.get<bool>();
                } else if constexpr (std::is_same_v<M, IntsM>) {
                    if (!v.is_array()) type_error(source, key, "a list of integers", v);
                    std::vector<int> out;
                    for (size_t i = 0; i < v.size(); ++i)
                        out.push_back(parse_int(v[i], source, key + "[" + std::to_string(i) + "]", f.min_int));
                    c.*m = out;
                } else if constexpr (std::is_same_v<M, BoolsM>) {
                    if (!v.is_array()) type_error(source, key, "a list of booleans", v);
                    std::vector<bool> out;
                    for (size_t i = 0; i < v.size(); ++i) {
                        if (!v[i].is_boolean())
                            type_error(source, key + "[" + std::to_string(i) + "]", "a boolean", v[i]);
                        out.push_back(v[i].get<bool>());
                    }
                    c.*m = out;
                } else if constexpr (std::is_same_v<M, DblsM>) {
                    if (!v.is_array()) type_error(source, key, "a list of numbers", v);
                    std::vector<double> out;
                    for (size_t i = 0; i < v.size(); ++i)
                        out.push_back(parse_double(v[i], source, key + "[" + std::to_string(i) + "]"));
                    c.*m = out;
                }
            },
            f.member);
    }
    return c;
}

nlohmann::json ModelConfig::to_json() const {
    nlohmann::json j = nlohmann::json::object();
    if (!name.empty()) j["name"] = name;
    for (const Field& f : fields()) {
        std::visit(
            [&](auto m) {
                using M = decltype(m);
                if constexpr (std::is_same_v<M, BoolsM>) {
                    nlohmann::json a = nlohmann::json::array();
                    for (bool b : this->*m) a.push_back(static_cast<bool>(b));
                    j[f.key] = a;
                } else {
                    j[f.key] = this->*m;
                }
            },
            f.member);
    }
    return j;
}

void ModelConfig::write_gguf(GGUFWriter& w) const {
    for (const Field& f : fields()) {
        const std::string key = std::string("thinkproprio.") + f.key;
        std::visit(
            [&](auto m) {
                using M = decltype(m);
                if constexpr (std::is_same_v<M, IntM>) {
                    w.set(key, GGUFValue::i32(this->*m));
                } else if constexpr (std::is_same_v<M, DblM>) {
                    w.set(key, GGUFValue::f64(this->*m));
                } else if constexpr (std::is_same_v<M, StrM>) {
                    w.set(key, GGUFValue::str(this->*m));
                } else if constexpr (std::is_same_v<M, BoolM>) {
                    w.set(key, GGUFValue::boolean(this->*m));
                } else if constexpr (std::is_same_v<M, IntsM>) {
                    w.set(key, GGUFValue::arr_i32(std::vector<int32_t>((this->*m).begin(), (this->*m).end())));
                } else if constexpr (std::is_same_v<M, BoolsM>) {
                    std::vector<GGUFValue> items;
                    for (bool b : this->*m) items.push_back(GGUFValue::boolean(b));
                    w.set(key, GGUFValue::arr(GGUFType::BOOL, std::move(items)));
                } else if constexpr (std::is_same_v<M, DblsM>) {
                    std::vector<GGUFValue> items;
                    for (double d : this->*m) items.push_back(GGUFValue::f64(d));
                    w.set(key, GGUFValue::arr(GGUFType::FLOAT64, std::move(items)));
                }
            },
            f.member);
    }
}

ModelConfig ModelConfig::from_gguf(const GGUFReader& r) {
    ModelConfig c;
    const std::string& path = r.path();
    for (const Field& f : fields()) {
        const std::string key = std::string("thinkproprio.") + f.key;
        const GGUFValue* v = r.find(key);
        if (!v) fail("GGUF ", path, ": missing metadata key ", key);
        auto bad = [&](const char* want) {
            fail("GGUF ", path, ": metadata key ", key, " must be ", want, ", is ", gguf_type_name(v->type));
        };
        auto as_int = [&](const GGUFValue& x) -> int {
            int64_t i;
            if (x.type == GGUFType::UINT8 || x.type == GGUFType::UINT16 || x.type == GGUFType::UINT32 ||
                x.type == GGUFType::UINT64) {
                if (x.u > static_cast<uint64_t>(std::numeric_limits<int>::max())) bad("a 32-bit integer");
                i = static_cast<int64_t>(x.u);
            } else if (x.type == GGUFType::INT8 || x.type == GGUFType::INT16 || x.type == GGUFType::INT32 ||
                       x.type == GGUFType::INT64) {
                i = x.i;
            } else {
                bad("an integer");
            }
            if (i < f.min_int || i > std::numeric_limits<int>::max())
                fail("GGUF ", path, ": metadata key ", key, " = ", i, " is impossible");
            return static_cast<int>(i);
        };
        auto as_double = [&](const GGUFValue& x) -> double {
            if (x.type == GGUFType::FLOAT32 || x.type == GGUFType::FLOAT64) return x.f;
            if (x.is_integer()) return x.type == GGUFType::INT8 || x.type == GGUFType::INT16 ||
                                               x.type == GGUFType::INT32 || x.type == GGUFType::INT64
                                           ? static_cast<double>(x.i)
                                           : static_cast<double>(x.u);
            bad("a number");
            return 0.0;  // not reached: bad() throws
        };
        std::visit(
            [&](auto m) {
                using M = decltype(m);
                if constexpr (std::is_same_v<M, IntM>) {
                    c.*m = as_int(*v);
                } else if constexpr (std::is_same_v<M, DblM>) {
                    c.*m = as_double(*v);
                } else if constexpr (std::is_same_v<M, StrM>) {
                    if (v->type != GGUFType::STRING) bad("a string");
                    c.*m = v->s;
                } else if constexpr (std::is_same_v<M, BoolM>) {
                    if (v->type != GGUFType::BOOL) bad("a bool");
                    c.*m = v->u != 0;
                } else {
                    if (v->type != GGUFType::ARRAY) bad("an array");
                    if constexpr (std::is_same_v<M, IntsM>) {
                        std::vector<int> out;
                        for (const auto& x : v->array) out.push_back(as_int(x));
                        c.*m = out;
                    } else if constexpr (std::is_same_v<M, BoolsM>) {
                        std::vector<bool> out;
                        for (const auto& x : v->array) {
                            if (x.type != GGUFType::BOOL) bad("an array of bool");
                            out.push_back(x.u != 0);
                        }
                        c.*m = out;
                    } else if constexpr (std::is_same_v<M, DblsM>) {
                        std::vector<double> out;
                        for (const auto& x : v->array) out.push_back(as_double(x));
                        c.*m = out;
                    }
                }
            },
            f.member);
    }
    if (const GGUFValue* n = r.find("general.name"); n && n->type == GGUFType::STRING) c.name = n->s;
    c.validate(path);
    return c;
}

void ModelConfig::validate(const std::string& source) const {
    auto err = [&](const std::string& key, const std::string& what) {
        fail("config ", source, ": key '", key, "' ", what);
    };
    const size_t ns = davit_dims.size();
    if (ns != 4) err("davit_dims", "must list 4 stages, has " + std::to_string(ns) + " " + list_str(davit_dims));
    auto same_len = [&](const char* key, size_t n) {
        if (n != ns)
            err(key, "has " + std::to_string(n) + " entries but davit_dims has " + std::to_string(ns));
    };
    same_len("davit_depths", davit_depths.size());
    same_len("davit_heads", davit_heads.size());
    same_len("davit_groups", davit_groups.size());
    same_len("patch_size", patch_size.size());
    same_len("patch_stride", patch_stride.size());
    same_len("patch_padding", patch_padding.size());
    same_len("patch_prenorm", patch_prenorm.size());
    for (size_t s = 0; s < ns; ++s) {
        const std::string idx = "[" + std::to_string(s) + "]";
        if (davit_dims[s] <= 0) err("davit_dims", idx + " must be > 0");
        if (davit_heads[s] <= 0 || davit_dims[s] % davit_heads[s] != 0)
            err("davit_heads", idx + " = " + std::to_string(davit_heads[s]) + " does not divide davit_dims" + idx +
                                   " = " + std::to_string(davit_dims[s]));
        if (davit_groups[s] <= 0 || davit_dims[s] % davit_groups[s] != 0)
            err("davit_groups", idx + " = " + std::to_string(davit_groups[s]) + " does not divide davit_dims" +
                                    idx + " = " + std::to_string(davit_dims[s]));
        if (davit_depths[s] < 0) err("davit_depths", idx + " must be >= 0");
        if (patch_size[s] <= 0) err("patch_size", idx + " must be > 0");
        if (patch_stride[s] <= 0) err("patch_stride", idx + " must be > 0");
        if (patch_padding[s] < 0) err("patch_padding", idx + " must be >= 0");
    }
    if (!(mlp_ratio > 0)) err("mlp_ratio", "must be > 0");
    if (vision_dim() % 2 != 0)
        err("davit_dims", "last stage width " + std::to_string(vision_dim()) + " must be even (2-D position table)");
    if (window_size <= 0) err("window_size", "must be > 0");
    if (pos_embed_rows <= 0) err("pos_embed_rows", "must be > 0");
    if (temporal_max <= 0) err("temporal_max", "must be > 0");
    if (image_size <= 0) err("image_size", "must be > 0");

    if (text_d <= 0) err("text_d", "must be > 0");
    if (text_heads <= 0 || text_d % text_heads != 0)
        err("text_heads", "= " + std::to_string(text_heads) + " does not divide text_d = " + std::to_string(text_d));
    if (text_layers < 0) err("text_layers", "must be >= 0");
    if (text_ffn <= 0) err("text_ffn", "must be > 0");
    if (max_positions <= 0) err("max_positions", "must be > 0");
    if (pos_offset < 0) err("pos_offset", "must be >= 0");
    if (max_text_length < 2) err("max_text_length", "must be >= 2 (<s> and </s>)");
    if (!(eps_ln > 0)) err("eps_ln", "must be > 0");

    if (dit_dim <= 0) err("dit_dim", "must be > 0");
    if (dit_heads <= 0) err("dit_heads", "must be > 0");
    if (dit_head_dim <= 0 || dit_head_dim % 2 != 0)
        err("dit_head_dim", "= " + std::to_string(dit_head_dim) + " must be a positive even number (RoPE halves)");
    if (dit_heads * dit_head_dim != dit_dim)
        err("dit_heads", "x dit_head_dim = " + std::to_string(dit_heads) + " x " + std::to_string(dit_head_dim) +
                             " does not equal dit_dim = " + std::to_string(dit_dim));
    if (dit_layers < 0) err("dit_layers", "must be >= 0");
    if (dit_mlp_hidden <= 0) err("dit_mlp_hidden", "must be > 0");
    if (lora_dim <= 0) err("lora_dim", "must be > 0");
    if (freq_emb_size <= 0 || freq_emb_size % 2 != 0)
        err("freq_emb_size", "= " + std::to_string(freq_emb_size) + " must be a positive even number");
    if (act_window <= 0) err("act_window", "must be > 0");
    if (query_seq_len < act_window)
        err("query_seq_len", "= " + std::to_string(query_seq_len) + " is smaller than act_window = " +
                                 std::to_string(act_window) + " (RoPE table too short)");
    if (!(rope_theta > 0)) err("rope_theta", "must be > 0");
    if (action_dim <= 0) err("action_dim", "must be > 0");
    static const std::set<std::string> spaces = {"joint_single", "eef_delta", "bimanual_nav"};
    if (!spaces.count(action_type))
        err("action_type", "= '" + action_type + "' is not one of joint_single, eef_delta, bimanual_nav");
    if (n_action_spaces <= 0) err("n_action_spaces", "must be > 0");
    if (num_sampling_steps <= 0) err("num_sampling_steps", "must be > 0");
    if (!(eps_rms > 0)) err("eps_rms", "must be > 0");

    if (d_q <= 0) err("d_q", "must be > 0");
    if (static_cast<int>(proprio_mean.size()) != d_q)
        err("proprio_mean", "has " + std::to_string(proprio_mean.size()) + " entries but d_q = " +
                                std::to_string(d_q));
    if (static_cast<int>(proprio_std.size()) != d_q)
        err("proprio_std", "has " + std::to_string(proprio_std.size()) + " entries but d_q = " +
                               std::to_string(d_q));
    for (size_t i = 0; i < proprio_mean.size(); ++i)
        if (!std::isfinite(proprio_mean[i])) err("proprio_mean", "[" + std::to_string(i) + "] is not finite");
    for (size_t i = 0; i < proprio_std.size(); ++i)
        if (!std::isfinite(proprio_std[i]) || !(proprio_std[i] > 0))
            err("proprio_std", "[" + std::to_string(i) + "] = " + std::to_string(proprio_std[i]) +
                                   " must be finite and > 0");
    if (!(q_min < q_max))
        err("q_min", "= " + std::to_string(q_min) + " must be smaller than q_max = " + std::to_string(q_max));
    if (n_bins < 2) err("n_bins", "must be >= 2");
    if (vocab_V < n_bins)
        err("vocab_V", "= " + std::to_string(vocab_V) + " is smaller than n_bins = " + std::to_string(n_bins));
    if (vocab_V > vocab_rows)
        err("vocab_V", "= " + std::to_string(vocab_V) + " exceeds vocab_rows = " + std::to_string(vocab_rows));
}

}  // namespace tp
