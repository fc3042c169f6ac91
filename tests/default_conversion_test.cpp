// The default conversion keeps the policy's decisions (issue 11): on the shipped episodes with the trained tiny
// checkpoint, the default (f32 matrices, q8_0 word embedding plus the exact f32 rows of pre.tok_embd_rows) keeps
// the kept sets of the f32 conversion at every step, measured with quant-report; without the exact rows the same
// q8_0 embedding flips some (so the test can fail). The exact-row table itself: which ids it holds, that the runtime
// reads those rows, and the loader's checks of its metadata.
#include <gtest/gtest.h>

#include <algorithm>
#include <cstring>
#include <nlohmann/json.hpp>

#include "converter/precompute.h"
#include "formats/gguf.h"
#include "runtime/config.h"
#include "runtime/model.h"
#include "tests/test_util.h"

using namespace tp;

namespace {

std::string test_data(const std::string& rel) { return tp_test::source_dir() + "/tests/data/" + rel; }

struct Models {
    std::string dir, f32, def, no_rows;
};

const Models& models() {
    static Models m = [] {
        Models x;
        x.dir = tp_test::temp_dir("default_conversion");
        const std::string base = tp_test::cli() + " convert '" + test_data("trained-tiny/thinkproprio-tiny-toy.ckpt") +
                                 "' --quiet --tokenizer '" + test_data("florence2/tokenizer.json") + "'";
        x.f32 = x.dir + "/f32.gguf";
        x.def = x.dir + "/default.gguf";
        x.no_rows = x.dir + "/no-rows.gguf";
        for (auto [out, extra] : {std::pair<std::string, std::string>{x.f32, "--type f32 --embed-type f32"},
                                  {x.def, ""},
                                  {x.no_rows, "--embed-f32-rows 0"}}) {
            auto r = tp_test::run(base + " --out '" + out + "' " + extra);
            if (r.exit_code != 0) throw std::runtime_error("convert failed: " + r.err);
        }
        return x;
    }();
    return m;
}

nlohmann::json quant_report(const std::string& candidate) {
    std::string cmd = tp_test::cli() + " quant-report '" + models().f32 + "' '" + candidate + "' --json --quiet";
    for (const char* e : {"toy-5001", "toy-5002", "toy-5003"}) cmd += std::string(" --episode '") + test_data("episodes/") + e + "'";
    auto r = tp_test::run(cmd);
    EXPECT_EQ(r.exit_code, 0) << r.err;
    return nlohmann::json::parse(r.out);
}

TEST(DefaultConversion, KeepsTheKeptSetsOfF32OnTheShippedEpisodes) {
    const auto j = quant_report(models().def);
    EXPECT_EQ(j["n_steps"], 96);
    for (const char* set : {"lang", "prop", "union"}) EXPECT_EQ(j["kept"][set]["steps_differ"], 0) << set;
    EXPECT_EQ(j["votes_changed"]["lang"], 0);
    EXPECT_EQ(j["votes_changed"]["prop"], 0);
    // The word embedding is still compressed.
    GGUFReader g(models().def);
    EXPECT_EQ(g.tensor("t.tok_embd").type, GGMLType::Q8_0);
    EXPECT_LT(g.file_size(), GGUFReader(models().f32).file_size());
}

TEST(DefaultConversion, WithoutTheExactRowsTheSameEmbeddingFlipsSelections) {
    const auto j = quant_report(models().no_rows);
    EXPECT_GT(j["kept"]["lang"]["steps_differ"].get<int>(), 0);
    GGUFReader g(models().no_rows);
    EXPECT_EQ(g.find_tensor("pre.tok_embd_rows"), nullptr);
    EXPECT_EQ(g.find("thinkproprio.precomputed.embd_row_ids"), nullptr);
}

TEST(DefaultConversion, ExactRowsHoldTheSourceRowsOfTheChosenIds) {
    GGUFReader d(models().def), f(models().f32);
    const ModelConfig cfg = ModelConfig::from_gguf(d);
    const std::vector<int64_t> ids = d.get_i64_array("thinkproprio.precomputed.embd_row_ids");
    ASSERT_TRUE(std::is_sorted(ids.begin(), ids.end()));
    auto has = [&](int64_t id) { return std::binary_search(ids.begin(), ids.end(), id); };
    for (int64_t i = 0; i < 8192; ++i) ASSERT_TRUE(has(i)) << i;
    for (int b = 0; b < cfg.n_bins; ++b) EXPECT_TRUE(has(cfg.vocab_V - 1 - b)) << b;
    EXPECT_TRUE(has(d.get_i64("thinkproprio.flow_token_id")));
    for (int64_t t : {45443, 35222, 47210, 41241}) EXPECT_TRUE(has(t)) << t;  // template ids above 8192
    const GGUFTensorInfo& rows = d.tensor("pre.tok_embd_rows");
    ASSERT_EQ(rows.torch_shape(), (std::vector<int64_t>{static_cast<int64_t>(ids.size()), cfg.text_d}));
    const GGUFTensorInfo& src = f.tensor("t.tok_embd");  // the f32 conversion's rows are the checkpoint's
    for (size_t i = 0; i < ids.size(); i += 97)
        EXPECT_EQ(std::memcmp(rows.data + i * cfg.text_d * 4, src.data + ids[i] * cfg.text_d * 4, cfg.text_d * 4), 0)
            << "id " << ids[i];
    // and the runtime reads them: a token in the table gives the f32 row, one outside it the q8_0 row
    auto m = Model::load(models().def);
    std::vector<float> row(static_cast<size_t>(cfg.text_d)), stored(row.size());
    m->text.token_row(ids[5], row.data());
    EXPECT_EQ(std::memcmp(row.data(), src.data + ids[5] * cfg.text_d * 4, row.size() * 4), 0);
    int64_t outside = 20000;
    while (has(outside)) ++outside;
    m->text.token_row(outside, row.data());
    m->text.tok_embd.row_f32(outside, stored.data());
    EXPECT_EQ(row, stored);
}

TEST(DefaultConversion, LoaderChecksTheExactRowIds) {
    GGUFReader d(models().def);
    const std::vector<int64_t> ids = d.get_i64_array("thinkproprio.precomputed.embd_row_ids");
    auto rewrite = [&](const std::string& out, std::vector<int64_t> new_ids) {
        GGUFWriter w;
        w.set_tensor_checksums(true);  // computed again for the copy (set() refuses the stored ones)
        for (const auto& [key, value] : d.metadata()) {
            if (key == kTensorChecksumKey) continue;
            if (key != "thinkproprio.precomputed.embd_row_ids") {
                w.set(key, value);
                continue;
            }
            std::vector<GGUFValue> v;
            for (int64_t id : new_ids) v.push_back(GGUFValue::i32(static_cast<int32_t>(id)));
            w.set(key, GGUFValue::arr(GGUFType::INT32, v));
        }
        for (const GGUFTensorInfo& t : d.tensors()) w.add_tensor_copy(t.name, t.type, t.dims, t.data);
        w.write(out);
        return out;
    };
    auto load_error = [](const std::string& path) {
        try {
            Model::load(path);
        } catch (const std::exception& e) {
            return std::string(e.what());
        }
        return std::string("(loaded)");
    };
    std::vector<int64_t> swapped = ids;
    std::swap(swapped[3], swapped[4]);
    EXPECT_NE(load_error(rewrite(models().dir + "/unsorted.gguf", swapped)).find("embd_row_ids[4]"), std::string::npos);
    std::vector<int64_t> outside = ids;
    outside.back() = 1 << 20;
    const std::string e = load_error(rewrite(models().dir + "/outside.gguf", outside));
    EXPECT_NE(e.find("is outside [0, "), std::string::npos) << e;
    std::vector<int64_t> shorter(ids.begin(), ids.end() - 1);
    const std::string s = load_error(rewrite(models().dir + "/short.gguf", shorter));
    EXPECT_NE(s.find("pre.tok_embd_rows"), std::string::npos) << s;  // the table's shape no longer fits
}

}  // namespace
