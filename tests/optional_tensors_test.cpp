// The optional tensors of the runtime's tensor table (runtime/tensor_table.h), end to end. For every optional tensor
// that comes from the source, a checkpoint without it converts AND loads AND runs, with actions equal bit for bit to
// those of the checkpoint that holds the documented default (the value TensorRule::absent names). Likewise a file
// without the precomputed pre.* tables and time grid. And the tables the loader makes (RoPE, temporal) against the
// buffers torch wrote into the trained tiny checkpoint.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <map>
#include <set>

#include "converter/convert.h"
#include "converter/name_table.h"
#include "converter/synth.h"
#include "formats/checkpoint.h"
#include "formats/gguf.h"
#include "runtime/model.h"
#include "runtime/policy.h"
#include "runtime/tensor_table.h"
#include "tests/test_util.h"

using namespace tp;

namespace {

std::string tokenizer() { return tp_test::source_dir() + "/tests/data/florence2/tokenizer.json"; }

// A tiny ThinkProprio checkpoint (112 px, to keep the many runs fast) as editable f32 values (synth, seed 21), in
// state-dict order.
struct Values {
    ModelConfig cfg = [] {
        ModelConfig c = ModelConfig::tiny();
        c.image_size = 112;
        return c;
    }();
    std::vector<std::string> names;
    std::map<std::string, std::vector<int64_t>> shapes;
    std::map<std::string, std::vector<float>> values;

    Values() {
        SynthOptions o;
        o.seed = 21;
        for (SynthTensor& t : synth_tensors(cfg, o)) {
            names.push_back(t.name);
            shapes[t.name] = t.shape;
            std::vector<float>& v = values[t.name];
            v.resize(t.data.size() / sizeof(float));
            std::memcpy(v.data(), t.data.data(), t.data.size());
        }
    }
    void write(const std::string& path, const std::set<std::string>& leave_out) const {
        std::vector<TensorToWrite> list;
        for (const std::string& n : names)
            if (!leave_out.count(n)) list.push_back(TensorToWrite{n, DType::F32, shapes.at(n), values.at(n).data()});
        nlohmann::json meta = {{"format", "pt"}, {"config", cfg.to_json().dump()}};
        write_safetensors(path, list, meta);
    }
};

std::string convert(const std::string& in, const std::string& out) {
    ConvertOptions opt;
    opt.input = in;
    opt.output = out;
    opt.tokenizer_path = tokenizer();
    opt.embed_type = GGMLType::F32;  // so the t.flow_embd default (a row of t.tok_embd as stored) is the source row
    opt.quiet = true;
    convert_checkpoint(opt, nullptr);
    return out;
}

std::vector<uint8_t> pattern_image(int size, int seed) {
    std::vector<uint8_t> img(static_cast<size_t>(size) * size * 3);
    for (size_t i = 0; i < img.size(); ++i) img[i] = static_cast<uint8_t>((i * 37 + seed * 101 + (i / 97) * 13) % 251);
    return img;
}

// Actions (before the clamp) of one control step with fixed images, instruction, proprio and noise.
std::vector<float> actions(const std::string& gguf) {
    auto model = Model::load(gguf);
    const int size = model->config().image_size;
    std::vector<uint8_t> a = pattern_image(size, 1), b = pattern_image(size, 2);
    Observation obs;
    obs.static_rgb = a.data();
    obs.static_width = obs.static_height = size;
    obs.gripper_rgb = b.data();
    obs.gripper_width = obs.gripper_height = size;
    obs.instruction = "stack the blocks";
    for (int k = 0; k < model->config().d_q; ++k) obs.proprio.push_back(0.2 * std::sin(k) - 0.05 * k);
    obs.seed = 99;
    PolicyState st(*model, 1);
    PolicyResult r;
    policy_predict(*model, st, obs, PolicyOptions(), r);
    return r.actions_preclamp;
}

bool bitwise_equal(const std::vector<float>& x, const std::vector<float>& y) {
    return x.size() == y.size() && std::memcmp(x.data(), y.data(), sizeof(float) * x.size()) == 0;
}

// The source keys of one name rule for a config.
std::vector<std::string> source_keys(const NameRule& rule, const ModelConfig& cfg) {
    std::vector<std::string> keys;
    for (const ExpectedTensor& e : expected_tensors(cfg))
        if (e.rule == &rule) keys.push_back(e.source);
    return keys;
}

// Writes the checkpoint's optional tensors at their documented default value (what the runtime uses when absent).
void set_to_default(Values& v, const NameRule& rule, const std::vector<std::string>& keys, int flow_token_id) {
    for (const std::string& k : keys) {
        std::vector<float>& x = v.values.at(k);
        switch (rule.tensor->absent) {
            case Absent::Ones: std::fill(x.begin(), x.end(), 1.0f); break;
            case Absent::Zeros: std::fill(x.begin(), x.end(), 0.0f); break;
            case Absent::FlowTokenRow: {
                const std::vector<float>& embd = v.values.at("vlm.language_model.model.shared.weight");
                const size_t D = x.size();
                std::copy(embd.begin() + flow_token_id * D, embd.begin() + (flow_token_id + 1) * D, x.begin());
                break;
            }
            case Absent::CosineTemporal:
            case Absent::RopeCos:
            case Absent::RopeSin: x = absent_table_values(rule.tensor->absent, v.cfg, v.shapes.at(k)); break;
            default:
                FAIL() << rule.gguf << ": this test does not know the default '" << absent_text(rule.tensor->absent)
                       << "'";
        }
    }
}

}  // namespace

TEST(OptionalTensors, EachAbsentOneConvertsLoadsAndRunsLikeItsDefault) {
    const std::string dir = tp_test::temp_dir("optional");
    Values v;
    // The flow token id the converter assigns (from the tokenizer), read from a plain conversion.
    v.write(dir + "/plain.safetensors", {});
    const int flow_id = static_cast<int>(
        GGUFReader(convert(dir + "/plain.safetensors", dir + "/plain.gguf")).find("thinkproprio.flow_token_id")->u);

    std::vector<const NameRule*> optional;
    for (const NameRule& r : name_rules())
        if (r.flags & kOptional) optional.push_back(&r);
    ASSERT_GE(optional.size(), 10u) << "the table lost optional tensors";
    for (const NameRule* r : optional) set_to_default(v, *r, source_keys(*r, v.cfg), flow_id);
    v.write(dir + "/defaults.safetensors", {});
    const std::vector<float> want = actions(convert(dir + "/defaults.safetensors", dir + "/defaults.gguf"));
    ASSERT_FALSE(want.empty());

    std::set<std::string> all_absent;
    for (const NameRule* r : optional) {
        SCOPED_TRACE(r->gguf);
        const std::vector<std::string> keys = source_keys(*r, v.cfg);
        ASSERT_FALSE(keys.empty());
        const std::string stem = dir + "/without-" + std::to_string(r - &name_rules()[0]);
        v.write(stem + ".safetensors", std::set<std::string>(keys.begin(), keys.end()));
        convert(stem + ".safetensors", stem + ".gguf");
        {
            GGUFReader g(stem + ".gguf");
            for (const ExpectedTensor& e : expected_tensors(v.cfg)) {
                if (e.rule != r) continue;
                EXPECT_EQ(g.find_tensor(e.gguf), nullptr) << e.gguf << " should be absent";
            }
        }
        EXPECT_TRUE(bitwise_equal(actions(stem + ".gguf"), want)) << "actions differ without " << r->gguf;
        all_absent.insert(keys.begin(), keys.end());
    }
    v.write(dir + "/none.safetensors", all_absent);
    EXPECT_TRUE(bitwise_equal(actions(convert(dir + "/none.safetensors", dir + "/none.gguf")), want))
        << "actions differ with every optional tensor absent";

    // inspect names each absent one with its default, and finds nothing missing or unknown.
    tp_test::RunResult r = tp_test::run(tp_test::cli() + " inspect --json '" + dir + "/none.gguf'");
    ASSERT_EQ(r.exit_code, 0) << r.err;
    const nlohmann::json table = nlohmann::json::parse(r.out)["tensor_table"];
    EXPECT_TRUE(table["checked"].get<bool>());
    std::set<std::string> listed;
    for (const auto& a : table["absent_optional"]) listed.insert(a["name"].get<std::string>());
    for (const ExpectedTensor& e : expected_tensors(v.cfg)) {
        if (e.required) continue;
        EXPECT_TRUE(listed.count(e.gguf)) << e.gguf << " not listed as absent by inspect";
    }
    EXPECT_TRUE(table["missing_required"].empty()) << table.dump();
    EXPECT_TRUE(table["not_in_table"].empty()) << table.dump();
}

TEST(OptionalTensors, WithoutPrecomputedTablesTheStagesComputeThem) {
    const std::string dir = tp_test::temp_dir("optional_pre");
    Values v;
    v.write(dir + "/tiny.safetensors", {});
    const std::string full = convert(dir + "/tiny.safetensors", dir + "/tiny.gguf");
    // The same file without the pre.* tensors and the time grid they were made for.
    GGUFReader r(full);
    std::set<std::string> precomputed;
    for (const ModelTensor& t : model_tensors(v.cfg, 4))
        if (t.rule->flags & kPrecomputed) precomputed.insert(t.name);
    GGUFWriter w;
    w.set_tensor_checksums(true);  // computed again for the copy (set() refuses the stored ones)
    for (const auto& [key, value] : r.metadata())
        if (key != "thinkproprio.precomputed.t_grid" && key != kTensorChecksumKey) w.set(key, value);
    size_t dropped = 0;
    for (const GGUFTensorInfo& t : r.tensors()) {
        if (precomputed.count(t.name)) {
            ++dropped;
            continue;
        }
        w.add_tensor_copy(t.name, t.type, t.dims, t.data);
    }
    ASSERT_EQ(dropped, 3u + v.cfg.dit_layers) << "pre.freq_cond, pre.cond, pre.prop_guide and one pre.blk.{b}.mod each";
    w.write(dir + "/bare.gguf");
    EXPECT_TRUE(bitwise_equal(actions(dir + "/bare.gguf"), actions(full)));
}

TEST(OptionalTensors, LoaderTablesMatchTheTrainedCheckpointsTorchBuffers) {
    const std::string ckpt = tp_test::source_dir() + "/tests/data/trained-tiny/thinkproprio-tiny-toy.ckpt";  // committed
    std::unique_ptr<Checkpoint> ck = open_checkpoint(ckpt);
    ASSERT_TRUE(ck->config);
    const ModelConfig cfg = ModelConfig::from_json(*ck->config, ckpt, nullptr);
    int compared = 0;
    for (const SourceTensor& t : ck->tensors) {
        const std::string k = canonical_source_name(t.name);
        auto ends_with = [&](const char* tail) {
            const size_t n = std::strlen(tail);
            return k.size() > n && k.compare(k.size() - n, n, tail) == 0;
        };
        Absent kind = Absent::NotAllowed;
        if (k == "vlm.visual_temporal_embed.pos_idx_to_embed") kind = Absent::CosineTemporal;
        if (k.rfind("dit.", 0) == 0 && ends_with(".self_attn.cos")) kind = Absent::RopeCos;
        if (k.rfind("dit.", 0) == 0 && ends_with(".self_attn.sin")) kind = Absent::RopeSin;
        if (kind == Absent::NotAllowed) continue;
        std::vector<float> torch_values(static_cast<size_t>(t.numel()));
        t.to_f32(torch_values.data());
        const std::vector<float> made = absent_table_values(kind, cfg, t.shape);
        ASSERT_EQ(made.size(), torch_values.size()) << k;
        double worst = 0, worst_row0 = 0;
        const size_t cols = static_cast<size_t>(t.shape[1]);
        for (size_t i = 0; i < made.size(); ++i) {
            const double d = std::fabs(double(made[i]) - torch_values[i]);
            worst = tp_test::max_nan(worst, d);  // a NaN fails the checks below
            if (i < cols) worst_row0 = tp_test::max_nan(worst_row0, d);
        }
        std::printf("%s: largest difference from torch's buffer %.3g (row 0: %.3g)\n", k.c_str(), worst, worst_row0);
        if (kind == Absent::CosineTemporal) {
            // Angles reach ~100 rad, where one float32 ulp of the angle (torch may round it differently) is 7.6e-6.
            EXPECT_TRUE(tp_test::within(worst, 8e-6)) << k << ": " << worst;
            // Inference uses only row 0 (one frame): it must be exact.
            EXPECT_EQ(worst_row0, 0.0) << k;
        } else {
            EXPECT_TRUE(tp_test::within(worst, 2.4e-7)) << k << ": " << worst << ", more than 2 float32 ulps of 1 from torch's cos / sin";
        }
        ++compared;
    }
    EXPECT_EQ(compared, 1 + 2 * cfg.dit_layers);
}
