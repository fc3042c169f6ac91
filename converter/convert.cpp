#include "converter/convert.h"

#include <sys/mman.h>
#include <sys/resource.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <mutex>
#include <set>
#include <sstream>
#include <thread>

#include "base/error.h"
#include "converter/name_table.h"
#include "converter/output_check.h"
#include "converter/precompute.h"
#include "converter/tokenizer_import.h"
#include "formats/checkpoint.h"
#include "formats/gguf.h"
#include "kernels/kernels.h"
#include "runtime/prompt.h"
#include "runtime/tokenizer.h"
#include "shield/motion.h"

namespace tp {

GGMLType convert_type_from_name(const std::string& name) { return ggml_type_from_name(name); }

void apply_quant_preset(ConvertOptions& opt, const std::string& name, bool type_given, bool embed_type_given) {
    const QuantPreset& p = quant_preset(name);
    opt.preset = p.name;
    if (!type_given) opt.type = p.type;
    if (!embed_type_given) opt.embed_type = p.embed_type;
    for (const auto& [pattern, type] : p.overrides) opt.tensor_types.push_back({pattern, type, true});
}

namespace {

const char* kPromptTemplate =
    "Agent Type: 1-arm Franka Panda, Action Space: Delta End-Effector,  Task Instruction: {instruction}";


template <typename T>
std::string join(const std::vector<T>& v, const char* sep, size_t max_items = 10) {
    std::ostringstream os;
    for (size_t i = 0; i < v.size() && i < max_items; ++i) os << (i ? sep : "") << v[i];
    if (v.size() > max_items) os << sep << "... (" << v.size() - max_items << " more)";
    return os.str();
}

bool file_exists(const std::string& p) {
    struct stat st {};
    return ::stat(p.c_str(), &st) == 0 && S_ISREG(st.st_mode);
}

nlohmann::json read_json_file(const std::string& path, const char* what) {
    std::ifstream f(path, std::ios::binary);
    if (!f) fail(what, " ", path, ": cannot open");
    std::stringstream ss;
    ss << f.rdbuf();
    try {
        return nlohmann::json::parse(ss.str());
    } catch (const std::exception& e) {
        fail(what, " ", path, ": bad JSON: ", e.what());
    }
}

std::vector<std::pair<std::string, std::string>> read_map_file(const std::string& path) {
    std::ifstream f(path);
    if (!f) fail("--map ", path, ": cannot open");
    std::vector<std::pair<std::string, std::string>> out;
    std::string line;
    int lineno = 0;
    while (std::getline(f, line)) {
        ++lineno;
        if (auto h = line.find('#'); h != std::string::npos) line = line.substr(0, h);
        std::istringstream is(line);
        std::string a, b, extra;
        if (!(is >> a)) continue;
        if (!(is >> b) || (is >> extra))
            fail("--map ", path, ":", lineno, ": expected 'old_name new_name', got '", line, "'");
        out.emplace_back(a, b);
    }
    return out;
}

// Drops the pages of a tensor from this process's resident set (the mapping is read-only and private; the kernel
// re-reads them on the next access), so streaming a large checkpoint does not grow RSS to the checkpoint's size.
// Only done for data that lies inside one of the checkpoint's mappings (never for heap memory).
void release_pages(const SourceTensor& t, const Checkpoint& ck) {
    if (!t.data || t.storage_bytes == 0) return;
    const size_t used = t.is_contiguous() ? static_cast<size_t>(t.numel()) * dtype_size(t.dtype) : t.storage_bytes;
    const uint8_t* lo = t.data;
    const uint8_t* hi = t.data + std::min(used, t.storage_bytes);
    for (const auto& mf : ck.files) {
        if (!mf || lo < mf->data() || hi > mf->data() + mf->size()) continue;
        const uintptr_t page = static_cast<uintptr_t>(::sysconf(_SC_PAGESIZE));
        const uintptr_t b = reinterpret_cast<uintptr_t>(lo) & ~(page - 1);
        const uintptr_t e = (reinterpret_cast<uintptr_t>(hi) + page - 1) & ~(page - 1);
        if (e > b) ::madvise(reinterpret_cast<void*>(b), e - b, MADV_DONTNEED);
        return;
    }
}

bool is_float_dtype(DType t) { return t == DType::F32 || t == DType::F16 || t == DType::BF16 || t == DType::F64; }

// One tensor to write.
struct Plan {
    const ExpectedTensor* e = nullptr;
    const SourceTensor* src = nullptr;
    std::string source_key;           // as named in the file
    GGMLType type = GGMLType::F32;
    std::vector<int64_t> out_shape;   // PyTorch order as stored (after the transpose)
    bool transpose = false;
    std::string fallback;
    double rel_rmse = 0.0, rel_max = 0.0;
};

// f32 values of a source tensor in the file's layout.
std::vector<float> load_values(const Plan& p, const std::string& file, const Checkpoint& ck) {
    const SourceTensor& t = *p.src;
    std::vector<float> v(static_cast<size_t>(t.numel()));
    try {
        t.to_f32(v.data());
    } catch (const Error& e) {
        fail(file, ": tensor ", p.source_key, ": ", e.what());
    }
    release_pages(t, ck);
    if (p.transpose) {
        const int64_t r = t.shape[0], c = t.shape[1];
        std::vector<float> tr(v.size());
        for (int64_t i = 0; i < r; ++i)
            for (int64_t k = 0; k < c; ++k) tr[static_cast<size_t>(k * r + i)] = v[static_cast<size_t>(i * c + k)];
        v.swap(tr);
    }
    return v;
}

// Conversion error of one tensor, relative to its RMS; also checks that every value is finite.
void measure(Plan& p, const std::string& file, const Checkpoint& ck) {
    std::vector<float> v = load_values(p, file, ck);
    double ss = 0.0;
    for (size_t i = 0; i < v.size(); ++i) {
        if (!std::isfinite(v[i]))
            fail(file, ": tensor ", p.source_key, " has a non-finite value (", v[i], ") at flat index ", i);
        ss += static_cast<double>(v[i]) * v[i];
    }
    if (p.type == GGMLType::F32 || v.empty()) return;
    const int64_t ne0 = p.out_shape.back();
    const int64_t rows = static_cast<int64_t>(v.size()) / ne0;
    const int64_t chunk_rows = std::max<int64_t>(1, (1 << 20) / ne0);
    std::vector<uint8_t> q(ggml_row_size(p.type, ne0) * static_cast<size_t>(std::min(rows, chunk_rows)));
    std::vector<float> d(static_cast<size_t>(ne0 * std::min(rows, chunk_rows)));
    double es = 0.0, emax = 0.0;
    for (int64_t r0 = 0; r0 < rows; r0 += chunk_rows) {
        const int64_t nr = std::min(chunk_rows, rows - r0);
        const float* src = v.data() + r0 * ne0;
        quantize_row_ref(p.type, src, q.data(), nr * ne0);
        dequantize_row_ref(p.type, q.data(), d.data(), nr * ne0);
        for (int64_t i = 0; i < nr * ne0; ++i) {
            const double e = std::fabs(static_cast<double>(d[i]) - src[i]);
            es += e * e;
            emax = std::max(emax, e);
        }
    }
    const double n = static_cast<double>(v.size());
    const double rms = std::sqrt(ss / n);
    const double rmse = std::sqrt(es / n);
    if (rms > 0) {
        p.rel_rmse = rmse / rms;
        p.rel_max = emax / rms;
    } else {
        p.rel_rmse = rmse > 0 ? INFINITY : 0.0;
        p.rel_max = emax > 0 ? INFINITY : 0.0;
    }
}

class Progress {
public:
    Progress(bool on, const char* label) : on_(on), label_(label) {}
    void update(size_t i, size_t n) {
        if (!on_ || n == 0) return;
        const int width = 30;
        const int percent = static_cast<int>(100.0 * static_cast<double>(i) / n);
        if (percent == last_ && i != n) return;  // redraw only when the figure changes
        last_ = percent;
        int filled = static_cast<int>(static_cast<double>(i) / n * width);
        std::fprintf(stderr, "\r%-10s [%.*s%*s] %zu/%zu", label_, filled, "##############################",
                     width - filled, "", i, n);
        if (i == n) std::fprintf(stderr, "\n");
        std::fflush(stderr);
    }

private:
    bool on_;
    const char* label_;
    int last_ = -1;
};

double peak_rss_mib() {
    struct rusage ru {};
    getrusage(RUSAGE_SELF, &ru);
    return ru.ru_maxrss / 1024.0;
}

uint32_t file_type_of(GGMLType t) {  // ggml's llama_ftype "mostly X"
    switch (t) {
        case GGMLType::F32: return 0;
        case GGMLType::F16: return 1;
        case GGMLType::Q4_0: return 2;
        case GGMLType::Q8_0: return 7;
        case GGMLType::BF16: return 32;
        default: return 0;
    }
}


// Where the run's messages go: warnings are also kept in the report.
class Log {
public:
    Log(std::FILE* f, bool quiet, ConvertReport& rep) : f_(quiet ? nullptr : f), rep_(rep) {}
    template <typename... Args>
    void say(const char* fmt, Args... args) {
        if (f_) std::fprintf(f_, fmt, args...);
    }
    void warn(const std::string& w) {
        rep_.warnings.push_back(w);
        if (f_) std::fprintf(f_, "warning: %s\n", w.c_str());
    }

private:
    std::FILE* f_;
    ConvertReport& rep_;
};

// The source tensors under their canonical names (steps 1 and 2). Points into `ck` / `ema_named`.
struct SourceTensors {
    std::unique_ptr<Checkpoint> ck;
    std::vector<SourceTensor> ema_named;                  // --ema: the EMA weights under their state-dict names
    std::map<std::string, const SourceTensor*> by_canon;  // canonical key -> tensor
    std::map<std::string, std::string> original_of;       // canonical key -> the key as the file names it
};

// Step 1b: callbacks.EMA.ema_weights is a list in state-dict order (spec 5); each entry takes its state-dict name.
std::vector<SourceTensor> ema_weights_by_state_dict_order(const Checkpoint& ck, const std::string& file) {
    if (ck.ema_weights.empty()) fail(file, ": --ema given but the checkpoint has no callbacks.EMA.ema_weights");
    if (ck.ema_weights.size() != ck.tensors.size())
        fail(file, ": callbacks.EMA.ema_weights has ", ck.ema_weights.size(), " tensors but the state dict has ",
             ck.tensors.size(), " (EMA weights are mapped to state-dict keys by order)");
    std::vector<SourceTensor> named;
    for (size_t i = 0; i < ck.tensors.size(); ++i) {
        const SourceTensor& s = ck.tensors[i];
        SourceTensor e = ck.ema_weights[i];
        if (e.shape != s.shape)
            fail(file, ": ema_weights[", i, "] has shape ", shape_string(e.shape), " but state-dict entry ", i, " (",
                 s.name, ") has shape ", shape_string(s.shape));
        e.name = s.name;
        named.push_back(std::move(e));
    }
    return named;
}

// Steps 1 and 2: open the checkpoint, pick the state dict or the EMA weights, apply --map then the historical
// spellings.
void read_source_tensors(const ConvertOptions& opt, Log& log, SourceTensors& out) {
    const std::string& file = opt.input;
    OpenOptions open_opt;
    open_opt.allow_unknown_pickle_globals = opt.allow_unknown_pickle_globals;
    out.ck = open_checkpoint(file, open_opt);
    for (const std::string& w : out.ck->warnings) log.warn(file + ": " + w);
    const std::vector<SourceTensor>* tensors = &out.ck->tensors;
    if (opt.ema) {
        out.ema_named = ema_weights_by_state_dict_order(*out.ck, file);
        tensors = &out.ema_named;
    }

    std::map<std::string, std::string> renames;
    if (!opt.map_path.empty())
        for (auto& [a, b] : read_map_file(opt.map_path)) renames[a] = b;
    for (const SourceTensor& t : *tensors) {
        std::string k = t.name;
        if (auto it = renames.find(k); it != renames.end()) k = it->second;
        k = canonical_source_name(k);
        if (auto it = out.original_of.find(k); it != out.original_of.end())
            fail(file, ": tensors ", it->second, " and ", t.name, " both map to ", k);
        out.by_canon[k] = &t;
        out.original_of[k] = t.name;
    }
}

// The configuration and where it came from (step 3).
struct ResolvedConfig {
    ModelConfig cfg;
    nlohmann::json json = nlohmann::json::object();  // as read (empty when none was found): which keys were given
    bool from_file = false;                          // false: none found, the built-in defaults
    std::string source;                              // for messages; also ConvertReport::config_source
};

// Step 3a: --config FILE > <checkpoint>.config.json > safetensors __metadata__.config > Lightning hyper_parameters
// > the built-in defaults.
ResolvedConfig read_config(const ConvertOptions& opt, const Checkpoint& ck, Log& log) {
    const std::string& file = opt.input;
    const std::string sidecar = file + ".config.json";
    ResolvedConfig rc;
    if (!opt.config_path.empty()) {
        rc.json = read_json_file(opt.config_path, "config");
        rc.source = opt.config_path;
        rc.from_file = true;
    } else if (file_exists(sidecar)) {
        rc.json = read_json_file(sidecar, "config");
        rc.source = sidecar;
        rc.from_file = true;
    } else if (ck.config) {
        rc.json = *ck.config;
        rc.source = file + (ck.format == "safetensors" ? " __metadata__.config" : " hyper_parameters");
        rc.from_file = true;
    }
    if (!rc.from_file) {
        rc.source = "defaults (Florence-2-large / FLOWER)";
        log.say("config: none found (no --config, no %s, no %s); using the Florence-2-large / FLOWER defaults\n",
                sidecar.c_str(), ck.format == "safetensors" ? "__metadata__.config" : "hyper_parameters");
        return rc;
    }
    std::vector<std::string> warnings;
    rc.cfg = ModelConfig::from_json(rc.json, rc.source, &warnings);
    for (auto& w : warnings) log.warn(w);
    std::vector<std::string> info;  // training bookkeeping a config may carry; reported, never used
    if (rc.json.is_object())
        for (auto it = rc.json.begin(); it != rc.json.end(); ++it) {
            const std::string& k = it.key();
            if (k == "seed" || k == "n_tensors" || k == "n_values" || k == "batch" || k == "lr" ||
                k.rfind("train_", 0) == 0)
                info.push_back(k + "=" + it.value().dump());
        }
    log.say("config: %s\n", rc.source.c_str());
    if (!info.empty()) log.say("config: informational keys (ignored): %s\n", join(info, " ", 100).c_str());
    return rc;
}

// Step 3b: --stats FILE overrides the proprio statistics (and gives d_q when the config does not).
void merge_stats(const std::string& stats_path, ResolvedConfig& rc, Log& log) {
    nlohmann::json sj = read_json_file(stats_path, "stats");
    if (!sj.is_object()) fail("stats ", stats_path, ": expected a JSON object");
    static const std::set<std::string> allowed = {"proprio_mean", "proprio_std", "q_min", "q_max", "n_bins",
                                                  "vocab_V"};
    for (auto it = sj.begin(); it != sj.end(); ++it)
        if (!allowed.count(it.key())) log.warn("stats " + stats_path + ": unknown key '" + it.key() + "' ignored");
    for (const char* k : {"proprio_mean", "proprio_std"})
        if (!sj.contains(k)) fail("stats ", stats_path, ": missing key '", k, "'");
    nlohmann::json merged = rc.cfg.to_json();
    for (auto it = sj.begin(); it != sj.end(); ++it)
        if (allowed.count(it.key())) merged[it.key()] = it.value();
    const size_t n = sj["proprio_mean"].is_array() ? sj["proprio_mean"].size() : 0;
    if (rc.json.contains("d_q")) {
        if (static_cast<int>(n) != rc.cfg.d_q)
            fail("stats ", stats_path, ": proprio_mean has ", n, " entries but config key d_q = ", rc.cfg.d_q, " (",
                 rc.source, ")");
    } else {
        merged["d_q"] = n;
    }
    const std::string name = rc.cfg.name;
    rc.cfg = ModelConfig::from_json(merged, "stats " + stats_path, nullptr);
    rc.cfg.name = name;
}

// Step 3c: ThinkProprio iff the checkpoint has selector tensors; a config that says otherwise is an error.
void detect_mode(const SourceTensors& src, const std::string& file, ResolvedConfig& rc) {
    std::vector<std::string> selector_keys;
    for (auto& [k, t] : src.by_canon)
        if (k.rfind("selector.", 0) == 0) selector_keys.push_back(k);
    const bool has_ctx = src.by_canon.count("selector.ctx_proj.weight") > 0;
    if (rc.json.contains("flower_mode")) {
        if (rc.cfg.flower_mode && !selector_keys.empty())
            fail("config ", rc.source, ": key 'flower_mode' = true contradicts tensor ",
                 src.original_of.at(selector_keys.front()), " in ", file,
                 " (a ThinkProprio checkpoint has selector tensors)");
        if (!rc.cfg.flower_mode && !has_ctx)
            fail("config ", rc.source, ": key 'flower_mode' = false (ThinkProprio) but tensor "
                 "selector.ctx_proj.weight is missing from ", file);
    } else {
        rc.cfg.flower_mode = selector_keys.empty();
    }
}

// The source tensor chosen for each expected tensor (step 4), index for index with NameTable::expected().
struct Assignment {
    std::vector<const SourceTensor*> tensor;  // null: absent
    std::vector<std::string> key;             // as the file names it
};

// Step 4a: every source key is mapped, a tied alias, dropped, out of the config's range (an error) or unknown (an
// error unless --allow-unknown); then every required tensor must have a source.
Assignment classify_source_keys(const NameTable& table, const SourceTensors& src, const ConvertOptions& opt,
                                const ResolvedConfig& rc, Log& log, ConvertReport& rep) {
    const std::string& file = opt.input;
    const auto& expected = table.expected();
    Assignment as;
    as.tensor.assign(expected.size(), nullptr);
    as.key.assign(expected.size(), std::string());
    std::vector<std::string> unknown, out_of_range;
    std::vector<std::pair<int, std::pair<std::string, const SourceTensor*>>> alias_candidates;
    for (auto& [k, t] : src.by_canon) {
        const std::string& original = src.original_of.at(k);
        NameMatch m = table.classify(k);
        switch (m.kind) {
            case NameMatch::Mapped:
                as.tensor[m.expected_index] = t;
                as.key[m.expected_index] = original;
                break;
            case NameMatch::Alias:
                alias_candidates.push_back({m.expected_index, {m.group, t}});
                break;
            case NameMatch::Dropped:
                rep.dropped.push_back(original);
                rep.dropped_groups[m.group]++;
                break;
            case NameMatch::OutOfRange:
                out_of_range.push_back(original + " (" + m.detail + ")");
                break;
            case NameMatch::Unknown:
                unknown.push_back(original);
                break;
        }
    }
    if (!out_of_range.empty())
        fail(file, ": tensor ", out_of_range.front(), " contradicts the config (", rc.source, ")",
             out_of_range.size() > 1 ? "; also " + join(std::vector<std::string>(out_of_range.begin() + 1,
                                                                                out_of_range.end()), ", ", 5)
                                     : std::string());
    // A tied alias stands in for its canonical tensor only when that is absent.
    for (auto& [idx, group_and_tensor] : alias_candidates) {
        const auto& [group, t] = group_and_tensor;
        if (!as.tensor[idx]) {
            as.tensor[idx] = t;
            as.key[idx] = t->name;
            log.say("note: using %s as %s (tied alias)\n", t->name.c_str(), expected[idx].source.c_str());
        } else {
            rep.dropped.push_back(t->name);
            rep.dropped_groups[group]++;
            const SourceTensor* c = as.tensor[idx];
            if (c->dtype == t->dtype && c->shape == t->shape && c->is_contiguous() && t->is_contiguous() &&
                std::memcmp(c->data, t->data, static_cast<size_t>(c->numel()) * dtype_size(c->dtype)) != 0)
                log.warn(file + ": tied alias " + t->name + " differs from " + as.key[idx] + "; using the latter");
        }
    }
    if (!unknown.empty()) {
        std::string msg = std::to_string(unknown.size()) + " source tensor(s) neither mapped nor known to be unused: " +
                          join(unknown, ", ");
        if (!opt.allow_unknown)
            fail(file, ": ", msg, " (a wrong or newer checkpoint? rename with --map FILE, or drop them with "
                 "--allow-unknown)");
        log.warn(file + ": " + msg + "; dropped (--allow-unknown)");
        for (auto& k : unknown) {
            rep.dropped.push_back(k);
            rep.dropped_groups["unknown (--allow-unknown)"]++;
        }
    }
    std::vector<std::string> missing;
    for (size_t i = 0; i < expected.size(); ++i)
        if (!as.tensor[i] && expected[i].required)
            missing.push_back(expected[i].source + " (" + expected[i].gguf + ")");
    if (!missing.empty())
        fail(file, ": missing required tensor ", join(missing, ", "),
             rc.from_file ? " (config " + rc.source + ")"
                          : std::string(" (no configuration found, so the full-size defaults were assumed; pass "
                                        "--config FILE.json)"));
    return as;
}

// Step 4b: a source tensor's dtype and shape against what the config expects; the error names the config key a
// wrong dim comes from.
void check_source_tensor(const SourceTensor& t, const ExpectedTensor& e, const std::string& key,
                         const std::string& file, const std::string& config_source) {
    if (!is_float_dtype(t.dtype))
        fail(file, ": tensor ", key, " has dtype ", dtype_name(t.dtype), "; expected F32, F16, BF16 or F64");
    if (t.shape == e.shape) return;
    std::string why;
    if (t.shape.size() != e.shape.size()) {
        why = std::to_string(t.shape.size()) + " dims instead of " + std::to_string(e.shape.size());
    } else {
        for (size_t d = 0; d < e.shape.size(); ++d)
            if (t.shape[d] != e.shape[d]) {
                why = "dim " + std::to_string(d) + " is " + std::to_string(t.shape[d]) + " but " +
                      (e.dim_from[d].empty() ? std::string("the layout") : "config " + e.dim_from[d]) + " gives " +
                      std::to_string(e.shape[d]);
                break;
            }
    }
    fail(file, ": tensor ", key, " has shape ", shape_string(t.shape), ", expected ", shape_string(e.shape), ": ", why,
         " (config ", config_source, ")");
}

// Step 4c: one Plan per present tensor, in table order: layout (transposed or not) and storage type. Matrices get
// --type, the word embedding --embed-type, everything else f32; a block type whose block does not divide the row
// falls back to f16.
std::vector<Plan> plan_tensors(const NameTable& table, const Assignment& as, const ConvertOptions& opt,
                               const std::string& config_source) {
    const auto& expected = table.expected();
    std::vector<Plan> plans;
    std::vector<int> matched(opt.tensor_types.size(), 0), matched_f32_only(opt.tensor_types.size(), 0);
    for (size_t i = 0; i < expected.size(); ++i) {
        if (!as.tensor[i]) continue;
        const ExpectedTensor& e = expected[i];
        const SourceTensor& t = *as.tensor[i];
        check_source_tensor(t, e, as.key[i], opt.input, config_source);
        Plan p;
        p.e = &e;
        p.src = &t;
        p.source_key = as.key[i];
        p.transpose = (e.rule->flags & kTranspose) != 0;
        p.out_shape = t.shape;
        if (p.transpose) std::swap(p.out_shape[0], p.out_shape[1]);
        switch (e.rule->role) {
            case TensorRole::Matrix: p.type = opt.type; break;
            case TensorRole::Embed: p.type = opt.embed_type; break;
            default: p.type = GGMLType::F32; break;
        }
        if (e.rule->role == TensorRole::Matrix || e.rule->role == TensorRole::Embed) {
            if (const TensorTypeOverride* o = match_tensor_type(opt.tensor_types, e.gguf)) {
                p.type = o->type;
                ++matched[static_cast<size_t>(o - opt.tensor_types.data())];
            }
        } else {
            for (size_t k = 0; k < opt.tensor_types.size(); ++k)
                if (glob_matches(opt.tensor_types[k].pattern, e.gguf)) ++matched_f32_only[k];
        }
        const GGMLTypeInfo* ti = ggml_type_info(static_cast<uint32_t>(p.type));
        if (ti && ti->block_size > 1 && p.out_shape.back() % ti->block_size != 0) {
            p.fallback = "row length " + std::to_string(p.out_shape.back()) + " is not a multiple of " +
                         std::to_string(ti->block_size) + ": stored as f16 instead of " + ti->name;
            p.type = GGMLType::F16;
        }
        plans.push_back(std::move(p));
    }
    for (size_t k = 0; k < opt.tensor_types.size(); ++k) {
        const TensorTypeOverride& o = opt.tensor_types[k];
        if (matched[k] || o.from_preset) continue;
        bool shadowed = false;  // it matches matrices, but an earlier pattern matched each of them first
        for (const Plan& p : plans)
            shadowed = shadowed || ((p.e->rule->role == TensorRole::Matrix || p.e->rule->role == TensorRole::Embed) &&
                                    glob_matches(o.pattern, p.e->gguf));
        if (shadowed)
            fail("--tensor-type '", o.text(), "': every matrix pattern '", o.pattern,
                 "' matches is taken by an earlier pattern (the first match wins)");
        if (matched_f32_only[k])
            fail("--tensor-type '", o.text(), "': pattern '", o.pattern, "' matches only tensors that are always "
                 "stored as f32 (vectors, convolutions, tables: ", matched_f32_only[k], " of them); types apply to "
                 "matrices and the word embedding");
        fail("--tensor-type '", o.text(), "': pattern '", o.pattern, "' matches no tensor of ", opt.input,
             " (names as in `thinkproprio inspect`, e.g. t.blk.0.attn_q.weight; docs/gguf-layout.md)");
    }
    return plans;
}

// Step 5a: measure() every plan, tensors spread dynamically over up to 4 threads of a ThreadPool (each result
// depends only on its tensor, so the order does not matter). The first failure stops the others.
void measure_all(std::vector<Plan>& plans, const std::string& file, const Checkpoint& ck, bool progress) {
    Progress bar(progress, "measuring");
    std::atomic<size_t> next{0}, done{0};
    std::atomic<bool> failed{false};
    std::mutex bar_mu;
    const int n_threads = static_cast<int>(std::max(1u, std::min(4u, std::thread::hardware_concurrency())));
    ThreadPool pool(n_threads);
    pool.parallel_for(n_threads, [&](int64_t, int64_t, int) {
        for (size_t i = next.fetch_add(1); i < plans.size() && !failed; i = next.fetch_add(1)) {
            try {
                measure(plans[i], file, ck);
            } catch (...) {
                failed = true;
                throw;  // parallel_for re-throws it once every worker has returned
            }
            std::lock_guard<std::mutex> lk(bar_mu);
            bar.update(done.fetch_add(1) + 1, plans.size());
        }
    });
}

// --tokenizer, else tokenizer.json beside the checkpoint.
std::string find_tokenizer(const ConvertOptions& opt) {
    if (!opt.tokenizer_path.empty()) {
        if (!file_exists(opt.tokenizer_path))
            fail("tokenizer ", opt.tokenizer_path, ": no such file (from --tokenizer)");
        return opt.tokenizer_path;
    }
    std::filesystem::path beside = std::filesystem::path(opt.input).parent_path() / "tokenizer.json";
    if (!file_exists(beside.string()))
        fail("tokenizer: none given and no tokenizer.json beside the checkpoint (looked for --tokenizer, then ",
             beside.string(), "); pass --tokenizer PATH/tokenizer.json (Florence-2-large's)");
    return beside.string();
}

int64_t flow_token_id(const TokenizerData& tok, const std::string& tok_path) {
    int64_t flow_id = -1;
    for (size_t i = 0; i < tok.tokens.size(); ++i)
        if (tok.tokens[i] == "<Flow>") flow_id = static_cast<int64_t>(i);
    if (flow_id < 0) fail("tokenizer ", tok_path, ": no <Flow> token after import");
    return flow_id;
}

// Step 5b: the file's metadata (docs/gguf-layout.md): general.*, the config, the motion model, the prompt, the
// source, the dropped keys, the per-tensor conversion errors and the tokenizer.
void write_metadata(GGUFWriter& w, const ConvertOptions& opt, const Checkpoint& ck, const ModelConfig& cfg,
                    const shield::MotionParams& motion, const TokenizerData& tok, int64_t flow_id,
                    const std::vector<Plan>& plans, const std::vector<std::string>& dropped) {
    const std::string& file = opt.input;
    const std::string stem = std::filesystem::path(file).stem().string();
    w.set("general.architecture", GGUFValue::str("thinkproprio"));
    w.set("general.name", GGUFValue::str(cfg.name.empty() ? stem : cfg.name));
    w.set("general.quantization_version", GGUFValue::u32(2));
    w.set("general.file_type", GGUFValue::u32(file_type_of(opt.type)));
    cfg.write_gguf(w);
    shield::write_motion_gguf(w, motion);
    w.set("thinkproprio.prompt_template", GGUFValue::str(kPromptTemplate));
    w.set("thinkproprio.flow_token_id", GGUFValue::u32(static_cast<uint32_t>(flow_id)));
    w.set("thinkproprio.source", GGUFValue::str(file + " (" + ck.format + (opt.ema ? ", EMA weights" : "") + ")"));
    w.set("thinkproprio.dropped", GGUFValue::arr_str(dropped));
    std::vector<std::string> names;
    std::vector<float> rmse, mx;
    for (const Plan& p : plans) {
        names.push_back(p.e->gguf);
        rmse.push_back(static_cast<float>(p.rel_rmse));
        mx.push_back(static_cast<float>(p.rel_max));
    }
    w.set("thinkproprio.quant.type", GGUFValue::str(ggml_type_name(opt.type)));
    w.set("thinkproprio.quant.embed_type", GGUFValue::str(ggml_type_name(opt.embed_type)));
    if (!opt.preset.empty()) w.set("thinkproprio.quant.preset", GGUFValue::str(opt.preset));
    if (!opt.tensor_types.empty()) {
        std::vector<std::string> overrides;
        for (const TensorTypeOverride& o : opt.tensor_types) overrides.push_back(o.text());
        w.set("thinkproprio.quant.overrides", GGUFValue::arr_str(overrides));
    }
    w.set("thinkproprio.quant.names", GGUFValue::arr_str(names));
    w.set("thinkproprio.quant.rmse", GGUFValue::arr_f32(rmse));
    w.set("thinkproprio.quant.max_abs", GGUFValue::arr_f32(mx));
    tok.write_gguf(w);
}

// Step 5c: every planned tensor, converted when the writer streams it (second pass over the data). Returns the
// number of elements.
int64_t add_source_tensors(GGUFWriter& w, const std::vector<Plan>& plans, const std::string& file,
                           const Checkpoint& ck) {
    int64_t n_params = 0;
    for (const Plan& p : plans) {
        std::vector<int64_t> dims(p.out_shape.rbegin(), p.out_shape.rend());
        const Plan* pp = &p;
        const Checkpoint* ckp = &ck;
        w.add_tensor(p.e->gguf, p.type, dims, [pp, &file, ckp](uint8_t* dst, size_t nbytes) {
            std::vector<float> v = load_values(*pp, file, *ckp);
            const size_t need = ggml_row_size(pp->type, pp->out_shape.back()) *
                                (v.size() / static_cast<size_t>(pp->out_shape.back()));
            if (need != nbytes) fail("internal: ", pp->e->gguf, " needs ", need, " bytes, writer has ", nbytes);
            quantize_row_ref(pp->type, v.data(), dst, static_cast<int64_t>(v.size()));
        });
        int64_t n = 1;
        for (int64_t d : p.out_shape) n *= d;
        n_params += n;
    }
    return n_params;
}

// Step 5d: the pre.* tables (converter/precompute.h), computed from the source values. Returns how many.
size_t add_precomputed(GGUFWriter& w, const ModelConfig& cfg, const std::vector<Plan>& plans, const std::string& file,
                       const Checkpoint& ck) {
    std::map<std::string, const Plan*> plan_by_gguf;
    for (const Plan& p : plans) plan_by_gguf[p.e->gguf] = &p;
    const size_t before = w.n_tensors();
    auto get_f32 = [&](const std::string& gguf_name) -> std::vector<float> {
        auto it = plan_by_gguf.find(gguf_name);
        if (it == plan_by_gguf.end()) return {};
        return load_values(*it->second, file, ck);
    };
    add_precomputed_tables(cfg, get_f32, w);
    return w.n_tensors() - before;
}

// Step 5e: when the word embedding is stored compressed, the f32 rows the prompt and the proprio tokens use most
// (precompute.h, exact_embedding_row_ids), so the selector's guide rows and the encoder's input rows are the
// checkpoint's values for those ids. Returns the number of rows (0: none written).
size_t add_exact_rows(GGUFWriter& w, const ModelConfig& cfg, const ConvertOptions& opt, const std::vector<Plan>& plans,
                      const TokenizerData& tok, int64_t flow_id, const Checkpoint& ck) {
    if (opt.embed_f32_rows <= 0) return 0;
    const Plan* embd = nullptr;
    for (const Plan& p : plans)
        if (p.e->gguf == "t.tok_embd") embd = &p;
    if (!embd || embd->type == GGMLType::F32) return 0;
    const Tokenizer tokenizer(tok);
    const std::vector<int32_t> template_ids =
        tokenizer.encode(build_prompt(kPromptTemplate, ""), cfg.max_text_length);
    const std::vector<int64_t> ids = exact_embedding_row_ids(cfg, opt.embed_f32_rows, template_ids, flow_id);
    add_exact_embedding_rows(cfg, ids, load_values(*embd, opt.input, ck), w);
    return ids.size();
}

}  // namespace

ConvertReport convert_checkpoint(const ConvertOptions& opt, std::FILE* log_file) {
    const auto t0 = std::chrono::steady_clock::now();
    ConvertReport rep;
    Log log(log_file, opt.quiet, rep);
    if (opt.input.empty()) fail("convert: no input checkpoint");
    if (opt.output.empty()) fail("convert: no --out file");
    const std::string& file = opt.input;
    // fail before the (long) conversion when the output cannot or must not be written
    check_convert_output(opt.output,
                         {{"checkpoint", file},
                          {"config sidecar", file + ".config.json"},
                          {"--config", opt.config_path},
                          {"--stats", opt.stats_path},
                          {"--tokenizer", opt.tokenizer_path.empty()
                                              ? (std::filesystem::path(file).parent_path() / "tokenizer.json").string()
                                              : opt.tokenizer_path},
                          {"--map", opt.map_path},
                          {"--motion", opt.motion_path}},
                         opt.force);

    // 1-2. the checkpoint's tensors under canonical names
    SourceTensors src;
    read_source_tensors(opt, log, src);

    // 3. configuration, statistics, mode, motion model
    ResolvedConfig rc = read_config(opt, *src.ck, log);
    rep.config_source = rc.source;
    if (!opt.stats_path.empty()) merge_stats(opt.stats_path, rc, log);
    detect_mode(src, file, rc);
    const ModelConfig& cfg = rc.cfg;
    cfg.validate(rc.source);
    log.say("mode: %s\n",
            cfg.flower_mode ? "FLOWER (no selector tensors)" : "ThinkProprio (selector + proprio tokens)");
    // The safety shield's motion model (docs/shield.md), stored as thinkproprio.motion.*: CALVIN's unless --motion.
    const shield::MotionParams motion =
        opt.motion_path.empty() ? shield::MotionParams{} : shield::load_motion_json(opt.motion_path);
    if (!opt.motion_path.empty())
        motion.validate("motion model " + opt.motion_path, cfg.flower_mode ? 0 : cfg.d_q, cfg.action_dim);
    else if (!cfg.flower_mode && cfg.d_q != 15)
        log.warn("motion model: CALVIN's defaults (15-D robot_obs layout) stored for a d_q = " +
                 std::to_string(cfg.d_q) + " model; give --motion FILE.json with this robot's layout");

    // 4. names, shapes, types
    NameTable table(cfg);
    const Assignment as = classify_source_keys(table, src, opt, rc, log, rep);
    std::vector<Plan> plans = plan_tensors(table, as, opt, rc.source);

    // 5. measure (first pass), then write (second pass)
    measure_all(plans, file, *src.ck, opt.progress && !opt.quiet);
    const std::string tok_path = find_tokenizer(opt);
    const TokenizerData tok = import_florence_tokenizer(tok_path, cfg.vocab_rows);
    const int64_t flow_id = flow_token_id(tok, tok_path);
    GGUFWriter w;
    w.set_tensor_checksums(true);  // thinkproprio.tensor_crc32c: inspect --verify, run --verify
    write_metadata(w, opt, *src.ck, cfg, motion, tok, flow_id, plans, rep.dropped);
    rep.n_params = add_source_tensors(w, plans, file, *src.ck);
    rep.n_precomputed = add_precomputed(w, cfg, plans, file, *src.ck);
    rep.n_exact_embd_rows = add_exact_rows(w, cfg, opt, plans, tok, flow_id, *src.ck);
    if (rep.n_exact_embd_rows > 0) ++rep.n_precomputed;
    Progress write_bar(opt.progress && !opt.quiet, "writing");
    w.write(opt.output, [&](size_t i, size_t n) { write_bar.update(i, n); });

    // the report (tools/convert.cpp prints it)
    rep.cfg = cfg;
    for (const Plan& p : plans)
        rep.tensors.push_back(ConvertedTensor{p.e->gguf, p.source_key, p.type, p.out_shape, p.rel_rmse, p.rel_max,
                                              p.fallback});
    {
        GGUFReader r(opt.output);
        rep.bytes = r.file_size();
        for (const auto& ti : r.tensors())
            if (ti.name.rfind("pre.", 0) == 0) rep.n_params += ti.n_elements();
    }
    rep.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    rep.peak_rss_mib = peak_rss_mib();
    return rep;
}

}  // namespace tp
