// Per-tensor types in the converter (converter/tensor_types.h): --tensor-type PATTERN=TYPE parsing and its errors,
// first match wins over --type / --embed-type, checked by reading the GGUF back; patterns that match nothing or only
// f32-only tensors are errors naming the pattern (and no file is written); presets (their types, the user's options
// winning over them, the metadata); every preset pattern names tensors of the runtime's tensor table.
#include <gtest/gtest.h>

#include <filesystem>
#include <map>

#include <nlohmann/json.hpp>

#include "base/error.h"
#include "converter/synth.h"
#include "converter/tensor_types.h"
#include "formats/gguf.h"
#include "runtime/config.h"
#include "runtime/tensor_table.h"
#include "tests/test_util.h"

using namespace tp;
namespace fs = std::filesystem;

namespace {

std::string q(const std::string& s) { return "'" + s + "'"; }

// A synthetic tiny checkpoint, made once.
const std::string& tiny_checkpoint() {
    static std::string path = [] {
        const std::string dir = tp_test::temp_dir("tensor_types");
        const std::string p = dir + "/tiny.safetensors";
        SynthOptions o;
        o.seed = 5;
        write_synth_checkpoint(p, ModelConfig::tiny(), o);
        return p;
    }();
    return path;
}

tp_test::RunResult convert(const std::string& out, const std::string& extra) {
    return tp_test::run(tp_test::cli() + " convert " + q(tiny_checkpoint()) + " --out " + q(out) + " --tokenizer " +
                        q(tp_test::source_dir() + "/tests/data/florence2/tokenizer.json") + " --quiet " + extra);
}

std::string out_path(const std::string& name) { return fs::path(tiny_checkpoint()).parent_path().string() + "/" + name; }

TEST(TensorTypes, ParseAndItsErrors) {
    TensorTypeOverride o = parse_tensor_type_override("t.blk.*.ffn_*.weight=q4_0");
    EXPECT_EQ(o.pattern, "t.blk.*.ffn_*.weight");
    EXPECT_EQ(o.type, GGMLType::Q4_0);
    EXPECT_EQ(o.text(), "t.blk.*.ffn_*.weight=q4_0");
    EXPECT_FALSE(o.from_preset);
    auto error_of = [](const std::string& arg) {
        try {
            parse_tensor_type_override(arg);
        } catch (const Error& e) {
            return std::string(e.what());
        }
        return std::string("(no error)");
    };
    EXPECT_NE(error_of("t.blk.*").find("expected PATTERN=TYPE"), std::string::npos);
    EXPECT_NE(error_of("=q8_0").find("empty pattern"), std::string::npos);
    const std::string unknown = error_of("t.*=q5_k");
    EXPECT_NE(unknown.find("unknown type 'q5_k'"), std::string::npos) << unknown;
    EXPECT_NE(unknown.find("f32, f16, bf16, q8_0, q4_0"), std::string::npos) << unknown;
    EXPECT_NE(error_of("t.*=").find("unknown type ''"), std::string::npos);
    EXPECT_NE(error_of("t.blk.[01.*=f16").find("unclosed '['"), std::string::npos);
    EXPECT_NE(error_of("t. blk=f16").find("whitespace"), std::string::npos);
    EXPECT_TRUE(glob_matches("v.blk.?.*", "v.blk.3.0.sp.attn_qkv.weight"));
    EXPECT_FALSE(glob_matches("v.blk.?.*", "v.proj.weight"));
    EXPECT_TRUE(glob_matches("t.blk.[01].*", "t.blk.1.attn_q.weight"));
    std::vector<TensorTypeOverride> list = {parse_tensor_type_override("t.blk.0.*=f16"),
                                            parse_tensor_type_override("t.*=q8_0")};
    EXPECT_EQ(match_tensor_type(list, "t.blk.0.attn_q.weight"), &list[0]);  // the first match wins
    EXPECT_EQ(match_tensor_type(list, "t.blk.1.attn_q.weight"), &list[1]);
    EXPECT_EQ(match_tensor_type(list, "a.act_dec.weight"), nullptr);
}

TEST(TensorTypes, FirstMatchWinsOverTypeAndEmbedTypeReadBack) {
    const std::string out = out_path("overrides.gguf");
    auto r = convert(out, "--type bf16 --embed-type q8_0 --tensor-type 't.blk.0.*=f16' --tensor-type "
                          "'t.blk.*.ffn_*=q4_0' --tensor-type 't.tok_embd=f32' --tensor-type 'a.blk.1.ca_?.weight=q8_0'");
    ASSERT_EQ(r.exit_code, 0) << r.err;
    GGUFReader g(out);
    const std::pair<const char*, GGMLType> want[] = {
        {"t.blk.0.ffn_up.weight", GGMLType::F16},   // the first pattern, though the second matches too
        {"t.blk.0.attn_q.weight", GGMLType::F16},
        {"t.blk.1.ffn_up.weight", GGMLType::Q4_0},
        {"t.blk.1.ffn_down.weight", GGMLType::Q4_0},
        {"t.blk.1.attn_q.weight", GGMLType::BF16},  // no pattern: --type
        {"t.tok_embd", GGMLType::F32},              // over --embed-type
        {"a.blk.1.ca_q.weight", GGMLType::Q8_0},
        {"a.blk.1.ca_v.weight", GGMLType::Q8_0},
        {"a.blk.1.ca_out.weight", GGMLType::BF16},  // '?' is one character
        {"a.blk.0.ca_q.weight", GGMLType::BF16},
        {"v.blk.0.0.sp.attn_qkv.weight", GGMLType::BF16},
        {"t.blk.0.attn_q.bias", GGMLType::F32},     // vectors stay f32 even when a pattern covers them
        {"t.blk.0.attn_norm.weight", GGMLType::F32},
        {"a.blk.1.ca_q_norm.weight", GGMLType::F32},
    };
    for (const auto& [name, type] : want) EXPECT_EQ(g.tensor(name).type, type) << name;
    // every tensor whose role takes no type is f32
    const ModelConfig cfg = ModelConfig::from_gguf(g);
    std::map<std::string, TensorRole> role;
    const int n_rows = g.find("thinkproprio.precomputed.embd_row_ids")
                           ? static_cast<int>(g.get_i64_array("thinkproprio.precomputed.embd_row_ids").size())
                           : 0;
    for (const ModelTensor& t : model_tensors(cfg, 4, n_rows)) role[t.name] = t.rule->role;
    for (const GGUFTensorInfo& t : g.tensors()) {
        ASSERT_TRUE(role.count(t.name)) << t.name;
        if (role[t.name] != TensorRole::Matrix && role[t.name] != TensorRole::Embed) {
            EXPECT_EQ(t.type, GGMLType::F32) << t.name;
        }
    }
    EXPECT_EQ(g.get_string("thinkproprio.quant.type"), "bf16");
    EXPECT_EQ(g.get_string("thinkproprio.quant.embed_type"), "q8_0");
    EXPECT_EQ(g.find("thinkproprio.quant.preset"), nullptr);
    EXPECT_EQ(g.get_string_array("thinkproprio.quant.overrides"),
              (std::vector<std::string>{"t.blk.0.*=f16", "t.blk.*.ffn_*=q4_0", "t.tok_embd=f32",
                                        "a.blk.1.ca_?.weight=q8_0"}));
    // inspect lists each tensor's type
    auto ins = tp_test::run(tp_test::cli() + " inspect " + q(out) + " --json");
    ASSERT_EQ(ins.exit_code, 0) << ins.err;
    const auto j = nlohmann::json::parse(ins.out);
    bool seen = false;
    for (const auto& t : j["tensors"])
        if (t["name"] == "t.blk.1.ffn_up.weight") seen = (t["type"] == "q4_0");
    EXPECT_TRUE(seen);
}

TEST(TensorTypes, BadPatternsAndTypesAreErrorsNamingThem) {
    const std::string out = out_path("bad.gguf");
    struct Case {
        std::string args;
        int exit_code;
        std::string says;
    } cases[] = {
        {"--tensor-type 'x.nothing.*=f16'", 1, "pattern 'x.nothing.*' matches no tensor"},
        {"--tensor-type '*.bias=f16'", 1, "matches only tensors that are always stored as f32"},
        {"--tensor-type 't.*=f16' --tensor-type 't.blk.0.*=q8_0'", 1, "taken by an earlier pattern"},
        {"--tensor-type 't.*=q5_k'", 2, "unknown type 'q5_k'"},
        {"--tensor-type 't.*'", 2, "expected PATTERN=TYPE"},
        {"--tensor-type 't.[0=f16'", 2, "unclosed '['"},
        {"--preset no-such-preset", 2, "--preset 'no-such-preset': no such preset (there are: selector-safe"},
    };
    for (const Case& c : cases) {
        auto r = convert(out, c.args);
        EXPECT_EQ(r.exit_code, c.exit_code) << c.args << "\n" << r.err;
        EXPECT_NE(r.err.find(c.says), std::string::npos) << c.args << "\n" << r.err;
        EXPECT_FALSE(fs::exists(out)) << c.args;
    }
}

TEST(TensorTypes, PresetsAndTheUsersOptionsWinningOverThem) {
    const std::string out = out_path("preset.gguf");
    auto r = convert(out, "--preset selector-safe");
    ASSERT_EQ(r.exit_code, 0) << r.err;
    {
        GGUFReader g(out);
        EXPECT_EQ(g.get_string("thinkproprio.quant.preset"), "selector-safe");
        EXPECT_EQ(g.get_string_array("thinkproprio.quant.overrides"), (std::vector<std::string>{"v.*=f32"}));
        EXPECT_EQ(g.tensor("v.blk.0.0.sp.attn_qkv.weight").type, GGMLType::F32);
        EXPECT_EQ(g.tensor("v.proj.weight").type, GGMLType::F32);
        EXPECT_EQ(g.tensor("t.tok_embd").type, GGMLType::Q8_0);
        EXPECT_EQ(g.tensor("t.blk.0.attn_q.weight").type, GGMLType::Q8_0);
        EXPECT_EQ(g.tensor("a.blk.0.ffn_up.weight").type, GGMLType::Q8_0);
        EXPECT_EQ(g.tensor("s.ctx_proj.weight").type, GGMLType::Q8_0);
    }
    r = convert(out, "--preset selector-safe --type f16 --tensor-type 'v.proj.weight=bf16'");
    ASSERT_EQ(r.exit_code, 0) << r.err;
    GGUFReader g(out);
    EXPECT_EQ(g.tensor("t.blk.0.attn_q.weight").type, GGMLType::F16);  // --type given: the preset's is not used
    EXPECT_EQ(g.tensor("v.proj.weight").type, GGMLType::BF16);         // the user's pattern comes first
    EXPECT_EQ(g.tensor("v.blk.0.0.sp.attn_qkv.weight").type, GGMLType::F32);
    EXPECT_EQ(g.get_string_array("thinkproprio.quant.overrides"),
              (std::vector<std::string>{"v.proj.weight=bf16", "v.*=f32"}));
}

TEST(TensorTypes, EveryPresetPatternNamesTensorsOfTheTable) {
    for (const ModelConfig& cfg : {ModelConfig(), ModelConfig::tiny()}) {
        const auto tensors = model_tensors(cfg, 4);
        for (const QuantPreset& p : quant_presets()) {
            EXPECT_NE(std::string(p.summary), "");
            for (const auto& [pattern, type] : p.overrides) {
                EXPECT_TRUE(role_allows_type(TensorRole::Matrix, type)) << p.name << " " << pattern;
                int typed = 0;
                for (const ModelTensor& t : tensors)
                    if (glob_matches(pattern, t.name) &&
                        (t.rule->role == TensorRole::Matrix || t.rule->role == TensorRole::Embed))
                        ++typed;
                EXPECT_GT(typed, 0) << p.name << ": " << pattern << " matches no matrix of the tensor table";
            }
        }
    }
    EXPECT_EQ(quant_preset("selector-safe").name, std::string("selector-safe"));
}

}  // namespace
