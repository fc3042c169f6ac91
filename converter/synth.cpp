#include "converter/synth.h"

#include <atomic>
#include <cmath>
#include <cstring>
#include <fstream>
#include <map>
#include <sstream>
#include <thread>

#include "base/error.h"
#include "formats/atomic_file.h"
#include "formats/ggml_types.h"
#include "runtime/tensor_table.h"

namespace tp {

// ---- generator ----
uint64_t SplitMix64::mix(uint64_t z) {
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ULL;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBULL;
    return z ^ (z >> 31);
}

uint64_t SplitMix64::next() {
    s_ += 0x9E3779B97F4A7C15ULL;
    return mix(s_);
}

double SplitMix64::uniform() { return static_cast<double>((next() >> 11) + 1) * (1.0 / 9007199254740992.0); }

double SplitMix64::normal() {
    if (have_spare_) {
        have_spare_ = false;
        return spare_;
    }
    const double kTwoPi = 6.283185307179586476925286766559;
    double u1 = uniform(), u2 = uniform();
    double r = std::sqrt(-2.0 * std::log(u1));
    spare_ = r * std::sin(kTwoPi * u2);
    have_spare_ = true;
    return r * std::cos(kTwoPi * u2);
}

uint64_t synth_stream_seed(uint64_t seed, const std::string& name) {
    uint64_t h = 0xCBF29CE484222325ULL;  // FNV-1a 64
    for (unsigned char c : name) {
        h ^= c;
        h *= 0x100000001B3ULL;
    }
    return SplitMix64::mix(seed * 0x9E3779B97F4A7C15ULL + h);
}

int64_t SynthSpec::numel() const {
    int64_t n = 1;
    for (int64_t d : shape) n *= d;
    return n;
}

// ---- layout ----
namespace {

struct LayoutBuilder {
    std::vector<SynthSpec> specs;

    void add(const std::string& name, std::vector<int64_t> shape, SynthInit init, double mean, double stdv) {
        SynthSpec s;
        s.name = name;
        s.shape = std::move(shape);
        s.init = init;
        s.mean = mean;
        s.std = stdv;
        specs.push_back(std::move(s));
    }
    // nn.Linear weight [out, in] (fan_in = in) or conv weight [out, in, k, k] (fan_in = in * k * k).
    void linear(const std::string& name, std::vector<int64_t> shape, double gain = 1.0) {
        int64_t fan_in = 1;
        for (size_t i = 1; i < shape.size(); ++i) fan_in *= shape[i];
        add(name, std::move(shape), SynthInit::Normal, 0.0, gain / std::sqrt(static_cast<double>(fan_in)));
    }
    // nn.Linear weight whose first head_rows rows use gain head_gain instead of gain.
    void linear_split(const std::string& name, std::vector<int64_t> shape, int64_t head_rows, double head_gain) {
        const int64_t fan_in = shape[1];
        linear(name, shape, 1.0);
        specs.back().head_elems = head_rows * fan_in;
        specs.back().head_std = head_gain / std::sqrt(static_cast<double>(fan_in));
    }
    void bias(const std::string& name, int64_t n) { add(name, {n}, SynthInit::Normal, 0.0, 0.02); }
    void norm_w(const std::string& name, int64_t n) { add(name, {n}, SynthInit::NormOnes, 1.0, 0.05); }
    void linear_b(const std::string& prefix, int64_t out, int64_t in, double gain = 1.0) {
        linear(prefix + ".weight", {out, in}, gain);
        bias(prefix + ".bias", out);
    }
    void layer_norm(const std::string& prefix, int64_t n) {
        norm_w(prefix + ".weight", n);
        bias(prefix + ".bias", n);
    }
    void table(const std::string& name, std::vector<int64_t> shape, double stdv) {
        add(name, std::move(shape), SynthInit::Normal, 0.0, stdv);
    }
};

}  // namespace

std::vector<SynthSpec> synth_layout(const ModelConfig& c, bool flower) {
    c.validate("synth");
    LayoutBuilder L;
    const int64_t D = c.text_d, E = c.dit_dim, Vl = c.vision_dim(), R = c.vocab_rows, FE = c.freq_emb_size;
    const int64_t P = int64_t(c.max_positions) + c.pos_offset;
    if (!flower) L.table("prompt_embeds", {1, 1, D}, 0.5);
    // image_projection is x·W [in, out]: fan_in is the row count.
    L.add("vlm.image_projection", {Vl, D}, SynthInit::Normal, 0.0, 1.0 / std::sqrt(static_cast<double>(Vl)));
    const std::string vt = "vlm.vision_tower.";
    for (int s = 0; s < c.n_stages(); ++s) {
        const int64_t out = c.davit_dims[s], in = s == 0 ? 3 : c.davit_dims[s - 1], k = c.patch_size[s];
        const std::string p = vt + "convs." + std::to_string(s);
        L.linear(p + ".proj.weight", {out, in, k, k});
        L.bias(p + ".proj.bias", out);
        L.layer_norm(p + ".norm", c.patch_prenorm[s] ? in : out);
    }
    int64_t grid = c.image_size;  // token grid side per stage at the configured image size
    for (int s = 0; s < c.n_stages(); ++s) {
        grid = (grid + 2 * c.patch_padding[s] - c.patch_size[s]) / c.patch_stride[s] + 1;
        const double qk_gain = std::pow(static_cast<double>(std::max<int64_t>(grid * grid, 1)), -0.25);
        const int64_t C = c.davit_dims[s], M = static_cast<int64_t>(c.mlp_ratio * c.davit_dims[s]);
        for (int j = 0; j < c.davit_depths[s]; ++j) {
            for (int sub = 0; sub < 2; ++sub) {
                const std::string p = vt + "blocks." + std::to_string(s) + "." + std::to_string(j) +
                                      (sub == 0 ? ".spatial_block" : ".channel_block");
                const std::string attn = p + (sub == 0 ? ".window_attn" : ".channel_attn");
                L.linear(p + ".conv1.fn.dw.weight", {C, 1, 3, 3}, 0.3);
                L.bias(p + ".conv1.fn.dw.bias", C);
                L.layer_norm(attn + ".norm", C);
                if (sub == 0) {
                    L.linear_b(attn + ".fn.qkv", 3 * C, C);
                } else {
                    L.linear_split(attn + ".fn.qkv.weight", {3 * C, C}, 2 * C, qk_gain);
                    L.bias(attn + ".fn.qkv.bias", 3 * C);
                }
                L.linear_b(attn + ".fn.proj", C, C);
                L.linear(p + ".conv2.fn.dw.weight", {C, 1, 3, 3}, 0.3);
                L.bias(p + ".conv2.fn.dw.bias", C);
                L.layer_norm(p + ".ffn.norm", C);
                L.linear_b(p + ".ffn.fn.net.fc1", M, C);
                L.linear_b(p + ".ffn.fn.net.fc2", C, M);
            }
        }
    }
    L.layer_norm("vlm.image_proj_norm", D);
    L.table("vlm.image_pos_embed.row_embeddings.weight", {c.pos_embed_rows, Vl / 2}, 0.5);
    L.table("vlm.image_pos_embed.column_embeddings.weight", {c.pos_embed_rows, Vl / 2}, 0.5);
    L.add("vlm.visual_temporal_embed.pos_idx_to_embed", {c.temporal_max, Vl}, SynthInit::TemporalSinCos, 0, 0);
    L.add("vlm.language_model.final_logits_bias", {1, R}, SynthInit::Zeros, 0, 0);
    L.table("vlm.language_model.model.shared.weight", {R, D}, 0.5);
    L.add("vlm.language_model.model.encoder.embed_tokens.weight", {R, D}, SynthInit::CopyOf, 0, 0);
    L.specs.back().copy_of = "vlm.language_model.model.shared.weight";
    const std::string enc = "vlm.language_model.model.encoder.";
    L.table(enc + "embed_positions.weight", {P, D}, 0.1);
    for (int b = 0; b < c.text_layers; ++b) {
        const std::string p = enc + "layers." + std::to_string(b) + ".";
        L.linear_b(p + "self_attn.q_proj", D, D);
        L.linear_b(p + "self_attn.k_proj", D, D);
        L.linear_b(p + "self_attn.v_proj", D, D);
        L.linear_b(p + "self_attn.out_proj", D, D);
        L.layer_norm(p + "self_attn_layer_norm", D);
        L.linear_b(p + "fc1", c.text_ffn, D);
        L.linear_b(p + "fc2", D, c.text_ffn);
        L.layer_norm(p + "final_layer_norm", D);
    }
    L.layer_norm(enc + "layernorm_embedding", D);
    L.linear("cond_linear.weight", {E, D});
    L.linear_b("t_embedder.mlp.0", E, FE);
    L.linear_b("t_embedder.mlp.2", E, E);
    L.norm_w("cond_norm.weight", D);
    L.linear_b("frequency_embedder.mlp.0", E, FE);
    L.linear_b("frequency_embedder.mlp.2", E, E);
    L.table("action_space_embedder.action_embeddings", {c.n_action_spaces, FE}, 1.0);
    L.linear_b("action_space_embedder.mlp.0", E, FE);
    L.linear_b("action_space_embedder.mlp.2", E, E);
    const int64_t hd = c.dit_head_dim;
    for (int b = 0; b < c.dit_layers; ++b) {
        const std::string p = "dit." + std::to_string(b) + ".";
        L.norm_w(p + "norm1.weight", E);
        L.norm_w(p + "norm2.weight", E);
        L.norm_w(p + "norm3.weight", E);
        L.add(p + "self_attn.cos", {c.query_seq_len, hd / 2}, SynthInit::RopeCos, 0, 0);
        L.add(p + "self_attn.sin", {c.query_seq_len, hd / 2}, SynthInit::RopeSin, 0, 0);
        L.linear(p + "self_attn.qkv.weight", {3 * E, E});
        L.linear(p + "self_attn.proj.weight", {E, E});
        L.norm_w(p + "self_attn.q_norm.weight", hd);
        L.norm_w(p + "self_attn.k_norm.weight", hd);
        L.linear(p + "cross_attn.q_proj.weight", {E, E});
        L.linear(p + "cross_attn.k_proj.weight", {E, E});
        L.linear(p + "cross_attn.v_proj.weight", {E, E});
        L.linear(p + "cross_attn.proj.weight", {E, E});
        L.norm_w(p + "cross_attn.q_norm.weight", hd);
        L.norm_w(p + "cross_attn.k_norm.weight", hd);
        L.linear(p + "mlp.fc1.weight", {c.dit_mlp_hidden, E});
        L.linear(p + "mlp.fc2.weight", {c.dit_mlp_hidden, E});
        L.linear(p + "mlp.proj.weight", {E, c.dit_mlp_hidden});
        L.linear_b(p + "adaLN_modulation.1", c.lora_dim, E);
        L.linear_b(p + "adaLN_modulation.2", 6 * E, c.lora_dim, 0.5);
    }
    // FLOWER's three action spaces (spec 3.1); the configured one has action_dim.
    const std::vector<std::pair<std::string, int64_t>> spaces = {
        {"joint_single", 8}, {"eef_delta", 7}, {"bimanual_nav", 16}};
    auto dim_of = [&](const std::pair<std::string, int64_t>& sp) {
        return sp.first == c.action_type ? int64_t(c.action_dim) : sp.second;
    };
    for (const auto& sp : spaces) {
        L.linear_b("action_encoders." + sp.first + ".fc1", E, dim_of(sp));
        L.linear_b("action_encoders." + sp.first + ".fc2", E, E);
    }
    for (const auto& sp : spaces) L.linear_b("action_decoders." + sp.first, dim_of(sp), E);
    for (const auto& sp : spaces) L.linear("adaln." + sp.first + ".modCX.1.weight", {9 * E, E}, 0.5);
    if (!flower) {
        L.norm_w("selector.visual_norm.weight", D);
        L.norm_w("selector.lang.guide_norm.weight", D);
        L.norm_w("selector.lang.query_norm.weight", D);
        L.norm_w("selector.prop.guide_norm.weight", D);
        L.norm_w("selector.prop.query_norm.weight", D);
        L.linear_b("selector.ctx_proj", D, D);
    }
    return L.specs;
}

// ---- values ----
namespace {

void fill_f32(const SynthSpec& sp, const ModelConfig& c, uint64_t seed, bool ema, float* dst) {
    const int64_t n = sp.numel();
    switch (sp.init) {
        case SynthInit::Normal:
        case SynthInit::NormOnes: {
            SplitMix64 g(synth_stream_seed(seed, sp.name));
            const double mean = sp.init == SynthInit::NormOnes ? 1.0 : sp.mean;
            for (int64_t i = 0; i < n; ++i)
                dst[i] = static_cast<float>(mean + (i < sp.head_elems ? sp.head_std : sp.std) * g.normal());
            if (ema) {
                SplitMix64 e(synth_stream_seed(seed, sp.name + "#ema"));
                for (int64_t i = 0; i < n; ++i)
                    dst[i] = static_cast<float>(static_cast<double>(dst[i]) + 0.1 * sp.std * e.normal());
            }
            break;
        }
        case SynthInit::Zeros:
            std::memset(dst, 0, sizeof(float) * n);
            break;
        case SynthInit::CopyOf:
            break;  // filled by the caller
        case SynthInit::RopeCos:
        case SynthInit::RopeSin:
        case SynthInit::TemporalSinCos: {
            // The buffers FLOWER / Florence register: the same values the loader makes when they are absent.
            const Absent kind = sp.init == SynthInit::RopeCos   ? Absent::RopeCos
                                : sp.init == SynthInit::RopeSin ? Absent::RopeSin
                                                                : Absent::CosineTemporal;
            std::vector<float> v = absent_table_values(kind, c, sp.shape);
            std::memcpy(dst, v.data(), sizeof(float) * v.size());
            break;
        }
    }
}

void store(const float* src, int64_t n, DType t, uint8_t* dst) {
    switch (t) {
        case DType::F32: std::memcpy(dst, src, sizeof(float) * n); break;
        case DType::F16: {
            auto* d = reinterpret_cast<uint16_t*>(dst);
            for (int64_t i = 0; i < n; ++i) d[i] = fp32_to_fp16(src[i]);
            break;
        }
        case DType::BF16: {
            auto* d = reinterpret_cast<uint16_t*>(dst);
            for (int64_t i = 0; i < n; ++i) d[i] = fp32_to_bf16(src[i]);
            break;
        }
        default: fail("synth: unsupported output dtype ", dtype_name(t), " (use f32, f16 or bf16)");
    }
}

}  // namespace

std::vector<SynthTensor> synth_tensors(const ModelConfig& cfg, const SynthOptions& opt, bool ema_of) {
    if (opt.dtype != DType::F32 && opt.dtype != DType::F16 && opt.dtype != DType::BF16)
        fail("synth: unsupported dtype ", dtype_name(opt.dtype), " (use f32, f16 or bf16)");
    std::vector<SynthSpec> specs = synth_layout(cfg, opt.flower);
    std::vector<SynthTensor> out(specs.size());
    std::map<std::string, size_t> index;
    for (size_t i = 0; i < specs.size(); ++i) index[specs[i].name] = i;
    const size_t esz = dtype_size(opt.dtype);
    for (size_t i = 0; i < specs.size(); ++i) {
        out[i].name = specs[i].name;
        out[i].shape = specs[i].shape;
        out[i].dtype = opt.dtype;
        out[i].data.resize(static_cast<size_t>(specs[i].numel()) * esz);
    }
    std::atomic<size_t> next{0};
    std::atomic<bool> failed{false};
    std::string error;
    auto worker = [&]() {
        std::vector<float> buf;
        try {
            for (;;) {
                size_t i = next.fetch_add(1);
                if (i >= specs.size() || failed) break;
                if (specs[i].init == SynthInit::CopyOf) continue;
                buf.resize(static_cast<size_t>(specs[i].numel()));
                fill_f32(specs[i], cfg, opt.seed, ema_of, buf.data());
                store(buf.data(), specs[i].numel(), opt.dtype, out[i].data.data());
            }
        } catch (const std::exception& e) {
            if (!failed.exchange(true)) error = e.what();
        }
    };
    unsigned nt = std::max(1u, std::min(4u, std::thread::hardware_concurrency()));
    std::vector<std::thread> threads;
    for (unsigned t = 1; t < nt; ++t) threads.emplace_back(worker);
    worker();
    for (auto& t : threads) t.join();
    if (failed) fail(error);
    for (size_t i = 0; i < specs.size(); ++i) {
        if (specs[i].init != SynthInit::CopyOf) continue;
        auto it = index.find(specs[i].copy_of);
        if (it == index.end()) fail("synth: ", specs[i].name, " copies missing ", specs[i].copy_of);
        out[i].data = out[it->second].data;
    }
    return out;
}

ModelConfig synth_config(const std::string& which, bool flower) {
    ModelConfig c;
    if (which == "tiny") {
        c = ModelConfig::tiny();
    } else if (which == "full") {
        c = ModelConfig::full();
        c.name = "full";
    } else {
        std::ifstream f(which);
        if (!f) fail("synth: --config must be tiny, full or a configuration JSON file; cannot open '", which, "'");
        nlohmann::json j;
        try {
            j = nlohmann::json::parse(f);
        } catch (const std::exception& e) {
            fail("config ", which, ": bad JSON: ", e.what());
        }
        std::vector<std::string> warnings;
        c = ModelConfig::from_json(j, which, &warnings);
        for (auto& w : warnings) std::fprintf(stderr, "warning: %s\n", w.c_str());
    }
    if (flower) {
        c.flower_mode = true;
        if (which == "tiny" || which == "full") c.name += "-flower";
    }
    c.validate("synth --config " + which);
    return c;
}

nlohmann::json synth_config_json(const ModelConfig& cfg, const SynthOptions& opt, size_t n_tensors,
                                 int64_t n_values) {
    nlohmann::json j = cfg.to_json();
    j["flower_mode"] = opt.flower || cfg.flower_mode;
    j["seed"] = opt.seed;
    j["n_tensors"] = n_tensors;
    j["n_values"] = n_values;
    return j;
}

namespace {
bool ends_with(const std::string& s, const std::string& suf) {
    return s.size() >= suf.size() && s.compare(s.size() - suf.size(), suf.size(), suf) == 0;
}
std::vector<TensorToWrite> as_write_list(const std::vector<SynthTensor>& ts) {
    std::vector<TensorToWrite> w;
    w.reserve(ts.size());
    for (const auto& t : ts) w.push_back(TensorToWrite{t.name, t.dtype, t.shape, t.data.data()});
    return w;
}
}  // namespace

SynthResult write_synth_checkpoint(const std::string& out, const ModelConfig& cfg_in, const SynthOptions& opt) {
    ModelConfig cfg = cfg_in;
    if (opt.flower) cfg.flower_mode = true;
    const bool st = ends_with(out, ".safetensors");
    const bool pt = ends_with(out, ".ckpt") || ends_with(out, ".pt") || ends_with(out, ".pth");
    if (!st && !pt) fail("synth: output ", out, " must end in .safetensors, .ckpt, .pt or .pth");
    if (opt.ema && !pt) fail("synth: --ema needs a .ckpt / .pt / .pth output (safetensors has no EMA list)");

    std::vector<SynthTensor> tensors = synth_tensors(cfg, opt, false);
    SynthResult r;
    r.n_tensors = tensors.size();
    // n_values counts parameters once: the tied embed_tokens alias is not counted (as the trained checkpoint's
    // configuration counts them).
    const std::vector<SynthSpec> specs = synth_layout(cfg, opt.flower);
    for (size_t i = 0; i < tensors.size(); ++i) {
        if (specs[i].init != SynthInit::CopyOf) r.n_values += specs[i].numel();
        r.bytes += tensors[i].data.size();
    }
    nlohmann::json cj = synth_config_json(cfg, opt, r.n_tensors, r.n_values);
    std::vector<TensorToWrite> list = as_write_list(tensors);
    if (st) {
        nlohmann::json meta = {{"format", "pt"}, {"config", cj.dump()}};
        write_safetensors(out, list, meta);
    } else if (opt.ema) {
        std::vector<SynthTensor> ema = synth_tensors(cfg, opt, true);
        std::vector<TensorToWrite> elist = as_write_list(ema);
        write_torch_checkpoint(out, list, cj, &elist);
    } else {
        write_torch_checkpoint(out, list, cj, nullptr);
    }
    r.config_path = out + ".config.json";
    AtomicFile f(r.config_path);
    std::string text = cj.dump(1) + "\n";
    f.write(text.data(), text.size());
    f.commit();
    return r;
}

}  // namespace tp
