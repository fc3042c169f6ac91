// NaN / Inf never reach the caller as actions (issue 14): extreme inputs are refused where a bound exists (the
// noise), and every stage's output is checked, so corrupt weights fail with the first stage that produced a
// non-finite value: tp::NonFiniteError, TP_ERR_NONFINITE in the C API, exit 1 in the CLI. The regression inputs are
// the ones that used to give NaN actions with success: 3e38 in the noise, a few changed bytes in a weight tensor.
#include <cmath>
#include <cstring>
#include <fstream>
#include <limits>
#include <vector>

#include <gtest/gtest.h>

#include "base/error.h"
#include "formats/gguf.h"
#include "formats/npy.h"
#include "runtime/finite_check.h"
#include "runtime/model.h"
#include "runtime/policy.h"
#include "runtime/samplers/sampler.h"
#include "tests/test_util.h"
#include "thinkproprio.h"

namespace {

struct Fixture {
    std::string dir, gguf, static_png, gripper_png;
};

// A synthetic tiny ThinkProprio model at f32 and the demo images.
const Fixture& fixture() {
    static Fixture f = [] {
        Fixture x;
        x.dir = tp_test::temp_dir("nonfinite");
        const std::string ck = x.dir + "/tiny.safetensors";
        x.gguf = x.dir + "/tiny.gguf";
        auto r = tp_test::run(tp_test::cli() + " synth --config tiny --seed 5 --out '" + ck + "'");
        if (r.exit_code != 0) throw std::runtime_error("synth failed: " + r.err);
        r = tp_test::run(tp_test::cli() + " convert '" + ck + "' --out '" + x.gguf +
                         "' --type f32 --embed-type f32 --quiet --tokenizer '" + tp_test::source_dir() +
                         "/tests/data/florence2/tokenizer.json'");
        if (r.exit_code != 0) throw std::runtime_error("convert failed: " + r.err);
        x.static_png = tp_test::source_dir() + "/tests/data/demo/static.png";
        x.gripper_png = tp_test::source_dir() + "/tests/data/demo/gripper.png";
        return x;
    }();
    return f;
}

// A copy of the fixture model with `bytes` written at byte `byte_offset` of tensor `tensor`'s data.
std::string corrupted_copy(const std::string& tag, const std::string& tensor, size_t byte_offset,
                           const std::vector<uint8_t>& bytes) {
    std::string file = tp_test::read_file(fixture().gguf);
    size_t at = 0;
    {
        tp::GGUFReader r(fixture().gguf);
        const tp::GGUFTensorInfo& t = r.tensor(tensor);
        EXPECT_LE(byte_offset + bytes.size(), t.nbytes) << tensor;
        at = r.data_offset() + t.offset + byte_offset;
    }
    std::memcpy(&file[at], bytes.data(), bytes.size());
    const std::string out = fixture().dir + "/" + tag + ".gguf";
    tp_test::write_file(out, file);
    return out;
}

std::vector<uint8_t> float_bytes(float v) {
    std::vector<uint8_t> b(4);
    std::memcpy(b.data(), &v, 4);
    return b;
}

std::vector<uint8_t> pattern_image(int size, int seed) {
    std::vector<uint8_t> img(static_cast<size_t>(size) * size * 3);
    for (size_t i = 0; i < img.size(); ++i) img[i] = static_cast<uint8_t>((i * 7 + seed * 13) % 251);
    return img;
}

struct Inputs {
    std::vector<uint8_t> a, b;
    std::vector<double> proprio;
    tp::Observation obs;
};

Inputs make_inputs() {
    Inputs in;
    in.a = pattern_image(224, 1);
    in.b = pattern_image(224, 2);
    for (int k = 0; k < 15; ++k) in.proprio.push_back(0.2 * std::sin(k));
    in.obs.static_rgb = in.a.data();
    in.obs.static_width = in.obs.static_height = 224;
    in.obs.gripper_rgb = in.b.data();
    in.obs.gripper_width = in.obs.gripper_height = 224;
    in.obs.instruction = "push the red block to the left";
    in.obs.proprio = in.proprio;
    in.obs.seed = 7;
    return in;
}

// The message of the NonFiniteError policy_predict throws on `model`, or "" (with a failure) when it succeeds.
std::string nonfinite_message(const std::string& model_path) {
    auto model = tp::Model::load(model_path);
    tp::PolicyState st(*model, 1);
    tp::PolicyResult r;
    Inputs in = make_inputs();
    try {
        tp::policy_predict(*model, st, in.obs, tp::PolicyOptions(), r);
    } catch (const tp::NonFiniteError& e) {
        return e.what();
    }
    ADD_FAILURE() << model_path << ": predicted without error; actions[0] = " << r.actions[0];
    return "";
}

TEST(FiniteCheck, FindsTheFirstNonFiniteValueAnywhere) {
    std::vector<float> x(1000, 1.5f);
    EXPECT_EQ(tp::first_non_finite(x.data(), x.size()), x.size());
    EXPECT_EQ(tp::first_non_finite(x.data(), 0), 0u);
    // every position (block interiors, block edges and the tail), each kind of non-finite value
    const float bad[3] = {std::numeric_limits<float>::quiet_NaN(), std::numeric_limits<float>::infinity(),
                          -std::numeric_limits<float>::infinity()};
    for (size_t n : {size_t(1), size_t(63), size_t(64), size_t(65), size_t(200), size_t(1000)})
        for (size_t i = 0; i < n; ++i)
            for (float b : bad) {
                std::vector<float> y(x.begin(), x.begin() + n);
                y[i] = b;
                if (i + 3 < n) y[i + 3] = b;  // a later one does not hide the first
                ASSERT_EQ(tp::first_non_finite(y.data(), n), i) << "n " << n << " value " << b;
            }
    // the largest finite values and subnormals are finite
    x[10] = std::numeric_limits<float>::max();
    x[11] = -std::numeric_limits<float>::max();
    x[12] = std::numeric_limits<float>::denorm_min();
    EXPECT_EQ(tp::first_non_finite(x.data(), x.size()), x.size());
}

TEST(FiniteCheck, MessageNamesStageRowAndElement) {
    std::vector<float> x(40, 0.0f);
    x[27] = std::numeric_limits<float>::infinity();
    try {
        tp::check_stage_finite("encoder output", x.data(), x.size(), 8, "token");
        FAIL() << "no error";
    } catch (const tp::NonFiniteError& e) {
        EXPECT_NE(std::string(e.what()).find("non-finite value (inf) in the encoder output at token 3, element 3"),
                  std::string::npos)
            << e.what();
    }
}

// Regression: 3e38 in the caller's noise made every action NaN and was returned as success.
TEST(NonFinite, HugeNoiseIsRefusedNamingTheIndex) {
    auto model = tp::Model::load(fixture().gguf);
    tp::PolicyState st(*model, 1);
    tp::PolicyResult r;
    Inputs in = make_inputs();
    std::vector<float> noise(70, 0.5f);
    in.obs.noise = noise.data();
    ASSERT_NO_THROW(tp::policy_predict(*model, st, in.obs, tp::PolicyOptions(), r));
    for (float v : r.actions_preclamp) ASSERT_TRUE(std::isfinite(v));
    for (float bad : {3e38f, -2e3f, std::numeric_limits<float>::quiet_NaN(), std::numeric_limits<float>::infinity()}) {
        noise[13] = bad;
        try {
            tp::policy_predict(*model, st, in.obs, tp::PolicyOptions(), r);
            ADD_FAILURE() << "noise " << bad << " accepted";
        } catch (const tp::NonFiniteError& e) {
            ADD_FAILURE() << "noise " << bad << " should be refused as input, got: " << e.what();
        } catch (const tp::Error& e) {
            EXPECT_NE(std::string(e.what()).find("noise: value at index 13"), std::string::npos) << e.what();
        }
    }
    noise[13] = tp::kMaxNoiseAbs;  // the bound itself is accepted
    EXPECT_NO_THROW(tp::policy_predict(*model, st, in.obs, tp::PolicyOptions(), r));
}

TEST(NonFinite, SeededNoiseStaysFarBelowTheBound) {
    // the documented generator's largest possible value is sqrt(-2 ln 2^-53) = 8.57
    std::vector<float> z(1 << 16);
    float mx = 0;
    for (uint64_t seed = 0; seed < 8; ++seed) {
        tp::gaussian_noise(seed, z.data(), static_cast<int>(z.size()));
        for (float v : z) mx = std::max(mx, std::fabs(v));
    }
    EXPECT_LT(mx, 8.58f);
    EXPECT_LT(8.58f * 100, tp::kMaxNoiseAbs);
}

// Regression: a few changed bytes in a weight tensor made every action NaN and was returned as success. Each case
// corrupts one stage's weights; the error names that stage (the first to produce a non-finite value).
TEST(NonFinite, CorruptWeightsNameTheFirstStage) {
    const float nan = std::numeric_limits<float>::quiet_NaN();
    struct Case {
        const char* tag;
        const char* tensor;
        size_t offset;
        std::vector<uint8_t> bytes;
        const char* stage;
    };
    const std::vector<Case> cases = {
        {"davit_nan", "v.conv.0.weight", 40, float_bytes(nan), "vision tower (DaViT) output"},
        // 3e38 in the first patch embedding overflows to Inf inside the first layer norm
        {"davit_huge", "v.conv.0.weight", 8, {0xff, 0xff, 0x7f, 0x7f}, "vision tower (DaViT) output"},
        {"proj_nan", "v.proj.weight", 12, float_bytes(nan), "visual tokens (image projection)"},
        {"encoder_inf", "t.blk.0.ffn_up.weight", 100, float_bytes(std::numeric_limits<float>::infinity()),
         "encoder output"},
        {"ctx_nan", "a.cond_proj.weight", 0, float_bytes(nan), "action head context"},
        {"ca_v_nan", "a.blk.1.ca_v.weight", 4, float_bytes(nan), "action head cross-attention values of block 1"},
        {"velocity_nan", "a.act_dec.weight", 16, float_bytes(nan), "velocity at t = 1 (sampler euler:4, evaluation 0)"},
    };
    for (const Case& c : cases) {
        const std::string path = corrupted_copy(c.tag, c.tensor, c.offset, c.bytes);
        const std::string msg = nonfinite_message(path);
        EXPECT_NE(msg.find(c.stage), std::string::npos) << c.tag << ": " << msg;
        EXPECT_NE(msg.find("no actions were produced"), std::string::npos) << c.tag << ": " << msg;
    }
}

TEST(NonFinite, CApiReturnsNonFiniteStatusAndLeavesActionsAlone) {
    const std::string bad = corrupted_copy("capi_nan", "t.blk.0.ffn_up.weight", 100,
                                           float_bytes(std::numeric_limits<float>::quiet_NaN()));
    tp_model* model = nullptr;
    ASSERT_EQ(tp_model_load(bad.c_str(), tp_model_default_params(), &model), TP_OK) << tp_last_error(nullptr);
    tp_context* ctx = nullptr;
    ASSERT_EQ(tp_context_new(model, tp_context_default_params(), &ctx), TP_OK);
    Inputs in = make_inputs();
    tp_observation o{};
    o.static_view = {in.a.data(), 224, 224, 3, 0};
    o.gripper_view = {in.b.data(), 224, 224, 3, 0};
    o.instruction = "push";
    o.proprio = in.proprio.data();
    o.n_proprio = 15;
    o.seed = 3;
    std::vector<float> actions(140, 42.0f);
    EXPECT_EQ(tp_predict(ctx, &o, actions.data(), 70), TP_ERR_NONFINITE);
    EXPECT_NE(std::string(tp_last_error(ctx)).find("encoder output"), std::string::npos) << tp_last_error(ctx);
    EXPECT_STREQ(tp_status_string(TP_ERR_NONFINITE), "non-finite value (NaN or Inf) in a stage");
    for (float v : actions) ASSERT_EQ(v, 42.0f);
    int kept[4], n_kept = -1;
    EXPECT_EQ(tp_last_kept_tokens(ctx, kept, 4, &n_kept), TP_ERR_INVALID_ARGUMENT);
    EXPECT_NE(std::string(tp_last_error(ctx)).find("no successful predict"), std::string::npos) << tp_last_error(ctx);
    // batch: the error names the observation
    tp_observation two[2] = {o, o};
    EXPECT_EQ(tp_predict_batch(ctx, two, 2, actions.data(), 140), TP_ERR_NONFINITE);
    EXPECT_EQ(std::string(tp_last_error(ctx)).rfind("observation 0: non-finite value", 0), 0u) << tp_last_error(ctx);
    tp_context_free(ctx);
    tp_model_free(model);

    // the same observation with 3e38 in the noise on the intact model: TP_ERR_INPUT naming the index
    ASSERT_EQ(tp_model_load(fixture().gguf.c_str(), tp_model_default_params(), &model), TP_OK);
    ASSERT_EQ(tp_context_new(model, tp_context_default_params(), &ctx), TP_OK);
    std::vector<float> noise(70, 0.1f);
    noise[69] = 3e38f;
    o.noise = noise.data();
    EXPECT_EQ(tp_predict(ctx, &o, actions.data(), 70), TP_ERR_INPUT);
    EXPECT_NE(std::string(tp_last_error(ctx)).find("noise: value at index 69"), std::string::npos) << tp_last_error(ctx);
    for (float v : actions) ASSERT_EQ(v, 42.0f);
    tp_context_free(ctx);
    tp_model_free(model);
}

TEST(NonFinite, RunCliExitsOneNamingTheStage) {
    const std::string bad = corrupted_copy("cli_nan", "v.conv.0.weight", 40,
                                           float_bytes(std::numeric_limits<float>::quiet_NaN()));
    const std::string obs = " --static '" + fixture().static_png + "' --gripper '" + fixture().gripper_png +
                            "' --instruction 'push the block' --proprio 0,0,0,0,0,0,0,0,0,0,0,0,0,0,0";
    for (const char* json : {"", " --json"}) {
        auto r = tp_test::run(tp_test::cli() + " run '" + bad + "'" + obs + json);
        EXPECT_EQ(r.exit_code, 1) << r.out << r.err;
        EXPECT_NE(r.err.find("vision tower (DaViT) output"), std::string::npos) << r.err;
        EXPECT_EQ(r.out.find("nan"), std::string::npos) << r.out;
        EXPECT_EQ(r.out.find("null"), std::string::npos) << r.out;
    }
    // 3e38 in a --noise file: exit 1 naming the index
    const std::string npy = fixture().dir + "/huge_noise.npy";
    std::vector<float> z(70, 0.0f);
    z[5] = 3e38f;
    tp::write_npy_f32(npy, {10, 7}, z.data());
    auto r = tp_test::run(tp_test::cli() + " run '" + fixture().gguf + "'" + obs + " --noise '" + npy + "'");
    EXPECT_EQ(r.exit_code, 1) << r.out << r.err;
    EXPECT_NE(r.err.find("noise: value at index 5"), std::string::npos) << r.err;
}

}  // namespace
