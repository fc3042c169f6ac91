// thinkproprio synth: determinism, key set (equal to the trained tiny checkpoint's), scales, buffers, formats.
#include <gtest/gtest.h>

#include <cmath>
#include <cstring>
#include <map>
#include <set>

#include "converter/synth.h"
#include "formats/checkpoint.h"
#include "formats/ggml_types.h"
#include "tests/test_util.h"

using namespace tp;

namespace {

std::string trained_ckpt() { return tp_test::source_dir() + "/tests/data/trained-tiny/thinkproprio-tiny-toy.ckpt"; }

std::vector<float> values(const SourceTensor& t) {
    std::vector<float> v(static_cast<size_t>(t.numel()));
    t.to_f32(v.data());
    return v;
}

double stddev(const std::vector<float>& v, double* mean_out = nullptr) {
    double m = 0, s = 0;
    for (float x : v) m += x;
    m /= v.size();
    for (float x : v) s += (x - m) * (x - m);
    if (mean_out) *mean_out = m;
    return std::sqrt(s / v.size());
}

const std::string& tiny_st() {  // one tiny safetensors for the value tests
    static std::string path;
    if (path.empty()) {
        std::string dir = tp_test::temp_dir("synth_values");
        path = dir + "/tiny.safetensors";
        SynthOptions o;
        o.seed = 7;
        write_synth_checkpoint(path, ModelConfig::tiny(), o);
    }
    return path;
}

}  // namespace

TEST(Synth, SplitMix64MatchesTheReferenceSequence) {
    // Published splitmix64 outputs for state 0 (Vigna's reference implementation).
    SplitMix64 g(0);
    EXPECT_EQ(g.next(), 0xE220A8397B1DCDAFULL);
    EXPECT_EQ(g.next(), 0x6E789E6AA1B965F4ULL);
    EXPECT_EQ(g.next(), 0x06C45D188009454FULL);
    // Box-Muller normals: mean 0, std 1.
    SplitMix64 h(123);
    double s = 0, s2 = 0;
    const int n = 200000;
    for (int i = 0; i < n; ++i) {
        double z = h.normal();
        s += z;
        s2 += z * z;
    }
    EXPECT_NEAR(s / n, 0.0, 0.01);
    EXPECT_NEAR(s2 / n, 1.0, 0.01);
    EXPECT_NE(synth_stream_seed(7, "a"), synth_stream_seed(7, "b"));
    EXPECT_NE(synth_stream_seed(7, "a"), synth_stream_seed(8, "a"));
}

TEST(Synth, CliIsDeterministicPerSeed) {
    std::string dir = tp_test::temp_dir("synth_det");
    for (const char* ext : {".safetensors", ".ckpt"}) {
        auto a = tp_test::run(tp_test::cli() + " synth --config tiny --seed 7 --out " + dir + "/a" + ext);
        auto b = tp_test::run(tp_test::cli() + " synth --config tiny --seed 7 --out " + dir + "/b" + ext);
        auto c = tp_test::run(tp_test::cli() + " synth --config tiny --seed 8 --out " + dir + "/c" + ext);
        ASSERT_EQ(a.exit_code, 0) << a.err;
        ASSERT_EQ(b.exit_code, 0) << b.err;
        ASSERT_EQ(c.exit_code, 0) << c.err;
        std::string fa = tp_test::read_file(dir + "/a" + ext), fb = tp_test::read_file(dir + "/b" + ext),
                    fc = tp_test::read_file(dir + "/c" + ext);
        EXPECT_GT(fa.size(), 1000000u);
        EXPECT_TRUE(fa == fb) << ext << ": same seed must give a byte-identical file";
        EXPECT_FALSE(fa == fc) << ext << ": different seeds must differ";
        EXPECT_EQ(tp_test::read_file(dir + "/a" + ext + ".config.json"),
                  tp_test::read_file(dir + "/b" + ext + ".config.json"));
    }
}

// The trained checkpoint's full key set (its 308 keys and shapes in file order, recorded when the committed copy was
// pruned: tests/data/trained-tiny/*.original-keys.json) is synth's layout, in the same (module registration) order;
// the committed, pruned file holds exactly the keys not flagged as dropped.
TEST(Synth, KeySetEqualsTheTrainedTinyCheckpoint) {
    const auto original = nlohmann::json::parse(tp_test::read_file(trained_ckpt() + ".original-keys.json"));
    auto pruned = open_checkpoint(trained_ckpt());
    auto ours = open_checkpoint(tiny_st());
    ASSERT_EQ(original.size(), 308u);
    std::vector<SynthSpec> layout = synth_layout(ModelConfig::tiny(), false);
    ASSERT_EQ(layout.size(), original.size());
    ASSERT_EQ(ours->tensors.size(), original.size());
    size_t kept = 0;
    for (size_t i = 0; i < layout.size(); ++i) {
        const std::string name = original[i][0];
        const auto shape = original[i][1].get<std::vector<int64_t>>();
        EXPECT_EQ(layout[i].name, name) << i;
        EXPECT_EQ(layout[i].shape, shape) << name;
        EXPECT_EQ(ours->tensors[i].name, name) << i;
        EXPECT_EQ(ours->tensors[i].shape, shape) << name;
        if (original[i][2].get<bool>()) continue;  // dropped from the committed copy
        ASSERT_LT(kept, pruned->tensors.size());
        EXPECT_EQ(pruned->tensors[kept].name, name) << "pruned file, position " << kept;
        EXPECT_EQ(pruned->tensors[kept].shape, shape) << name;
        ++kept;
    }
    EXPECT_EQ(kept, pruned->tensors.size());
}

TEST(Synth, FlowerVariantHasNoSelectorAndNoPromptEmbeds) {
    auto tp_layout = synth_layout(ModelConfig::tiny(), false);
    auto fl_layout = synth_layout(ModelConfig::tiny(), true);
    std::set<std::string> tp_names, fl_names;
    for (auto& s : tp_layout) tp_names.insert(s.name);
    for (auto& s : fl_layout) fl_names.insert(s.name);
    std::set<std::string> removed;
    for (auto& n : tp_names)
        if (!fl_names.count(n)) removed.insert(n);
    EXPECT_EQ(removed.size(), 8u);
    for (auto& n : removed) EXPECT_TRUE(n.rfind("selector.", 0) == 0 || n == "prompt_embeds") << n;
    for (auto& n : fl_names) EXPECT_TRUE(tp_names.count(n)) << n;

    std::string dir = tp_test::temp_dir("synth_flower");
    auto r = tp_test::run(tp_test::cli() + " synth --config tiny --seed 8 --flower --out " + dir + "/f.ckpt");
    ASSERT_EQ(r.exit_code, 0) << r.err;
    auto ck = open_checkpoint(dir + "/f.ckpt");
    EXPECT_EQ(ck->tensors.size(), fl_layout.size());
    ASSERT_TRUE(ck->config.has_value());
    EXPECT_EQ((*ck->config)["flower_mode"], true);
    auto side = nlohmann::json::parse(tp_test::read_file(dir + "/f.ckpt.config.json"));
    EXPECT_EQ(side["flower_mode"], true);
    EXPECT_EQ(side["seed"], 8);
}

TEST(Synth, ConfigJsonIsTheTinyConfigurationWithProvenance) {
    auto ck = open_checkpoint(tiny_st());
    auto side = nlohmann::json::parse(tp_test::read_file(tiny_st() + ".config.json"));
    ASSERT_TRUE(ck->config.has_value());
    EXPECT_EQ(*ck->config, side);  // __metadata__.config == sidecar
    std::vector<std::string> warnings;
    ModelConfig c = ModelConfig::from_json(side, "sidecar", &warnings);
    EXPECT_TRUE(warnings.empty());
    EXPECT_EQ(c.to_json(), ModelConfig::tiny().to_json());
    EXPECT_EQ(side["seed"], 7);
    EXPECT_EQ(side["n_tensors"], 308);
    // Parameters counted once (the tied alias is not counted), as the trained checkpoint's config does.
    int64_t n = 0;
    for (auto& t : ck->tensors)
        if (t.name != "vlm.language_model.model.encoder.embed_tokens.weight") n += t.numel();
    EXPECT_EQ(side["n_values"].get<int64_t>(), n);
    EXPECT_EQ(n, 4615577);  // = the trained tiny checkpoint's n_values
}

TEST(Synth, BuffersAreTheTrueRopeAndCosineTables) {
    auto ck = open_checkpoint(tiny_st());
    const ModelConfig c = ModelConfig::tiny();
    const SourceTensor* cs = ck->find("dit.1.self_attn.cos");
    const SourceTensor* sn = ck->find("dit.1.self_attn.sin");
    ASSERT_TRUE(cs && sn);
    ASSERT_EQ(cs->shape, (std::vector<int64_t>{100, 8}));
    auto vc = values(*cs), vs = values(*sn);
    for (int p = 0; p < 100; ++p)
        for (int i = 0; i < 8; ++i) {
            double ang = p * std::pow(32.0, -2.0 * i / 16.0);
            EXPECT_NEAR(vc[p * 8 + i], std::cos(ang), 2e-5) << p << "," << i;
            EXPECT_NEAR(vs[p * 8 + i], std::sin(ang), 2e-5) << p << "," << i;
        }
    const SourceTensor* te = ck->find("vlm.visual_temporal_embed.pos_idx_to_embed");
    ASSERT_TRUE(te);
    ASSERT_EQ(te->shape, (std::vector<int64_t>{100, 128}));
    auto vt = values(*te);
    for (int ch = 0; ch < 128; ++ch) EXPECT_EQ(vt[ch], ch % 2 ? 1.0f : 0.0f);  // row 0 = [0,1,0,1,...]
    for (int p : {1, 37, 99})
        for (int i = 0; i < 64; ++i) {
            double f = p * std::exp(-std::log(10000.0) * 2 * i / 128.0);
            EXPECT_NEAR(vt[p * 128 + 2 * i], std::sin(f), 1e-4);
            EXPECT_NEAR(vt[p * 128 + 2 * i + 1], std::cos(f), 1e-4);
        }
    (void)c;
}

TEST(Synth, WeightsHaveSaneNonZeroScales) {
    auto ck = open_checkpoint(tiny_st());
    auto get = [&](const std::string& n) {
        const SourceTensor* t = ck->find(n);
        EXPECT_TRUE(t) << n;
        return t ? values(*t) : std::vector<float>{};
    };
    double m;
    // Linear weights ~ N(0, 1/fan_in).
    EXPECT_NEAR(stddev(get("dit.0.mlp.fc1.weight"), &m), 1.0 / 8.0, 0.01);
    EXPECT_NEAR(m, 0.0, 0.01);
    EXPECT_NEAR(stddev(get("vlm.language_model.model.encoder.layers.1.fc2.weight")), 1.0 / std::sqrt(128.0), 0.005);
    // image_projection is x·W [in=128, out=64]: fan_in 128.
    EXPECT_NEAR(stddev(get("vlm.image_projection")), 1.0 / std::sqrt(128.0), 0.005);
    // Non-zero adaLN weights (both the global modCX and the per-block low-rank pair).
    EXPECT_NEAR(stddev(get("adaln.eef_delta.modCX.1.weight")), 0.5 / 8.0, 0.005);
    EXPECT_GT(stddev(get("dit.1.adaLN_modulation.2.weight")), 0.05);
    EXPECT_GT(stddev(get("dit.1.adaLN_modulation.1.weight")), 0.05);
    // Norm weights 1 + small noise.
    double sd = stddev(get("dit.0.norm1.weight"), &m);
    EXPECT_NEAR(m, 1.0, 0.03);
    EXPECT_GT(sd, 0.01);
    EXPECT_LT(sd, 0.1);
    // Embeddings large enough that text tokens matter; the alias is a byte copy; the bias buffer is zero.
    auto shared = get("vlm.language_model.model.shared.weight");
    EXPECT_NEAR(stddev(shared), 0.5, 0.01);
    EXPECT_EQ(shared, get("vlm.language_model.model.encoder.embed_tokens.weight"));
    for (float x : get("vlm.language_model.final_logits_bias")) ASSERT_EQ(x, 0.0f);
    // prompt_embeds is its own value, not the checkpoint row 51289 (as FLOWER's captured <Flow> embedding).
    auto pe = get("prompt_embeds");
    ASSERT_EQ(pe.size(), 64u);
    EXPECT_NE(0, std::memcmp(pe.data(), &shared[51289 * 64], 64 * sizeof(float)));
    EXPECT_GT(stddev(pe), 0.2);
    // Different tensors get different streams.
    EXPECT_NE(get("dit.0.cross_attn.q_proj.weight"), get("dit.0.cross_attn.k_proj.weight"));
}

TEST(Synth, HalfPrecisionOutputRoundsTheF32Values) {
    SynthOptions o;
    o.seed = 3;
    auto f32 = synth_tensors(ModelConfig::tiny(), o);
    o.dtype = DType::F16;
    auto f16 = synth_tensors(ModelConfig::tiny(), o);
    o.dtype = DType::BF16;
    auto bf16 = synth_tensors(ModelConfig::tiny(), o);
    ASSERT_EQ(f32.size(), f16.size());
    for (size_t i = 0; i < f32.size(); i += 7) {
        const float* a = reinterpret_cast<const float*>(f32[i].data.data());
        const uint16_t* h = reinterpret_cast<const uint16_t*>(f16[i].data.data());
        const uint16_t* b = reinterpret_cast<const uint16_t*>(bf16[i].data.data());
        ASSERT_EQ(f16[i].data.size() * 2, f32[i].data.size());
        for (size_t k = 0; k < f32[i].data.size() / 4; k += 13) {
            ASSERT_EQ(h[k], fp32_to_fp16(a[k])) << f32[i].name;
            ASSERT_EQ(b[k], fp32_to_bf16(a[k])) << f32[i].name;
        }
    }
    // And the CLI writes what it says.
    std::string dir = tp_test::temp_dir("synth_f16");
    auto r = tp_test::run(tp_test::cli() + " synth --config tiny --seed 3 --dtype bf16 --out " + dir + "/h.safetensors");
    ASSERT_EQ(r.exit_code, 0) << r.err;
    auto ck = open_checkpoint(dir + "/h.safetensors");
    for (auto& t : ck->tensors) ASSERT_EQ(t.dtype, DType::BF16) << t.name;
}

TEST(Synth, CkptCarriesHyperParametersAndOptionalEma) {
    std::string dir = tp_test::temp_dir("synth_ema");
    SynthOptions o;
    o.seed = 11;
    o.ema = true;
    write_synth_checkpoint(dir + "/e.ckpt", ModelConfig::tiny(), o);
    auto ck = open_checkpoint(dir + "/e.ckpt");
    ASSERT_TRUE(ck->config.has_value());
    EXPECT_EQ(*ck->config, nlohmann::json::parse(tp_test::read_file(dir + "/e.ckpt.config.json")));
    ASSERT_EQ(ck->ema_weights.size(), ck->tensors.size());
    size_t differ = 0;
    for (size_t i = 0; i < ck->tensors.size(); ++i) {
        ASSERT_EQ(ck->ema_weights[i].shape, ck->tensors[i].shape) << i;
        auto a = values(ck->tensors[i]), b = values(ck->ema_weights[i]);
        const std::string& n = ck->tensors[i].name;
        bool buffer = n.find(".cos") != std::string::npos || n.find(".sin") != std::string::npos ||
                      n.find("pos_idx_to_embed") != std::string::npos || n.find("final_logits_bias") != std::string::npos;
        if (buffer) EXPECT_EQ(a, b) << n;
        else if (a != b) ++differ;
    }
    // Everything but the deterministic buffers (cos + sin in 2 blocks, pos_idx_to_embed, final_logits_bias).
    EXPECT_EQ(differ, ck->tensors.size() - 6);
}

TEST(Synth, RejectsBadArguments) {
    std::string dir = tp_test::temp_dir("synth_bad");
    auto r = tp_test::run(tp_test::cli() + " synth --config tiny --out " + dir + "/x.bin");
    EXPECT_EQ(r.exit_code, 1);
    EXPECT_NE(r.err.find("x.bin"), std::string::npos) << r.err;
    r = tp_test::run(tp_test::cli() + " synth --config nosuch --out " + dir + "/x.safetensors");
    EXPECT_EQ(r.exit_code, 1);
    EXPECT_NE(r.err.find("nosuch"), std::string::npos) << r.err;
    r = tp_test::run(tp_test::cli() + " synth --config tiny --dtype q8_0 --out " + dir + "/x.safetensors");
    EXPECT_EQ(r.exit_code, 2);
    EXPECT_TRUE(tp_test::list_dir(dir).empty());
}
