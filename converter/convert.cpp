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
#include "converter/precompute.h"
#include "converter/tokenizer_import.h"
#include "formats/checkpoint.h"
#include "formats/gguf.h"
#include "runtime/tokenizer.h"
#include "shield/motion.h"

namespace tp {

GGMLType convert_type_from_name(const std::string& name) { return ggml_type_from_name(name); }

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

}  // namespace

ConvertReport convert_checkpoint(const ConvertOptions& opt, std::FILE* log) {
    const auto t0 = std::chrono::steady_clock::now();
    ConvertReport rep;
    auto say = [&](const char* fmt, auto... args) {
        if (!opt.quiet && log) std::fprintf(log, fmt, args...);
    };
    auto warn = [&](const std::string& w) {
        rep.warnings.push_back(w);
        if (!opt.quiet && log) std::fprintf(log, "warning: %s\n", w.c_str());
    };
    if (opt.input.empty()) fail("convert: no input checkpoint");
    if (opt.output.empty()) fail("convert: no --out file");
    const std::string& file = opt.input;
    {  // fail before the (long) conversion when the output cannot be written
        std::filesystem::path parent = std::filesystem::path(opt.output).parent_path();
        if (parent.empty()) parent = ".";
        if (!std::filesystem::is_directory(parent) || ::access(parent.c_str(), W_OK) != 0)
            fail("--out ", opt.output, ": folder ", parent.string(), " does not exist or is not writable");
    }

    // ---- 1. the checkpoint ----
    OpenOptions open_opt;
    open_opt.allow_unknown_pickle_globals = opt.allow_unknown_pickle_globals;
    std::unique_ptr<Checkpoint> ck = open_checkpoint(file, open_opt);
    for (const std::string& w : ck->warnings) warn(file + ": " + w);
    std::vector<SourceTensor> ema_named;  // EMA weights under their state-dict names
    const std::vector<SourceTensor>* tensors = &ck->tensors;
    if (opt.ema) {
        if (ck->ema_weights.empty())
            fail(file, ": --ema given but the checkpoint has no callbacks.EMA.ema_weights");
        if (ck->ema_weights.size() != ck->tensors.size())
            fail(file, ": callbacks.EMA.ema_weights has ", ck->ema_weights.size(), " tensors but the state dict has ",
                 ck->tensors.size(), " (EMA weights are mapped to state-dict keys by order)");
        for (size_t i = 0; i < ck->tensors.size(); ++i) {
            const SourceTensor& s = ck->tensors[i];
            SourceTensor e = ck->ema_weights[i];
            if (e.shape != s.shape)
                fail(file, ": ema_weights[", i, "] has shape ", shape_string(e.shape), " but state-dict entry ", i,
                     " (", s.name, ") has shape ", shape_string(s.shape));
            e.name = s.name;
            ema_named.push_back(std::move(e));
        }
        tensors = &ema_named;
    }

    // ---- 2. renames ----
    std::map<std::string, std::string> renames;
    if (!opt.map_path.empty())
        for (auto& [a, b] : read_map_file(opt.map_path)) renames[a] = b;
    std::map<std::string, const SourceTensor*> by_canon;
    std::map<std::string, std::string> original_of;
    for (const SourceTensor& t : *tensors) {
        std::string k = t.name;
        if (auto it = renames.find(k); it != renames.end()) k = it->second;
        k = canonical_source_name(k);
        if (auto it = original_of.find(k); it != original_of.end())
            fail(file, ": tensors ", it->second, " and ", t.name, " both map to ", k);
        by_canon[k] = &t;
        original_of[k] = t.name;
    }

    // ---- 3. configuration ----
    nlohmann::json cj;
    bool have_json = false;
    const std::string sidecar = file + ".config.json";
    if (!opt.config_path.empty()) {
        cj = read_json_file(opt.config_path, "config");
        rep.config_source = opt.config_path;
        have_json = true;
    } else if (file_exists(sidecar)) {
        cj = read_json_file(sidecar, "config");
        rep.config_source = sidecar;
        have_json = true;
    } else if (ck->config) {
        cj = *ck->config;
        rep.config_source = file + (ck->format == "safetensors" ? " __metadata__.config" : " hyper_parameters");
        have_json = true;
    }
    ModelConfig cfg;
    if (have_json) {
        std::vector<std::string> warnings;
        cfg = ModelConfig::from_json(cj, rep.config_source, &warnings);
        for (auto& w : warnings) warn(w);
        std::vector<std::string> info;
        if (cj.is_object())
            for (auto it = cj.begin(); it != cj.end(); ++it) {
                const std::string& k = it.key();
                if (k == "seed" || k == "n_tensors" || k == "n_values" || k == "batch" || k == "lr" ||
                    k.rfind("train_", 0) == 0)
                    info.push_back(k + "=" + it.value().dump());
            }
        say("config: %s\n", rep.config_source.c_str());
        if (!info.empty()) say("config: informational keys (ignored): %s\n", join(info, " ", 100).c_str());
    } else {
        cj = nlohmann::json::object();
        rep.config_source = "defaults (Florence-2-large / FLOWER)";
        say("config: none found (no --config, no %s, no %s); using the Florence-2-large / FLOWER defaults\n",
            sidecar.c_str(), ck->format == "safetensors" ? "__metadata__.config" : "hyper_parameters");
    }
    if (!opt.stats_path.empty()) {
        nlohmann::json sj = read_json_file(opt.stats_path, "stats");
        if (!sj.is_object()) fail("stats ", opt.stats_path, ": expected a JSON object");
        static const std::set<std::string> allowed = {"proprio_mean", "proprio_std", "q_min", "q_max", "n_bins",
                                                      "vocab_V"};
        for (auto it = sj.begin(); it != sj.end(); ++it)
            if (!allowed.count(it.key())) warn("stats " + opt.stats_path + ": unknown key '" + it.key() + "' ignored");
        for (const char* k : {"proprio_mean", "proprio_std"})
            if (!sj.contains(k)) fail("stats ", opt.stats_path, ": missing key '", k, "'");
        nlohmann::json merged = cfg.to_json();
        for (auto it = sj.begin(); it != sj.end(); ++it)
            if (allowed.count(it.key())) merged[it.key()] = it.value();
        const size_t n = sj["proprio_mean"].is_array() ? sj["proprio_mean"].size() : 0;
        if (cj.contains("d_q")) {
            if (static_cast<int>(n) != cfg.d_q)
                fail("stats ", opt.stats_path, ": proprio_mean has ", n, " entries but config key d_q = ", cfg.d_q,
                     " (", rep.config_source, ")");
        } else {
            merged["d_q"] = n;
        }
        std::string name = cfg.name;
        cfg = ModelConfig::from_json(merged, "stats " + opt.stats_path, nullptr);
        cfg.name = name;
    }

    // Mode: ThinkProprio iff the checkpoint has selector tensors.
    std::vector<std::string> selector_keys;
    for (auto& [k, t] : by_canon)
        if (k.rfind("selector.", 0) == 0) selector_keys.push_back(k);
    const bool has_ctx = by_canon.count("selector.ctx_proj.weight") > 0;
    if (cj.contains("flower_mode")) {
        if (cfg.flower_mode && !selector_keys.empty())
            fail("config ", rep.config_source, ": key 'flower_mode' = true contradicts tensor ",
                 original_of[selector_keys.front()], " in ", file, " (a ThinkProprio checkpoint has selector tensors)");
        if (!cfg.flower_mode && !has_ctx)
            fail("config ", rep.config_source, ": key 'flower_mode' = false (ThinkProprio) but tensor "
                 "selector.ctx_proj.weight is missing from ", file);
    } else {
        cfg.flower_mode = selector_keys.empty();
    }
    cfg.validate(rep.config_source);
    say("mode: %s\n", cfg.flower_mode ? "FLOWER (no selector tensors)" : "ThinkProprio (selector + proprio tokens)");
    // The safety shield's motion model (docs/shield.md), stored as thinkproprio.motion.*: CALVIN's unless --motion.
    const shield::MotionParams motion = opt.motion_path.empty() ? shield::MotionParams{} : shield::load_motion_json(opt.motion_path);
    if (!opt.motion_path.empty())
        motion.validate("motion model " + opt.motion_path, cfg.flower_mode ? 0 : cfg.d_q, cfg.action_dim);
    else if (!cfg.flower_mode && cfg.d_q != 15)
        warn("motion model: CALVIN's defaults (15-D robot_obs layout) stored for a d_q = " + std::to_string(cfg.d_q) +
             " model; give --motion FILE.json with this robot's layout");

    // ---- 4. names and shapes ----
    NameTable table(cfg);
    const auto& expected = table.expected();
    std::vector<const SourceTensor*> assigned(expected.size(), nullptr);
    std::vector<std::string> assigned_key(expected.size());
    std::vector<std::string> unknown, out_of_range;
    std::vector<std::pair<int, std::pair<std::string, const SourceTensor*>>> alias_candidates;
    for (auto& [k, t] : by_canon) {
        NameMatch m = table.classify(k);
        switch (m.kind) {
            case NameMatch::Mapped:
                assigned[m.expected_index] = t;
                assigned_key[m.expected_index] = original_of[k];
                break;
            case NameMatch::Alias:
                alias_candidates.push_back({m.expected_index, {m.group, t}});
                break;
            case NameMatch::Dropped:
                rep.dropped.push_back(original_of[k]);
                rep.dropped_groups[m.group]++;
                break;
            case NameMatch::OutOfRange:
                out_of_range.push_back(original_of[k] + " (" + m.detail + ")");
                break;
            case NameMatch::Unknown:
                unknown.push_back(original_of[k]);
                break;
        }
    }
    if (!out_of_range.empty())
        fail(file, ": tensor ", out_of_range.front(), " contradicts the config (", rep.config_source, ")",
             out_of_range.size() > 1 ? "; also " + join(std::vector<std::string>(out_of_range.begin() + 1,
                                                                                out_of_range.end()), ", ", 5)
                                     : std::string());
    for (auto& [idx, gt] : alias_candidates) {
        const SourceTensor* t = gt.second;
        if (!assigned[idx]) {
            assigned[idx] = t;
            assigned_key[idx] = t->name;
            say("note: using %s as %s (tied alias)\n", t->name.c_str(), expected[idx].source.c_str());
        } else {
            rep.dropped.push_back(t->name);
            rep.dropped_groups[gt.first]++;
            const SourceTensor* c = assigned[idx];
            if (c->dtype == t->dtype && c->shape == t->shape && c->is_contiguous() && t->is_contiguous() &&
                std::memcmp(c->data, t->data, static_cast<size_t>(c->numel()) * dtype_size(c->dtype)) != 0)
                warn(file + ": tied alias " + t->name + " differs from " + assigned_key[idx] + "; using the latter");
        }
    }
    if (!unknown.empty()) {
        std::string msg = std::to_string(unknown.size()) + " source tensor(s) neither mapped nor known to be unused: " +
                          join(unknown, ", ");
        if (!opt.allow_unknown)
            fail(file, ": ", msg, " (a wrong or newer checkpoint? rename with --map FILE, or drop them with "
                 "--allow-unknown)");
        warn(file + ": " + msg + "; dropped (--allow-unknown)");
        for (auto& k : unknown) {
            rep.dropped.push_back(k);
            rep.dropped_groups["unknown (--allow-unknown)"]++;
        }
    }
    std::vector<std::string> missing;
    for (size_t i = 0; i < expected.size(); ++i)
        if (!assigned[i] && expected[i].required) missing.push_back(expected[i].source + " (" + expected[i].gguf + ")");
    if (!missing.empty())
        fail(file, ": missing required tensor ", join(missing, ", "),
             have_json ? " (config " + rep.config_source + ")"
                       : std::string(" (no configuration found, so the full-size defaults were assumed; pass "
                                     "--config FILE.json)"));

    std::vector<Plan> plans;
    for (size_t i = 0; i < expected.size(); ++i) {
        if (!assigned[i]) continue;
        const ExpectedTensor& e = expected[i];
        const SourceTensor& t = *assigned[i];
        if (!is_float_dtype(t.dtype))
            fail(file, ": tensor ", assigned_key[i], " has dtype ", dtype_name(t.dtype),
                 "; expected F32, F16, BF16 or F64");
        if (t.shape != e.shape) {
            std::string why;
            if (t.shape.size() != e.shape.size()) {
                why = std::to_string(t.shape.size()) + " dims instead of " + std::to_string(e.shape.size());
            } else {
                for (size_t d = 0; d < e.shape.size(); ++d)
                    if (t.shape[d] != e.shape[d]) {
                        why = "dim " + std::to_string(d) + " is " + std::to_string(t.shape[d]) + " but " +
                              (e.dim_from[d].empty() ? std::string("the layout") : "config " + e.dim_from[d]) +
                              " gives " + std::to_string(e.shape[d]);
                        break;
                    }
            }
            fail(file, ": tensor ", assigned_key[i], " has shape ", shape_string(t.shape), ", expected ",
                 shape_string(e.shape), ": ", why, " (config ", rep.config_source, ")");
        }
        Plan p;
        p.e = &e;
        p.src = &t;
        p.source_key = assigned_key[i];
        p.transpose = (e.rule->flags & kTranspose) != 0;
        p.out_shape = t.shape;
        if (p.transpose) std::swap(p.out_shape[0], p.out_shape[1]);
        switch (e.rule->role) {
            case TensorRole::Matrix: p.type = opt.type; break;
            case TensorRole::Embed: p.type = opt.embed_type; break;
            default: p.type = GGMLType::F32; break;
        }
        const GGMLTypeInfo* ti = ggml_type_info(static_cast<uint32_t>(p.type));
        if (ti && ti->block_size > 1 && p.out_shape.back() % ti->block_size != 0) {
            p.fallback = "row length " + std::to_string(p.out_shape.back()) + " is not a multiple of " +
                         std::to_string(ti->block_size) + ": stored as f16 instead of " + ti->name;
            p.type = GGMLType::F16;
        }
        plans.push_back(std::move(p));
    }

    // ---- 5a. measure (parallel over tensors) ----
    {
        Progress bar(opt.progress && !opt.quiet, "measuring");
        std::atomic<size_t> next{0}, done{0};
        std::mutex mu;
        std::string error;
        std::atomic<bool> failed{false};
        auto worker = [&]() {
            for (;;) {
                size_t i = next.fetch_add(1);
                if (i >= plans.size() || failed) return;
                try {
                    measure(plans[i], file, *ck);
                } catch (const std::exception& e) {
                    std::lock_guard<std::mutex> lk(mu);
                    if (!failed.exchange(true)) error = e.what();
                    return;
                }
                std::lock_guard<std::mutex> lk(mu);
                bar.update(done.fetch_add(1) + 1, plans.size());
            }
        };
        unsigned nt = std::max(1u, std::min(4u, std::thread::hardware_concurrency()));
        std::vector<std::thread> th;
        for (unsigned k = 1; k < nt; ++k) th.emplace_back(worker);
        worker();
        for (auto& x : th) x.join();
        if (failed) throw Error(error);
    }

    // ---- tokenizer ----
    std::string tok_path = opt.tokenizer_path;
    if (tok_path.empty()) {
        std::filesystem::path beside = std::filesystem::path(file).parent_path() / "tokenizer.json";
        if (!file_exists(beside.string()))
            fail("tokenizer: none given and no tokenizer.json beside the checkpoint (looked for --tokenizer, then ",
                 beside.string(), "); pass --tokenizer PATH/tokenizer.json (Florence-2-large's)");
        tok_path = beside.string();
    } else if (!file_exists(tok_path)) {
        fail("tokenizer ", tok_path, ": no such file (from --tokenizer)");
    }
    TokenizerData tok = import_florence_tokenizer(tok_path, cfg.vocab_rows);
    int64_t flow_id = -1;
    for (size_t i = 0; i < tok.tokens.size(); ++i)
        if (tok.tokens[i] == "<Flow>") flow_id = static_cast<int64_t>(i);
    if (flow_id < 0) fail("tokenizer ", tok_path, ": no <Flow> token after import");

    // ---- 5b. write ----
    GGUFWriter w;
    std::string stem = std::filesystem::path(file).stem().string();
    w.set("general.architecture", GGUFValue::str("thinkproprio"));
    w.set("general.name", GGUFValue::str(cfg.name.empty() ? stem : cfg.name));
    w.set("general.quantization_version", GGUFValue::u32(2));
    w.set("general.file_type", GGUFValue::u32(file_type_of(opt.type)));
    cfg.write_gguf(w);
    shield::write_motion_gguf(w, motion);
    w.set("thinkproprio.prompt_template", GGUFValue::str(kPromptTemplate));
    w.set("thinkproprio.flow_token_id", GGUFValue::u32(static_cast<uint32_t>(flow_id)));
    w.set("thinkproprio.source", GGUFValue::str(file + " (" + ck->format + (opt.ema ? ", EMA weights" : "") + ")"));
    w.set("thinkproprio.dropped", GGUFValue::arr_str(rep.dropped));
    {
        std::vector<std::string> names;
        std::vector<float> rmse, mx;
        for (const Plan& p : plans) {
            names.push_back(p.e->gguf);
            rmse.push_back(static_cast<float>(p.rel_rmse));
            mx.push_back(static_cast<float>(p.rel_max));
        }
        w.set("thinkproprio.quant.names", GGUFValue::arr_str(names));
        w.set("thinkproprio.quant.rmse", GGUFValue::arr_f32(rmse));
        w.set("thinkproprio.quant.max_abs", GGUFValue::arr_f32(mx));
    }
    tok.write_gguf(w);

    for (const Plan& p : plans) {
        std::vector<int64_t> dims(p.out_shape.rbegin(), p.out_shape.rend());
        const Plan* pp = &p;
        const Checkpoint* ckp = ck.get();
        w.add_tensor(p.e->gguf, p.type, dims, [pp, &file, ckp](uint8_t* dst, size_t nbytes) {
            std::vector<float> v = load_values(*pp, file, *ckp);
            const size_t need = ggml_row_size(pp->type, pp->out_shape.back()) *
                                (v.size() / static_cast<size_t>(pp->out_shape.back()));
            if (need != nbytes) fail("internal: ", pp->e->gguf, " needs ", need, " bytes, writer has ", nbytes);
            quantize_row_ref(pp->type, v.data(), dst, static_cast<int64_t>(v.size()));
        });
        int64_t n = 1;
        for (int64_t d : p.out_shape) n *= d;
        rep.n_params += n;
    }

    std::map<std::string, const Plan*> plan_by_gguf;
    for (const Plan& p : plans) plan_by_gguf[p.e->gguf] = &p;
    const size_t before = w.n_tensors();
    auto get_f32 = [&](const std::string& gguf_name) -> std::vector<float> {
        auto it = plan_by_gguf.find(gguf_name);
        if (it == plan_by_gguf.end()) return {};
        return load_values(*it->second, file, *ck);
    };
    add_precomputed_tables(cfg, get_f32, w);
    rep.n_precomputed = w.n_tensors() - before;

    Progress wbar(opt.progress && !opt.quiet, "writing");
    w.write(opt.output, [&](size_t i, size_t n) { wbar.update(i, n); });

    // ---- report ----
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

    if (!opt.quiet && log) {
        if (!rep.dropped.empty()) {
            std::vector<std::string> g;
            for (auto& [k, n] : rep.dropped_groups) g.push_back(k + " " + std::to_string(n));
            std::fprintf(log, "dropped %zu source tensors inference never uses: %s\n", rep.dropped.size(),
                         join(g, ", ", 100).c_str());
        }
        for (const auto& t : rep.tensors)
            if (!t.fallback.empty()) std::fprintf(log, "fallback: %s: %s\n", t.gguf.c_str(), t.fallback.c_str());
        // Quantization error of non-f32 tensors: per type in the default mode, per tensor with --verbose.
        std::map<std::string, std::vector<const ConvertedTensor*>> by_type;
        for (const auto& t : rep.tensors)
            if (t.type != GGMLType::F32) by_type[ggml_type_name(t.type)].push_back(&t);
        if (!by_type.empty()) {
            if (opt.verbose) {
                std::fprintf(log, "%-40s %-5s %-16s %10s %10s\n", "tensor", "type", "shape", "rel_rmse", "rel_max");
                for (const auto& t : rep.tensors)
                    if (t.type != GGMLType::F32)
                        std::fprintf(log, "%-40s %-5s %-16s %10.3e %10.3e\n", t.gguf.c_str(), ggml_type_name(t.type),
                                     shape_string(t.shape).c_str(), t.rel_rmse, t.rel_max_abs);
            } else {
                std::fprintf(log, "%-6s %7s %12s %12s  %s\n", "type", "tensors", "mean_rmse", "worst_rmse",
                             "worst tensor (rel_max)");
                for (auto& [ty, list] : by_type) {
                    double sum = 0;
                    const ConvertedTensor* worst = list.front();
                    for (auto* t : list) {
                        sum += t->rel_rmse;
                        if (t->rel_rmse > worst->rel_rmse) worst = t;
                    }
                    std::fprintf(log, "%-6s %7zu %12.3e %12.3e  %s (%.3e)\n", ty.c_str(), list.size(),
                                 sum / list.size(), worst->rel_rmse, worst->gguf.c_str(), worst->rel_max_abs);
                }
            }
        }
        const size_t n_all = rep.tensors.size() + rep.n_precomputed;
        std::fprintf(log,
                     "convert: wrote %s: %zu tensors (%zu + %zu precomputed), %lld params, %.1f MiB, %.2f bits/weight, "
                     "%.1f s, peak RSS %.0f MiB\n",
                     opt.output.c_str(), n_all, rep.tensors.size(), rep.n_precomputed,
                     static_cast<long long>(rep.n_params), rep.bytes / 1048576.0,
                     rep.n_params ? rep.bytes * 8.0 / rep.n_params : 0.0, rep.seconds, rep.peak_rss_mib);
    }
    return rep;
}

}  // namespace tp
