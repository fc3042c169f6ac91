// thinkproprio convert: tiny safetensors / ckpt to every type (names, types, shapes, values within the quantization
// bound, metadata, precomputed tables), the trained tiny checkpoint, EMA, renames, config precedence, and every error
// case through the CLI (exit code 1, the message names the file and the tensor or key, nothing left behind).
#include <gtest/gtest.h>

#include <cmath>
#include <cstring>
#include <filesystem>
#include <set>

#include "converter/convert.h"
#include "converter/name_table.h"
#include "converter/synth.h"
#include "formats/checkpoint.h"
#include "formats/ggml_types.h"
#include "formats/gguf.h"
#include "runtime/config.h"
#include "tests/test_util.h"

using namespace tp;
using nlohmann::json;
namespace fs = std::filesystem;

namespace {

std::string tokenizer() { return tp_test::source_dir() + "/tests/data/florence2/tokenizer.json"; }  // committed
std::string trained_ckpt() { return tp_test::source_dir() + "/tests/data/trained-tiny/thinkproprio-tiny-toy.ckpt"; }

// Inputs shared by the tests, made once.
struct Inputs {
    std::string dir, st, ckpt, flower;
    Inputs() {
        dir = tp_test::temp_dir("convert_inputs");
        st = dir + "/tiny.safetensors";
        ckpt = dir + "/tiny.ckpt";
        flower = dir + "/flower.ckpt";
        SynthOptions o;
        o.seed = 7;
        write_synth_checkpoint(st, ModelConfig::tiny(), o);
        o.ema = true;
        write_synth_checkpoint(ckpt, ModelConfig::tiny(), o);
        SynthOptions f;
        f.seed = 8;
        f.flower = true;
        write_synth_checkpoint(flower, ModelConfig::tiny(), f);
    }
};
const Inputs& inputs() {
    static Inputs in;
    return in;
}

std::string q(const std::string& s) { return "'" + s + "'"; }

tp_test::RunResult convert(const std::string& in, const std::string& out, const std::string& extra = "") {
    return tp_test::run(tp_test::cli() + " convert " + q(in) + " --out " + q(out) + " --tokenizer " + q(tokenizer()) +
                        " " + extra);
}

std::vector<float> source_values(const SourceTensor& t, bool transpose) {
    std::vector<float> v(static_cast<size_t>(t.numel()));
    t.to_f32(v.data());
    if (!transpose) return v;
    const int64_t r = t.shape[0], c = t.shape[1];
    std::vector<float> tr(v.size());
    for (int64_t i = 0; i < r; ++i)
        for (int64_t k = 0; k < c; ++k) tr[k * r + i] = v[i * c + k];
    return tr;
}

std::vector<float> gguf_values(const GGUFTensorInfo& ti) {
    std::vector<float> v(static_cast<size_t>(ti.n_elements()));
    dequantize_row_ref(ti.type, ti.data, v.data(), ti.n_elements());
    return v;
}

GGMLType expected_type(const ExpectedTensor& e, GGMLType type, GGMLType embed) {
    GGMLType t = GGMLType::F32;
    if (e.rule->role == TensorRole::Matrix) t = type;
    if (e.rule->role == TensorRole::Embed) t = embed;
    int64_t ne0 = (e.rule->flags & kTranspose) ? e.shape[0] : e.shape.back();
    if ((t == GGMLType::Q8_0 || t == GGMLType::Q4_0) && ne0 % 32 != 0) t = GGMLType::F16;
    return t;
}

// Largest allowed |dequantized - source| for element i (blocks of 32 along ne0 for the block types).
void check_values(const std::string& name, GGMLType t, const std::vector<float>& src, const std::vector<float>& got) {
    ASSERT_EQ(src.size(), got.size()) << name;
    size_t bad = 0;
    for (size_t b0 = 0; b0 < src.size(); b0 += 32) {
        const size_t b1 = std::min(src.size(), b0 + 32);
        float amax = 0;
        for (size_t i = b0; i < b1; ++i) amax = std::max(amax, std::fabs(src[i]));
        for (size_t i = b0; i < b1; ++i) {
            const double x = src[i], d = got[i], err = std::fabs(d - x);
            double bound = 0;
            switch (t) {
                case GGMLType::F32: bound = 0; break;
                case GGMLType::F16: bound = std::fabs(x) * std::ldexp(1.0, -11) + 6e-8; break;
                case GGMLType::BF16: bound = std::fabs(x) * std::ldexp(1.0, -8) + 1e-38; break;
                case GGMLType::Q8_0: bound = amax * (0.5 / 127 + 1.0 / 1024) + 1e-12; break;
                case GGMLType::Q4_0: bound = amax * (1.0 / 8 + 1.0 / 512) + 1e-12; break;
                default: FAIL() << "type";
            }
            if (!(err <= bound) && bad++ < 3)  // a NaN in the file fails too
                ADD_FAILURE() << name << "[" << i << "] " << ggml_type_name(t) << ": source " << x << " file " << d
                              << " error " << err << " > bound " << bound;
        }
    }
    EXPECT_EQ(bad, 0u) << name;
    // Not trivially zero: the data really is the tensor.
    double ss = 0;
    for (float v : got) ss += double(v) * v;
    double s0 = 0;
    for (float v : src) s0 += double(v) * v;
    if (s0 > 0) {
        EXPECT_GT(ss, 0.25 * s0) << name;
    }
}

struct CheckOptions {
    GGMLType type = GGMLType::F32, embed = GGMLType::Q8_0;
    bool ema = false;
};

// Opens a converted file and checks it against the source checkpoint and config.
void check_gguf(const std::string& path, const std::string& src_path, const ModelConfig& cfg_in, CheckOptions o) {
    SCOPED_TRACE(path);
    GGUFReader r(path);
    auto ck = open_checkpoint(src_path);
    std::map<std::string, const SourceTensor*> src;
    for (size_t i = 0; i < ck->tensors.size(); ++i)
        src[ck->tensors[i].name] = o.ema ? &ck->ema_weights.at(i) : &ck->tensors[i];
    ModelConfig cfg = ModelConfig::from_gguf(r);
    ModelConfig want = cfg_in;
    want.name = cfg.name;
    EXPECT_EQ(cfg.to_json(), want.to_json());
    EXPECT_EQ(r.get_string("general.architecture"), "thinkproprio");
    EXPECT_EQ(r.alignment(), 32u);
    EXPECT_EQ(r.get_u64("general.quantization_version"), 2u);
    EXPECT_EQ(r.get_u64("thinkproprio.flow_token_id"), 51289u);
    EXPECT_EQ(r.get_string("thinkproprio.prompt_template"),
              "Agent Type: 1-arm Franka Panda, Action Space: Delta End-Effector,  Task Instruction: {instruction}");
    EXPECT_NE(r.get_string("thinkproprio.source").find(src_path), std::string::npos);
    auto toks = r.get_string_array("tokenizer.ggml.tokens");
    ASSERT_EQ(toks.size(), 51290u);
    EXPECT_EQ(toks[51289], "<Flow>");
    EXPECT_EQ(r.get_string("tokenizer.ggml.model"), "gpt2");

    NameTable table(cfg);
    std::set<std::string> from_source;
    size_t checked = 0;
    for (const ExpectedTensor& e : table.expected()) {
        const SourceTensor* s = nullptr;
        if (src.count(e.source)) s = src[e.source];
        if (!s && e.gguf == "t.tok_embd") s = src.at("vlm.language_model.model.encoder.embed_tokens.weight");
        const GGUFTensorInfo* ti = r.find_tensor(e.gguf);
        if (!s) {
            EXPECT_EQ(ti, nullptr) << e.gguf << " is not in the source";
            continue;
        }
        ASSERT_NE(ti, nullptr) << e.gguf;
        from_source.insert(e.gguf);
        const bool tr = (e.rule->flags & kTranspose) != 0;
        std::vector<int64_t> shape = e.shape;
        if (tr) std::swap(shape[0], shape[1]);
        EXPECT_EQ(ti->torch_shape(), shape) << e.gguf;
        GGMLType t = expected_type(e, o.type, o.embed);
        EXPECT_EQ(ti->type, t) << e.gguf;
        check_values(e.gguf, ti->type, source_values(*s, tr), gguf_values(*ti));
        ++checked;
    }
    EXPECT_GT(checked, 270u);
    // Nothing else but the precomputed tables.
    for (const auto& ti : r.tensors())
        if (!from_source.count(ti.name)) {
            EXPECT_EQ(ti.name.rfind("pre.", 0), 0u) << ti.name;
        }
    // The per-tensor error arrays describe exactly the converted tensors, and agree with the data.
    auto names = r.get_string_array("thinkproprio.quant.names");
    auto rmse = r.get_f32_array("thinkproprio.quant.rmse");
    auto mx = r.get_f32_array("thinkproprio.quant.max_abs");
    ASSERT_EQ(names.size(), from_source.size());
    ASSERT_EQ(rmse.size(), names.size());
    ASSERT_EQ(mx.size(), names.size());
    for (size_t i = 0; i < names.size(); ++i) {
        EXPECT_TRUE(from_source.count(names[i])) << names[i];
        const GGUFTensorInfo& ti = r.tensor(names[i]);
        std::vector<float> got = gguf_values(ti);
        // Recompute against the source.
        const ExpectedTensor* e = nullptr;
        for (const auto& x : table.expected())
            if (x.gguf == names[i]) e = &x;
        ASSERT_TRUE(e);
        const SourceTensor* s = src.count(e->source) ? src[e->source]
                                                     : src.at("vlm.language_model.model.encoder.embed_tokens.weight");
        std::vector<float> v = source_values(*s, (e->rule->flags & kTranspose) != 0);
        double ss = 0, es = 0, em = 0;
        for (size_t k = 0; k < v.size(); ++k) {
            ss += double(v[k]) * v[k];
            double d = std::fabs(double(got[k]) - v[k]);
            es += d * d;
            em = tp_test::max_nan(em, d);
        }
        const double rms = std::sqrt(ss / v.size());
        EXPECT_NEAR(rmse[i], std::sqrt(es / v.size()) / rms, 1e-6 + 1e-4 * rmse[i]) << names[i];
        EXPECT_NEAR(mx[i], em / rms, 1e-6 + 1e-4 * mx[i]) << names[i];
        if (ti.type == GGMLType::F32) {
            EXPECT_EQ(rmse[i], 0.0f) << names[i];
        }
        if (ti.type == GGMLType::Q8_0) {
            EXPECT_GT(rmse[i], 1e-4) << names[i];
            EXPECT_LT(rmse[i], 2e-2) << names[i];
        }
    }
    // Dropped: the keys inference never uses.
    auto dropped = r.get_string_array("thinkproprio.dropped");
    std::set<std::string> ds(dropped.begin(), dropped.end());
    std::set<std::string> in_source;
    for (const auto& t : ck->tensors) in_source.insert(t.name);
    // Each is dropped exactly when the source has it (the committed trained checkpoint is already pruned of them).
    for (const char* unused : {"vlm.language_model.final_logits_bias", "action_space_embedder.action_embeddings",
                               "adaln.joint_single.modCX.1.weight", "action_decoders.bimanual_nav.bias"})
        EXPECT_EQ(ds.count(unused), in_source.count(unused)) << unused;
    EXPECT_EQ(ds.count("action_decoders.eef_delta.bias"), 0u);
    EXPECT_EQ(from_source.size() + dropped.size(), ck->tensors.size());

    // Precomputed tables.
    EXPECT_NE(r.find_tensor("pre.freq_cond"), nullptr);
    EXPECT_NE(r.find_tensor("pre.cond"), nullptr);
    for (int b = 0; b < cfg.dit_layers; ++b) EXPECT_NE(r.find_tensor("pre.blk." + std::to_string(b) + ".mod"), nullptr);
    EXPECT_NE(r.find("thinkproprio.precomputed.t_grid"), nullptr);
    const GGUFTensorInfo* pg = r.find_tensor("pre.prop_guide");
    if (cfg.flower_mode) {
        EXPECT_EQ(pg, nullptr);
    } else {
        // rms(shared row V-1-b) * prop.guide_norm, from the full-precision source (spec 9.2 / 9.4).
        ASSERT_NE(pg, nullptr);
        ASSERT_EQ(pg->torch_shape(), (std::vector<int64_t>{cfg.n_bins, cfg.text_d}));
        const SourceTensor* emb = src.count("vlm.language_model.model.shared.weight")
                                      ? src["vlm.language_model.model.shared.weight"]
                                      : src["vlm.language_model.model.encoder.embed_tokens.weight"];
        std::vector<float> ev = source_values(*emb, false);
        std::vector<float> w(cfg.text_d, 1.0f);
        if (src.count("selector.prop.guide_norm.weight")) w = source_values(*src["selector.prop.guide_norm.weight"], false);
        std::vector<float> table_v = gguf_values(*pg);
        const int D = cfg.text_d;
        for (int b = 0; b < cfg.n_bins; b += 17) {
            const float* x = &ev[size_t(cfg.vocab_V - 1 - b) * D];
            double ms = 0;
            for (int d = 0; d < D; ++d) ms += double(x[d]) * x[d];
            const double inv = 1.0 / std::sqrt(ms / D + 1e-6);
            for (int d = 0; d < D; ++d)
                ASSERT_NEAR(table_v[size_t(b) * D + d], x[d] * inv * w[d], 1e-5) << "bin " << b << " dim " << d;
        }
    }
}

// The folder holds exactly these names (no output, no temporary file).
void expect_only(const std::string& dir, std::set<std::string> names) {
    auto l = tp_test::list_dir(dir);
    std::set<std::string> got(l.begin(), l.end());
    EXPECT_EQ(got, names);
}

// A writable copy of a checkpoint's tensors (for building variants).
struct Tensors {
    std::unique_ptr<Checkpoint> ck;
    std::vector<TensorToWrite> list;
    explicit Tensors(const std::string& path) : ck(open_checkpoint(path)) {
        for (auto& t : ck->tensors) list.push_back(TensorToWrite{t.name, t.dtype, t.shape, t.data});
    }
    void erase(const std::string& name) {
        list.erase(std::remove_if(list.begin(), list.end(), [&](auto& t) { return t.name == name; }), list.end());
    }
    TensorToWrite* find(const std::string& name) {
        for (auto& t : list)
            if (t.name == name) return &t;
        return nullptr;
    }
    void write(const std::string& path, bool with_config = true) const {
        json meta = json::object();
        if (with_config) meta = ck->metadata;
        write_safetensors(path, list, meta);
    }
};

struct Raw {  // a safetensors file as header JSON + data
    json header;
    std::string data;
    static Raw read(const std::string& path) {
        std::string f = tp_test::read_file(path);
        uint64_t n = 0;
        std::memcpy(&n, f.data(), 8);
        Raw r;
        r.header = json::parse(f.substr(8, n));
        r.data = f.substr(8 + n);
        return r;
    }
    void write(const std::string& path) const {
        std::string h = header.dump();
        uint64_t n = h.size();
        std::string out(reinterpret_cast<const char*>(&n), 8);
        tp_test::write_file(path, out + h + data);
    }
};

uint32_t crc32(const std::string& s) {
    uint32_t c = 0xFFFFFFFFu;
    for (unsigned char ch : s) {
        c ^= ch;
        for (int k = 0; k < 8; ++k) c = (c >> 1) ^ (0xEDB88320u & (0u - (c & 1u)));
    }
    return ~c;
}

// A minimal STORED zip (what torch.save writes, without the alignment padding).
std::string make_zip(const std::vector<std::pair<std::string, std::string>>& files) {
    auto u16 = [](std::string& s, uint16_t v) { s.append(reinterpret_cast<const char*>(&v), 2); };
    auto u32 = [](std::string& s, uint32_t v) { s.append(reinterpret_cast<const char*>(&v), 4); };
    std::string out, cd;
    for (auto& [name, data] : files) {
        const uint32_t off = static_cast<uint32_t>(out.size()), crc = crc32(data);
        u32(out, 0x04034b50u); u16(out, 20); u16(out, 0); u16(out, 0); u16(out, 0); u16(out, 0);
        u32(out, crc); u32(out, data.size()); u32(out, data.size());
        u16(out, name.size()); u16(out, 0);
        out += name + data;
        u32(cd, 0x02014b50u); u16(cd, 20); u16(cd, 20); u16(cd, 0); u16(cd, 0); u16(cd, 0); u16(cd, 0);
        u32(cd, crc); u32(cd, data.size()); u32(cd, data.size());
        u16(cd, name.size()); u16(cd, 0); u16(cd, 0); u16(cd, 0); u16(cd, 0); u32(cd, 0); u32(cd, off);
        cd += name;
    }
    const uint32_t cd_off = static_cast<uint32_t>(out.size());
    out += cd;
    u32(out, 0x06054b50u); u16(out, 0); u16(out, 0); u16(out, files.size()); u16(out, files.size());
    u32(out, cd.size()); u32(out, cd_off); u16(out, 0);
    return out;
}

// Runs a conversion that must fail: exit code 1, the message names every `needles`, nothing but `keep` remains.
void expect_failure(const std::string& dir, const std::string& in, const std::vector<std::string>& needles,
                    const std::string& extra = "", const std::string& label = "") {
    SCOPED_TRACE(label.empty() ? in : label);
    auto before = tp_test::list_dir(dir);
    auto r = convert(in, dir + "/out.gguf", extra);
    EXPECT_EQ(r.exit_code, 1) << r.out << r.err;
    for (const auto& n : needles) EXPECT_NE(r.err.find(n), std::string::npos) << "'" << n << "' not in: " << r.err;
    EXPECT_EQ(std::count(r.err.begin(), r.err.end(), '\n'), 1) << "one line: " << r.err;
    expect_only(dir, std::set<std::string>(before.begin(), before.end()));
}

}  // namespace

TEST(Convert, TinySafetensorsAndCkptToEveryType) {
    const Inputs& in = inputs();
    std::string dir = tp_test::temp_dir("convert_types");
    for (const std::string& src : {in.st, in.ckpt}) {
        for (const char* ty : {"f32", "f16", "bf16", "q8_0", "q4_0"}) {
            std::string out = dir + "/" + fs::path(src).extension().string().substr(1) + "-" + ty + ".gguf";
            auto r = convert(src, out, std::string("--type ") + ty);
            ASSERT_EQ(r.exit_code, 0) << r.out << r.err;
            EXPECT_TRUE(r.err.empty()) << r.err;  // not a terminal: no progress bar
            EXPECT_NE(r.out.find("convert: wrote " + out), std::string::npos) << r.out;
            EXPECT_NE(r.out.find("bits/weight"), std::string::npos);
            EXPECT_NE(r.out.find("peak RSS"), std::string::npos);
            EXPECT_NE(r.out.find("dropped 21 source tensors"), std::string::npos) << r.out;
            EXPECT_NE(r.out.find("final_logits_bias 1"), std::string::npos) << r.out;
            EXPECT_NE(r.out.find("q8_0"), std::string::npos) << "quant table: " << r.out;
            if (std::string(ty) == "q4_0") {
                EXPECT_NE(r.out.find("fallback: a.act_enc.fc1.weight"), std::string::npos) << r.out;
            }
            CheckOptions o;
            o.type = convert_type_from_name(ty);
            check_gguf(out, src, ModelConfig::tiny(), o);
        }
    }
}

// The converter streams tensor by tensor from the mapped input, so its peak resident memory stays below the
// checkpoint's size; a converter that held the input or the output whole would need at least the checkpoint's size.
// Measured by the kernel (wait4's ru_maxrss) on a checkpoint whose bulk is many small tensors (48 action blocks of
// width 256: 249 MiB), where the ~100 MiB fixed cost (tokenizer, code) does not hide the effect; the peak RSS the
// converter prints is checked against the same measurement.
TEST(Convert, PeakMemoryStaysBelowTheCheckpointSize) {
#if defined(__SANITIZE_ADDRESS__)
    // AddressSanitizer's shadow memory and freed-memory quarantine multiply the process's RSS (620 MiB for a 249 MiB
    // checkpoint under make test-sanitize): the converter's own footprint is measured by the plain build.
    GTEST_SKIP() << "peak RSS is not the converter's under AddressSanitizer (shadow memory, quarantine)";
#endif
    const std::string dir = tp_test::temp_dir("convert_rss");
    json cfg = ModelConfig::tiny().to_json();
    cfg["name"] = "rss-check";
    cfg["dit_dim"] = 256;
    cfg["dit_heads"] = 4;
    cfg["dit_head_dim"] = 64;
    cfg["dit_layers"] = 48;
    cfg["dit_mlp_hidden"] = 768;
    tp_test::write_file(dir + "/deep.json", cfg.dump());
    const std::string ck = dir + "/deep.safetensors";
    auto r = tp_test::run(tp_test::cli() + " synth --config '" + dir + "/deep.json' --seed 3 --out '" + ck + "'");
    ASSERT_EQ(r.exit_code, 0) << r.err;
    const double ck_mib = static_cast<double>(fs::file_size(ck)) / 1048576.0;
    ASSERT_GT(ck_mib, 200.0);
    long peak_kib = 0;
    r = tp_test::run_measured(tp_test::cli() + " convert '" + ck + "' --out '" + dir + "/deep.gguf' --type f32 " +
                                  "--embed-type f32 --tokenizer '" + tokenizer() + "'",
                              &peak_kib);
    ASSERT_EQ(r.exit_code, 0) << r.err;
    const double peak_mib = peak_kib / 1024.0;
    std::printf("checkpoint %.1f MiB, converter peak RSS %.1f MiB (%.2f of it)\n", ck_mib, peak_mib, peak_mib / ck_mib);
    EXPECT_LT(peak_mib, 0.8 * ck_mib);  // measured 0.62
    const size_t at = r.out.find("peak RSS ");
    ASSERT_NE(at, std::string::npos) << r.out;
    const double printed = std::stod(r.out.substr(at + 9));
    EXPECT_NEAR(printed, peak_mib, 0.05 * peak_mib + 2.0) << "the converter's own peak RSS line: " << r.out;
    fs::remove(ck);
    fs::remove(dir + "/deep.gguf");
}

TEST(Convert, EmbedTypeAndVerboseAndQuiet) {
    std::string dir = tp_test::temp_dir("convert_embed");
    for (const char* et : {"f32", "f16", "q4_0"}) {
        std::string out = dir + "/e-" + et + ".gguf";
        auto r = convert(inputs().st, out, std::string("--type q8_0 --verbose --embed-type ") + et);
        ASSERT_EQ(r.exit_code, 0) << r.err;
        EXPECT_NE(r.out.find("t.blk.1.ffn_down.weight"), std::string::npos) << "verbose lists tensors: " << r.out;
        CheckOptions o;
        o.type = GGMLType::Q8_0;
        o.embed = convert_type_from_name(et);
        check_gguf(out, inputs().st, ModelConfig::tiny(), o);
    }
    auto r = convert(inputs().st, dir + "/quiet.gguf", "--quiet");
    ASSERT_EQ(r.exit_code, 0) << r.err;
    EXPECT_EQ(r.out, "");
    EXPECT_EQ(r.err, "");
    EXPECT_TRUE(tp_test::file_exists(dir + "/quiet.gguf"));
    r = tp_test::run(tp_test::cli() + " convert " + inputs().st + " --out " + dir + "/x.gguf --type q5_0");
    EXPECT_EQ(r.exit_code, 2);
}

TEST(Convert, TrainedTinyCheckpointWrittenByTorch) {
    std::string dir = tp_test::temp_dir("convert_trained");
    std::string out = dir + "/trained.gguf";
    auto r = convert(trained_ckpt(), out, "--type f16");
    ASSERT_EQ(r.exit_code, 0) << r.out << r.err;
    EXPECT_NE(r.out.find("train_steps=1700"), std::string::npos) << "informational keys reported: " << r.out;
    EXPECT_EQ(r.out.find("warning"), std::string::npos) << r.out;
    EXPECT_NE(r.out.find("ThinkProprio"), std::string::npos) << r.out;
    json j = json::parse(tp_test::read_file(trained_ckpt() + ".config.json"));
    ModelConfig cfg = ModelConfig::from_json(j, "trained", nullptr);
    CheckOptions o;
    o.type = GGMLType::F16;
    check_gguf(out, trained_ckpt(), cfg, o);
    GGUFReader g(out);
    EXPECT_EQ(g.get_string("general.name"), "tiny");
    auto mean = g.get("thinkproprio.proprio_mean");
    ASSERT_EQ(mean.array.size(), 15u);
    EXPECT_EQ(mean.array[3].f, 3.1415926535893517);  // exact f64
    EXPECT_NE(g.find_tensor("t.flow_embd"), nullptr);
}

TEST(Convert, FlowerCheckpointAndModeInference) {
    std::string dir = tp_test::temp_dir("convert_flower");
    ModelConfig fc = ModelConfig::tiny();
    fc.flower_mode = true;
    auto r = convert(inputs().flower, dir + "/f.gguf", "--type q8_0");
    ASSERT_EQ(r.exit_code, 0) << r.err;
    EXPECT_NE(r.out.find("FLOWER"), std::string::npos) << r.out;
    CheckOptions o;
    o.type = GGMLType::Q8_0;
    check_gguf(dir + "/f.gguf", inputs().flower, fc, o);
    GGUFReader g(dir + "/f.gguf");
    EXPECT_EQ(g.find_tensor("t.flow_embd"), nullptr);  // FLOWER has no prompt_embeds in its state dict
    for (auto& t : g.tensors()) EXPECT_NE(t.name.rfind("s.", 0), 0u) << t.name;

    // A config without flower_mode: the mode follows the tensors.
    json j = json::parse(tp_test::read_file(inputs().flower + ".config.json"));
    j.erase("flower_mode");
    tp_test::write_file(dir + "/noflag.json", j.dump());
    r = convert(inputs().flower, dir + "/g.gguf", "--config " + dir + "/noflag.json");
    ASSERT_EQ(r.exit_code, 0) << r.err;
    EXPECT_TRUE(GGUFReader(dir + "/g.gguf").get_bool("thinkproprio.flower_mode"));
    json k = json::parse(tp_test::read_file(inputs().st + ".config.json"));
    k.erase("flower_mode");
    tp_test::write_file(dir + "/noflag2.json", k.dump());
    r = convert(inputs().st, dir + "/h.gguf", "--config " + dir + "/noflag2.json");
    ASSERT_EQ(r.exit_code, 0) << r.err;
    EXPECT_FALSE(GGUFReader(dir + "/h.gguf").get_bool("thinkproprio.flower_mode"));
}

TEST(Convert, EmaWeightsByStateDictOrder) {
    std::string dir = tp_test::temp_dir("convert_ema");
    auto r = convert(inputs().ckpt, dir + "/ema.gguf", "--ema --embed-type f32");
    ASSERT_EQ(r.exit_code, 0) << r.err;
    CheckOptions o;
    o.embed = GGMLType::F32;
    o.ema = true;
    check_gguf(dir + "/ema.gguf", inputs().ckpt, ModelConfig::tiny(), o);
    EXPECT_NE(GGUFReader(dir + "/ema.gguf").get_string("thinkproprio.source").find("EMA"), std::string::npos);
    // Without --ema the state dict is used, and the two differ.
    r = convert(inputs().ckpt, dir + "/sd.gguf", "--embed-type f32");
    ASSERT_EQ(r.exit_code, 0) << r.err;
    GGUFReader a(dir + "/ema.gguf"), b(dir + "/sd.gguf");
    EXPECT_NE(gguf_values(a.tensor("a.blk.0.ffn_gate.weight")), gguf_values(b.tensor("a.blk.0.ffn_gate.weight")));
    EXPECT_EQ(gguf_values(a.tensor("a.blk.0.rope_cos")), gguf_values(b.tensor("a.blk.0.rope_cos")));
}

TEST(Convert, HistoricalSpellingsAndMapFileGiveTheSameFile) {
    std::string dir = tp_test::temp_dir("convert_map");
    auto base = convert(inputs().st, dir + "/base.gguf", "--embed-type f32");
    ASSERT_EQ(base.exit_code, 0) << base.err;
    Tensors t(inputs().st);
    std::vector<std::string> names;
    for (auto& x : t.list) {
        std::string n = x.name;
        const std::string enc = "vlm.language_model.model.encoder.";
        if (n.rfind(enc, 0) == 0) n = "vlm.language_encoder." + n.substr(enc.size());
        for (auto [a, b] : {std::pair<std::string, std::string>{".mlp.fc1.", ".mlp.c_fc1."},
                            {".mlp.fc2.", ".mlp.c_fc2."}, {".mlp.proj.", ".mlp.c_proj."}})
            if (auto p = n.find(a); p != std::string::npos && n.rfind("dit.", 0) == 0) n.replace(p, a.size(), b);
        if (n == "dit.0.norm1.weight") n = "my_custom_norm";
        x.name = "agent." + n;
        names.push_back(x.name);
    }
    EXPECT_NE(std::find(names.begin(), names.end(), "agent.dit.1.mlp.c_fc2.weight"), names.end());
    t.write(dir + "/old.safetensors");
    tp_test::write_file(dir + "/renames.txt", "# extra renames\nagent.my_custom_norm  dit.0.norm1.weight   # a comment\n\n");
    auto r = convert(dir + "/old.safetensors", dir + "/old.gguf", "--embed-type f32 --map " + dir + "/renames.txt");
    ASSERT_EQ(r.exit_code, 0) << r.out << r.err;
    GGUFReader a(dir + "/base.gguf"), b(dir + "/old.gguf");
    ASSERT_EQ(a.tensors().size(), b.tensors().size());
    for (auto& ti : a.tensors()) {
        const GGUFTensorInfo* tj = b.find_tensor(ti.name);
        ASSERT_NE(tj, nullptr) << ti.name;
        ASSERT_EQ(ti.nbytes, tj->nbytes);
        EXPECT_EQ(0, std::memcmp(ti.data, tj->data, ti.nbytes)) << ti.name;
    }
    // Without the map the renamed selector tensor is unknown: an error naming it.
    std::string edir = tp_test::temp_dir("convert_map_err");
    fs::copy_file(dir + "/old.safetensors", edir + "/old.safetensors");
    expect_failure(edir, edir + "/old.safetensors", {"old.safetensors", "agent.my_custom_norm"});
    tp_test::write_file(edir + "/bad.map", "only_one_name\n");
    expect_failure(edir, edir + "/old.safetensors", {"bad.map", ":1"}, "--map " + edir + "/bad.map");
}

TEST(Convert, EmbedTokensAliasAlone) {
    std::string dir = tp_test::temp_dir("convert_alias");
    Tensors t(inputs().st);
    t.erase("vlm.language_model.model.shared.weight");
    t.write(dir + "/alias.safetensors");
    auto r = convert(dir + "/alias.safetensors", dir + "/alias.gguf", "--embed-type f32");
    ASSERT_EQ(r.exit_code, 0) << r.err;
    EXPECT_NE(r.out.find("tied alias"), std::string::npos) << r.out;
    CheckOptions o;
    o.embed = GGMLType::F32;
    check_gguf(dir + "/alias.gguf", dir + "/alias.safetensors", ModelConfig::tiny(), o);
}

TEST(Convert, ConfigPrecedence) {
    std::string dir = tp_test::temp_dir("convert_prec");
    auto name_of = [&](const std::string& in, const std::string& extra, std::string* out_text = nullptr) {
        auto r = convert(in, dir + "/p.gguf", extra);
        EXPECT_EQ(r.exit_code, 0) << r.err;
        if (out_text) *out_text = r.out;
        return GGUFReader(dir + "/p.gguf").get_string("general.name");
    };
    // safetensors __metadata__.config (no sidecar).
    fs::create_symlink(inputs().st, dir + "/m.safetensors");
    std::string text;
    EXPECT_EQ(name_of(dir + "/m.safetensors", "", &text), "tiny");
    EXPECT_NE(text.find("__metadata__.config"), std::string::npos) << text;
    // Sidecar beats the metadata.
    json j = json::parse(tp_test::read_file(inputs().st + ".config.json"));
    j["name"] = "from-sidecar";
    tp_test::write_file(dir + "/m.safetensors.config.json", j.dump());
    EXPECT_EQ(name_of(dir + "/m.safetensors", ""), "from-sidecar");
    // --config beats both.
    j["name"] = "from-flag";
    tp_test::write_file(dir + "/flag.json", j.dump());
    EXPECT_EQ(name_of(dir + "/m.safetensors", "--config " + dir + "/flag.json"), "from-flag");
    // Lightning hyper_parameters (no sidecar).
    fs::create_symlink(inputs().ckpt, dir + "/h.ckpt");
    EXPECT_EQ(name_of(dir + "/h.ckpt", "", &text), "tiny");
    EXPECT_NE(text.find("hyper_parameters"), std::string::npos) << text;
    // Unknown keys: warnings, never silent.
    j["my_new_key"] = 3;
    tp_test::write_file(dir + "/unk.json", j.dump());
    name_of(dir + "/m.safetensors", "--config " + dir + "/unk.json", &text);
    EXPECT_NE(text.find("warning"), std::string::npos) << text;
    EXPECT_NE(text.find("my_new_key"), std::string::npos) << text;
}

TEST(Convert, StatsFile) {
    std::string dir = tp_test::temp_dir("convert_stats");
    json s = {{"proprio_mean", json::array()}, {"proprio_std", json::array()}, {"q_min", -2.5}, {"n_bins", 128}};
    for (int i = 0; i < 15; ++i) {
        s["proprio_mean"].push_back(0.1 * i);
        s["proprio_std"].push_back(0.5 + i);
    }
    tp_test::write_file(dir + "/stats.json", s.dump());
    auto r = convert(inputs().st, dir + "/s.gguf", "--stats " + dir + "/stats.json");
    ASSERT_EQ(r.exit_code, 0) << r.err;
    GGUFReader g(dir + "/s.gguf");
    ModelConfig c = ModelConfig::from_gguf(g);
    EXPECT_DOUBLE_EQ(c.proprio_mean[14], 1.4000000000000001);
    EXPECT_DOUBLE_EQ(c.proprio_std[3], 3.5);
    EXPECT_EQ(c.q_min, -2.5);
    EXPECT_EQ(c.q_max, 3.0);
    EXPECT_EQ(c.n_bins, 128);
    EXPECT_EQ(g.tensor("pre.prop_guide").torch_shape(), (std::vector<int64_t>{128, 64}));
    // Wrong length (config d_q = 15) and an unknown key.
    s["proprio_mean"] = json::array({0.0, 1.0});
    s["proprio_std"] = json::array({1.0, 1.0});
    tp_test::write_file(dir + "/short.json", s.dump());
    std::string edir = tp_test::temp_dir("convert_stats_err");
    fs::create_symlink(inputs().st, edir + "/t.safetensors");
    fs::copy_file(inputs().st + ".config.json", edir + "/t.safetensors.config.json");
    expect_failure(edir, edir + "/t.safetensors", {"short.json", "d_q"}, "--stats " + dir + "/short.json");
    s = {{"proprio_mean", json::array()}, {"proprio_std", json::array()}, {"colour", "red"}};
    for (int i = 0; i < 15; ++i) {
        s["proprio_mean"].push_back(0.0);
        s["proprio_std"].push_back(1.0);
    }
    tp_test::write_file(dir + "/extra.json", s.dump());
    r = convert(inputs().st, dir + "/s2.gguf", "--stats " + dir + "/extra.json");
    ASSERT_EQ(r.exit_code, 0) << r.err;
    EXPECT_NE(r.out.find("colour"), std::string::npos) << r.out;
}

TEST(Convert, UnknownTensorIsAnErrorUnlessAllowed) {
    std::string dir = tp_test::temp_dir("convert_unknown");
    Tensors t(inputs().st);
    t.list.push_back(t.list.front());
    t.list.back().name = "mystery.head.weight";
    t.write(dir + "/u.safetensors");
    expect_failure(dir, dir + "/u.safetensors", {"u.safetensors", "mystery.head.weight", "--allow-unknown"});
    auto r = convert(dir + "/u.safetensors", dir + "/u.gguf", "--allow-unknown");
    ASSERT_EQ(r.exit_code, 0) << r.err;
    EXPECT_NE(r.out.find("warning"), std::string::npos);
    auto d = GGUFReader(dir + "/u.gguf").get_string_array("thinkproprio.dropped");
    EXPECT_NE(std::find(d.begin(), d.end(), "mystery.head.weight"), d.end());
}

TEST(Convert, UnknownPickleGlobalsAreAnErrorUnlessAllowed) {
    std::string dir = tp_test::temp_dir("convert_pickle_globals");
    const std::string ck = tp_test::source_dir() + "/tests/data/torch/unknown_globals.ckpt";  // OmegaConf etc.
    auto strict = convert(ck, dir + "/x.gguf", "");
    EXPECT_EQ(strict.exit_code, 1);
    EXPECT_NE(strict.err.find("forbidden global 'omegaconf.dictconfig.DictConfig'"), std::string::npos) << strict.err;
    auto lenient = convert(ck, dir + "/x.gguf", "--allow-unknown-pickle-globals");
    // the pickle now loads (globals inert, their values dropped with warnings); the toy file is no model, so the
    // conversion still fails later, on its configuration, and leaves no file
    EXPECT_EQ(lenient.exit_code, 1);
    EXPECT_EQ(lenient.err.find("forbidden global"), std::string::npos) << lenient.err;
    EXPECT_NE((lenient.out + lenient.err).find("not on the allow-list: not called"), std::string::npos);
    EXPECT_FALSE(tp_test::file_exists(dir + "/x.gguf"));
}

TEST(Convert, FileFormatErrors) {
    std::string st = tp_test::read_file(inputs().st);
    std::string side = tp_test::read_file(inputs().st + ".config.json");
    auto case_dir = [&](const std::string& tag, const std::string& contents, const std::string& ext) {
        std::string d = tp_test::temp_dir(tag);
        tp_test::write_file(d + "/in" + ext, contents);
        tp_test::write_file(d + "/in" + ext + ".config.json", side);
        return d;
    };
    {  // truncated safetensors
        std::string d = case_dir("err_trunc", st.substr(0, st.size() / 2), ".safetensors");
        expect_failure(d, d + "/in.safetensors", {"in.safetensors"}, "", "truncated");
    }
    {  // bad header length
        std::string s = st;
        uint64_t n = 1ull << 40;
        std::memcpy(&s[0], &n, 8);
        std::string d = case_dir("err_hlen", s, ".safetensors");
        expect_failure(d, d + "/in.safetensors", {"in.safetensors", "header length"}, "", "header length");
    }
    {  // bad JSON in the header
        std::string s = st;
        s[9] = '#';
        std::string d = case_dir("err_json", s, ".safetensors");
        expect_failure(d, d + "/in.safetensors", {"in.safetensors", "JSON"}, "", "bad json");
    }
    {  // unknown dtype
        Raw r = Raw::read(inputs().st);
        r.header["cond_linear.weight"]["dtype"] = "F7";
        std::string d = tp_test::temp_dir("err_dtype");
        r.write(d + "/in.safetensors");
        tp_test::write_file(d + "/in.safetensors.config.json", side);
        expect_failure(d, d + "/in.safetensors", {"in.safetensors", "cond_linear.weight", "F7"}, "", "dtype");
    }
    {  // a non-float dtype the reader accepts but the converter cannot use
        Raw r = Raw::read(inputs().st);
        r.header["cond_norm.weight"]["dtype"] = "I32";
        std::string d = tp_test::temp_dir("err_i32");
        r.write(d + "/in.safetensors");
        tp_test::write_file(d + "/in.safetensors.config.json", side);
        expect_failure(d, d + "/in.safetensors", {"in.safetensors", "cond_norm.weight", "I32"}, "", "int dtype");
    }
    {  // header shape disagrees with its data_offsets
        Raw r = Raw::read(inputs().st);
        r.header["cond_linear.weight"]["shape"] = json::array({64, 65});
        std::string d = tp_test::temp_dir("err_shape_hdr");
        r.write(d + "/in.safetensors");
        tp_test::write_file(d + "/in.safetensors.config.json", side);
        expect_failure(d, d + "/in.safetensors", {"in.safetensors", "cond_linear.weight"}, "", "offsets");
    }
    {  // truncated ckpt
        std::string c = tp_test::read_file(inputs().ckpt);
        std::string d = case_dir("err_ckpt", c.substr(0, c.size() - 1000), ".ckpt");
        expect_failure(d, d + "/in.ckpt", {"in.ckpt"}, "", "truncated ckpt");
    }
    {  // a pickle asking for a forbidden global: os.system("echo pwned")
        std::string pkl = std::string("\x80\x02", 2) + "cos\nsystem\nq\x00X\x0b\x00\x00\x00" "echo pwned" "\x85R.";
        std::string d = tp_test::temp_dir("err_pickle");
        tp_test::write_file(d + "/evil.ckpt",
                            make_zip({{"archive/data.pkl", pkl}, {"archive/version", "3\n"}}));
        expect_failure(d, d + "/evil.ckpt", {"evil.ckpt", "os", "system"}, "", "pickle");
    }
    {  // a NaN weight
        Raw r = Raw::read(inputs().st);
        auto off = r.header["dit.0.mlp.proj.weight"]["data_offsets"][0].get<size_t>();
        float nan = std::nanf("");
        std::memcpy(&r.data[off + 4 * 5], &nan, 4);
        std::string d = tp_test::temp_dir("err_nan");
        r.write(d + "/in.safetensors");
        tp_test::write_file(d + "/in.safetensors.config.json", side);
        expect_failure(d, d + "/in.safetensors", {"in.safetensors", "dit.0.mlp.proj.weight"}, "", "nan");
    }
    {  // an output folder that does not exist: refused before any work
        auto r = tp_test::run(tp_test::cli() + " convert " + inputs().st + " --out /nonexistent-folder/x.gguf --tokenizer " +
                              tokenizer());
        EXPECT_EQ(r.exit_code, 1);
        EXPECT_NE(r.err.find("/nonexistent-folder"), std::string::npos) << r.err;
    }
    {  // --ema on a file without EMA weights
        std::string d = tp_test::temp_dir("err_noema");
        fs::create_symlink(inputs().st, d + "/in.safetensors");
        expect_failure(d, d + "/in.safetensors", {"in.safetensors", "EMA"}, "--ema", "no ema");
    }
}

TEST(Convert, TensorAndConfigErrors) {
    std::string side = tp_test::read_file(inputs().st + ".config.json");
    json cfg = json::parse(side);
    auto with_tensors = [&](const std::string& tag, const std::function<void(Tensors&)>& edit, bool sidecar = true) {
        std::string d = tp_test::temp_dir(tag);
        Tensors t(inputs().st);
        edit(t);
        t.write(d + "/in.safetensors", sidecar);
        if (sidecar) tp_test::write_file(d + "/in.safetensors.config.json", side);
        return d;
    };
    {  // shape mismatch against the config
        std::string d = with_tensors("err_shape", [](Tensors& t) { t.find("cond_linear.weight")->shape = {64, 32}; });
        expect_failure(d, d + "/in.safetensors", {"in.safetensors", "cond_linear.weight", "text_d", "[64,32]"}, "",
                       "shape vs config");
    }
    {  // missing required tensor
        std::string d = with_tensors("err_missing", [](Tensors& t) { t.erase("dit.1.mlp.proj.weight"); });
        expect_failure(d, d + "/in.safetensors", {"in.safetensors", "missing", "dit.1.mlp.proj.weight"}, "",
                       "missing");
    }
    {  // no configuration anywhere: the full-size defaults do not fit a tiny checkpoint; the error says so
        std::string d = with_tensors("err_noconfig", [](Tensors&) {}, false);
        expect_failure(d, d + "/in.safetensors", {"in.safetensors", "--config"}, "", "no config");
    }
    std::string d = tp_test::temp_dir("err_config");
    fs::create_symlink(inputs().st, d + "/in.safetensors");
    fs::create_symlink(inputs().flower, d + "/fl.ckpt");
    auto bad_config = [&](const std::string& file, json patch, const std::vector<std::string>& needles,
                          const std::string& label) {
        json j = cfg;
        j.update(patch);
        tp_test::write_file(d + "/" + file, j.dump());
        std::vector<std::string> n = needles;
        n.push_back(file);
        expect_failure(d, d + "/in.safetensors", n, "--config " + d + "/" + file, label);
    };
    bad_config("dims.json", {{"davit_dims", {16, 48, 64, 128}}},
               {"davit_dims[1]", "vlm.vision_tower.convs.1.proj.weight"}, "davit dims");
    bad_config("text.json", {{"text_d", 32}, {"text_heads", 4}}, {"text_d"}, "text_d");
    bad_config("dit.json", {{"dit_dim", 128}, {"dit_head_dim", 32}}, {"dit_dim"}, "dit_dim");
    bad_config("hd.json", {{"dit_heads", 8}, {"dit_head_dim", 8}}, {"dit_head_dim", "q_norm"}, "head dim");
    bad_config("layers1.json", {{"dit_layers", 1}}, {"dit_layers", "dit.1."}, "fewer dit layers");
    bad_config("layers3.json", {{"dit_layers", 3}}, {"dit.2.", "missing"}, "more dit layers");
    bad_config("depths.json", {{"davit_depths", {1, 1, 1, 1}}}, {"davit_depths[2]", "blocks.2.1"}, "depths");
    bad_config("tl.json", {{"text_layers", 1}}, {"text_layers", "layers.1."}, "text layers");
    bad_config("lora.json", {{"lora_dim", 32}}, {"lora_dim", "adaLN_modulation"}, "lora");
    bad_config("mlp.json", {{"dit_mlp_hidden", 512}}, {"dit_mlp_hidden"}, "mlp hidden");
    bad_config("vocab.json", {{"vocab_rows", 51289}}, {"vocab_rows"}, "vocab rows");
    bad_config("prenorm.json", {{"patch_prenorm", {false, false, true, true}}}, {"patch_prenorm[1]"}, "prenorm");
    bad_config("heads.json", {{"davit_heads", {1, 2, 3, 8}}}, {"davit_heads"}, "heads divide");
    bad_config("dq.json", {{"d_q", 9}}, {"proprio_mean", "d_q"}, "d_q vs stats");
    bad_config("fm.json", {{"flower_mode", true}}, {"flower_mode", "selector."}, "flower_mode vs selector");
    bad_config("type.json", {{"dit_layers", "two"}}, {"dit_layers"}, "type error");
    // A ThinkProprio config for a FLOWER checkpoint.
    json j = cfg;
    j["flower_mode"] = false;
    tp_test::write_file(d + "/tp.json", j.dump());
    expect_failure(d, d + "/fl.ckpt", {"flower_mode", "selector.ctx_proj.weight", "tp.json"}, "--config " + d + "/tp.json",
                   "thinkproprio config, flower tensors");
    // Bad JSON / missing config file.
    tp_test::write_file(d + "/broken.json", "{\"davit_dims\": [16, 32,");
    expect_failure(d, d + "/in.safetensors", {"broken.json", "JSON"}, "--config " + d + "/broken.json", "bad json");
    expect_failure(d, d + "/in.safetensors", {"nosuch.json"}, "--config " + d + "/nosuch.json", "no config file");
    // Missing tokenizer: says where it looked.
    {
        auto before = tp_test::list_dir(d);
        auto r = tp_test::run(tp_test::cli() + " convert " + d + "/in.safetensors --out " + d + "/o.gguf");
        EXPECT_EQ(r.exit_code, 1);
        EXPECT_NE(r.err.find("--tokenizer"), std::string::npos) << r.err;
        EXPECT_NE(r.err.find(d + "/tokenizer.json"), std::string::npos) << r.err;
        expect_only(d, std::set<std::string>(before.begin(), before.end()));
        r = tp_test::run(tp_test::cli() + " convert " + d + "/in.safetensors --out " + d + "/o.gguf --tokenizer " + d +
                         "/none.json");
        EXPECT_EQ(r.exit_code, 1);
        EXPECT_NE(r.err.find("none.json"), std::string::npos) << r.err;
        expect_only(d, std::set<std::string>(before.begin(), before.end()));
    }
}
