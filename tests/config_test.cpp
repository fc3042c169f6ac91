// ModelConfig: defaults (spec 10 full column), tiny(), JSON parsing with warnings / type errors, validate(), GGUF.
#include <gtest/gtest.h>

#include "base/error.h"
#include "formats/gguf.h"
#include "runtime/config.h"
#include "tests/test_util.h"

using namespace tp;
using nlohmann::json;

namespace {

std::string error_of(const std::function<void()>& f) {
    try {
        f();
    } catch (const Error& e) {
        return e.what();
    }
    return "";
}

}  // namespace

TEST(Config, FullDefaultsAreFlorence2LargeAndFlower) {
    ModelConfig c = ModelConfig::full();
    EXPECT_EQ(c.davit_dims, (std::vector<int>{256, 512, 1024, 2048}));
    EXPECT_EQ(c.davit_depths, (std::vector<int>{1, 1, 9, 1}));
    EXPECT_EQ(c.davit_heads, (std::vector<int>{8, 16, 32, 64}));
    EXPECT_EQ(c.patch_prenorm, (std::vector<bool>{false, true, true, true}));
    EXPECT_EQ(c.text_d, 1024);
    EXPECT_EQ(c.text_layers, 12);
    EXPECT_EQ(c.text_ffn, 4096);
    EXPECT_EQ(c.vocab_rows, 51290);
    EXPECT_EQ(c.dit_dim, 1024);
    EXPECT_EQ(c.dit_layers, 18);
    EXPECT_EQ(c.dit_mlp_hidden, 2816);
    EXPECT_EQ(c.lora_dim, 256);
    EXPECT_EQ(c.rope_theta, 32.0);
    EXPECT_EQ(c.d_q, 15);
    EXPECT_EQ(c.proprio_std, std::vector<double>(15, 1.0));
    EXPECT_FALSE(c.flower_mode);
    EXPECT_NO_THROW(c.validate("full"));
    // An empty JSON object gives exactly the defaults.
    std::vector<std::string> w;
    EXPECT_EQ(ModelConfig::from_json(json::object(), "empty", &w).to_json(), c.to_json());
    EXPECT_TRUE(w.empty());
}

TEST(Config, TinyIsTheSpecTinyColumn) {
    ModelConfig t = ModelConfig::tiny();
    EXPECT_EQ(t.davit_dims, (std::vector<int>{16, 32, 64, 128}));
    EXPECT_EQ(t.davit_depths, (std::vector<int>{1, 1, 2, 1}));
    EXPECT_EQ(t.davit_heads, (std::vector<int>{1, 2, 4, 8}));
    EXPECT_EQ(t.davit_groups, (std::vector<int>{1, 2, 4, 8}));
    EXPECT_EQ(t.text_d, 64);
    EXPECT_EQ(t.text_layers, 2);
    EXPECT_EQ(t.text_heads, 4);
    EXPECT_EQ(t.text_ffn, 128);
    EXPECT_EQ(t.dit_dim, 64);
    EXPECT_EQ(t.dit_layers, 2);
    EXPECT_EQ(t.dit_heads, 4);
    EXPECT_EQ(t.dit_head_dim, 16);
    EXPECT_EQ(t.dit_mlp_hidden, 256);
    EXPECT_EQ(t.lora_dim, 16);
    EXPECT_EQ(t.vocab_rows, 51290);
    EXPECT_EQ(t.query_seq_len, 100);
    EXPECT_NO_THROW(t.validate("tiny"));
}

TEST(Config, ParsesTheTrainedTinyConfigWithoutWarnings) {
    const std::string p = tp_test::source_dir() + "/tests/data/trained-tiny/thinkproprio-tiny-toy.ckpt.config.json";
    json j = json::parse(tp_test::read_file(p));
    std::vector<std::string> w;
    ModelConfig c = ModelConfig::from_json(j, p, &w);
    EXPECT_TRUE(w.empty()) << w.front();  // train_* / batch / lr / seed / n_* are informational
    EXPECT_EQ(c.name, "tiny");
    EXPECT_EQ(c.davit_dims, ModelConfig::tiny().davit_dims);
    EXPECT_EQ(c.dit_head_dim, 16);
    ASSERT_EQ(c.proprio_mean.size(), 15u);
    EXPECT_DOUBLE_EQ(c.proprio_mean[3], 3.1415926535893517);
    EXPECT_DOUBLE_EQ(c.proprio_std[14], 0.9194592736815287);
    EXPECT_NO_THROW(c.validate(p));
}

TEST(Config, UnknownKeysAreWarningsNamingTheKey) {
    json j = ModelConfig::tiny().to_json();
    j["dit_dimm"] = 64;
    j["n_heads"] = 16;
    std::vector<std::string> w;
    ModelConfig c = ModelConfig::from_json(j, "x.json", &w);
    ASSERT_EQ(w.size(), 2u);
    EXPECT_NE(w[0].find("dit_dimm"), std::string::npos);
    EXPECT_NE(w[0].find("x.json"), std::string::npos);
    EXPECT_NE(w[1].find("n_heads"), std::string::npos);
    EXPECT_EQ(c.dit_dim, 64);
}

TEST(Config, WrongTypesAreErrorsNamingSourceAndKey) {
    auto bad = [](json patch) {
        json j = ModelConfig::tiny().to_json();
        j.update(patch);
        return error_of([&] { ModelConfig::from_json(j, "cfg.json", nullptr); });
    };
    std::string e = bad({{"davit_dims", "16,32"}});
    EXPECT_NE(e.find("cfg.json"), std::string::npos) << e;
    EXPECT_NE(e.find("davit_dims"), std::string::npos) << e;
    e = bad({{"text_d", 64.5}});
    EXPECT_NE(e.find("text_d"), std::string::npos) << e;
    e = bad({{"flower_mode", 1}});
    EXPECT_NE(e.find("flower_mode"), std::string::npos) << e;
    e = bad({{"proprio_mean", json::array({0.0, "x"})}});
    EXPECT_NE(e.find("proprio_mean[1]"), std::string::npos) << e;
    e = bad({{"action_type", 3}});
    EXPECT_NE(e.find("action_type"), std::string::npos) << e;
    e = bad({{"patch_prenorm", json::array({false, 1, true, true})}});
    EXPECT_NE(e.find("patch_prenorm[1]"), std::string::npos) << e;
    e = bad({{"eps_ln", "1e-5"}});
    EXPECT_NE(e.find("eps_ln"), std::string::npos) << e;
    // impossible values
    e = bad({{"text_d", 0}});
    EXPECT_NE(e.find("text_d"), std::string::npos) << e;
    e = bad({{"eps_rms", -1.0}});
    EXPECT_NE(e.find("eps_rms"), std::string::npos) << e;
    e = error_of([] { ModelConfig::from_json(json::array(), "arr.json", nullptr); });
    EXPECT_NE(e.find("arr.json"), std::string::npos) << e;
    // An integral float is accepted for an integer key (Python tools write 64.0).
    json j = ModelConfig::tiny().to_json();
    j["text_d"] = 64.0;
    EXPECT_EQ(ModelConfig::from_json(j, "f", nullptr).text_d, 64);
}

TEST(Config, ValidateNamesTheInconsistentKey) {
    auto err = [](std::function<void(ModelConfig&)> edit) {
        ModelConfig c = ModelConfig::tiny();
        edit(c);
        return error_of([&] { c.validate("src"); });
    };
    EXPECT_NE(err([](ModelConfig& c) { c.davit_heads[2] = 3; }).find("davit_heads"), std::string::npos);
    EXPECT_NE(err([](ModelConfig& c) { c.davit_groups[1] = 5; }).find("davit_groups"), std::string::npos);
    EXPECT_NE(err([](ModelConfig& c) { c.davit_depths.pop_back(); }).find("davit_depths"), std::string::npos);
    EXPECT_NE(err([](ModelConfig& c) { c.text_heads = 3; }).find("text_heads"), std::string::npos);
    EXPECT_NE(err([](ModelConfig& c) { c.dit_head_dim = 8; }).find("dit_heads"), std::string::npos);
    EXPECT_NE(err([](ModelConfig& c) { c.d_q = 9; }).find("proprio_mean"), std::string::npos);
    EXPECT_NE(err([](ModelConfig& c) { c.proprio_std[4] = 0.0; }).find("proprio_std"), std::string::npos);
    EXPECT_NE(err([](ModelConfig& c) { c.q_min = 3.0; }).find("q_min"), std::string::npos);
    EXPECT_NE(err([](ModelConfig& c) { c.vocab_V = 60000; }).find("vocab_V"), std::string::npos);
    EXPECT_NE(err([](ModelConfig& c) { c.action_type = "joint"; }).find("action_type"), std::string::npos);
    EXPECT_NE(err([](ModelConfig& c) { c.query_seq_len = 5; }).find("query_seq_len"), std::string::npos);
    EXPECT_NE(err([](ModelConfig& c) { c.d_q = 9; }).find("src"), std::string::npos);
    EXPECT_EQ(err([](ModelConfig&) {}), "");
}

TEST(Config, JsonRoundTrip) {
    ModelConfig c = ModelConfig::tiny();
    c.proprio_mean[2] = 0.125;
    c.flower_mode = true;
    c.patch_prenorm[0] = true;
    json j = c.to_json();
    EXPECT_EQ(j["davit_dims"], json::array({16, 32, 64, 128}));
    EXPECT_EQ(j["patch_prenorm"], json::array({true, true, true, true}));
    EXPECT_EQ(j["name"], "tiny");
    std::vector<std::string> w;
    ModelConfig d = ModelConfig::from_json(j, "rt", &w);
    EXPECT_TRUE(w.empty());
    EXPECT_EQ(d.to_json(), j);
    EXPECT_EQ(d.name, "tiny");
}

TEST(Config, GgufRoundTripWithTypedKeys) {
    ModelConfig c = ModelConfig::tiny();
    c.proprio_mean[0] = -0.004760657025189763;  // needs f64
    c.proprio_std[1] = 0.11000970025373322;
    c.action_type = "eef_delta";
    std::string dir = tp_test::temp_dir("config_gguf");
    GGUFWriter w;
    w.set("general.name", GGUFValue::str("tiny-x"));
    c.write_gguf(w);
    std::vector<float> one = {1.0f};
    w.add_tensor_copy("dummy", GGMLType::F32, {1}, one.data());
    w.write(dir + "/c.gguf");
    GGUFReader r(dir + "/c.gguf");
    EXPECT_EQ(r.get("thinkproprio.davit_dims").type, GGUFType::ARRAY);
    EXPECT_EQ(r.get("thinkproprio.davit_dims").array_type, GGUFType::INT32);
    EXPECT_EQ(r.get("thinkproprio.text_d").type, GGUFType::INT32);
    EXPECT_EQ(r.get("thinkproprio.eps_ln").type, GGUFType::FLOAT64);
    EXPECT_EQ(r.get("thinkproprio.patch_prenorm").array_type, GGUFType::BOOL);
    EXPECT_EQ(r.get("thinkproprio.proprio_mean").array_type, GGUFType::FLOAT64);
    EXPECT_EQ(r.get("thinkproprio.flower_mode").type, GGUFType::BOOL);
    EXPECT_EQ(r.get("thinkproprio.action_type").type, GGUFType::STRING);
    ModelConfig d = ModelConfig::from_gguf(r);
    EXPECT_EQ(d.name, "tiny-x");
    d.name = c.name;
    EXPECT_EQ(d.to_json(), c.to_json());  // bit-exact doubles

    // A missing key is an error naming the file and the key.
    GGUFWriter w2;
    c.write_gguf(w2);
    w2.set("thinkproprio.lora_dim", GGUFValue::str("sixteen"));
    w2.add_tensor_copy("dummy", GGMLType::F32, {1}, one.data());
    w2.write(dir + "/bad.gguf");
    GGUFReader r2(dir + "/bad.gguf");
    std::string e = error_of([&] { ModelConfig::from_gguf(r2); });
    EXPECT_NE(e.find("bad.gguf"), std::string::npos) << e;
    EXPECT_NE(e.find("thinkproprio.lora_dim"), std::string::npos) << e;
    GGUFWriter w3;
    w3.add_tensor_copy("dummy", GGMLType::F32, {1}, one.data());
    w3.write(dir + "/empty.gguf");
    GGUFReader r3(dir + "/empty.gguf");
    e = error_of([&] { ModelConfig::from_gguf(r3); });
    EXPECT_NE(e.find("thinkproprio.davit_dims"), std::string::npos) << e;
}
