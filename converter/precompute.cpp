// The converter's precomputed tables, made by the runtime's own functions over a partial Model whose weight views
// point at the source's f32 values, so a table and the run-time computation it replaces agree bit for bit.
#include "converter/precompute.h"

#include <algorithm>
#include <cstring>
#include <map>
#include <memory>

#include "base/error.h"
#include "runtime/action_head.h"
#include "runtime/model.h"
#include "runtime/selector.h"
#include "runtime/tensor_table.h"

namespace tp {
namespace {

// The writer calls producers later, at write time: hand it an owned copy of the table.
void add_table(GGUFWriter& w, const std::string& name, std::vector<int64_t> dims, const std::vector<float>& values) {
    auto owned = std::make_shared<std::vector<float>>(values);
    w.add_tensor(name, GGMLType::F32, std::move(dims), [owned](uint8_t* dst, size_t nbytes) {
        std::memcpy(dst, owned->data(), nbytes);
    });
}

}  // namespace

void add_precomputed_tables(const ModelConfig& cfg,
                            const std::function<std::vector<float>(const std::string&)>& get_f32, GGUFWriter& w) {
    auto model = Model::partial(cfg);
    Model& m = *model;
    // Default grid t = 1, 0.75, 0.5, 0.25 (as the Euler sampler computes it: (n - i) / n in f32)
    const int n = cfg.num_sampling_steps;
    std::vector<float> grid;
    for (int i = 0; i < n; ++i) grid.push_back(static_cast<float>(n - i) / static_cast<float>(n));
    const int T = static_cast<int>(grid.size());

    // Shapes of the inputs and of the tables, from the tensor table.
    std::map<std::string, ModelTensor> table;
    for (ModelTensor& t : model_tensors(cfg, T)) table[t.name] = std::move(t);
    auto shape_of = [&](const std::string& name) -> const std::vector<int64_t>& {
        auto it = table.find(name);
        if (it == table.end()) fail("precompute: tensor '", name, "' is not in the tensor table for this config");
        return it->second.shape;
    };
    std::map<std::string, std::vector<float>> store;  // keeps the f32 copies alive while the tables are computed
    auto view = [&](const std::string& name) {
        std::vector<float>& v = store[name];
        v = get_f32(name);
        Tensor t;
        t.name = name;
        t.type = GGMLType::F32;
        t.shape = shape_of(name);
        int64_t count = 1;
        for (int64_t d : t.shape) count *= d;
        if (static_cast<int64_t>(v.size()) != count)
            fail("precompute: tensor '", name, "' has ", v.size(), " values, expected ", count);
        t.data = v.data();
        return t;
    };
    // GGUF dims are ne0 first: the reverse of the table's PyTorch-order shape.
    auto add = [&](const std::string& name, const std::vector<float>& values) {
        const std::vector<int64_t>& shape = shape_of(name);
        add_table(w, name, std::vector<int64_t>(shape.rbegin(), shape.rend()), values);
    };
    const int A = cfg.dit_dim, D = cfg.text_d;
    ActionWeights& a = m.action;
    a.t_fc1_w = view("a.t_embd.fc1.weight");
    a.t_fc1_b = view("a.t_embd.fc1.bias");
    a.t_fc2_w = view("a.t_embd.fc2.weight");
    a.t_fc2_b = view("a.t_embd.fc2.bias");
    a.f_fc1_w = view("a.f_embd.fc1.weight");
    a.f_fc1_b = view("a.f_embd.fc1.bias");
    a.f_fc2_w = view("a.f_embd.fc2.weight");
    a.f_fc2_b = view("a.f_embd.fc2.bias");
    a.adaln_global = view("a.adaln_global.weight");
    a.blocks.resize(cfg.dit_layers);
    for (int b = 0; b < cfg.dit_layers; ++b) {
        auto name = [&](const char* pattern) { return tensor_name(pattern, -1, -1, b); };
        a.blocks[b].ada_down_w = view(name("a.blk.{b}.ada_down.weight"));
        a.blocks[b].ada_down_b = view(name("a.blk.{b}.ada_down.bias"));
        a.blocks[b].ada_up_w = view(name("a.blk.{b}.ada_up.weight"));
        a.blocks[b].ada_up_b = view(name("a.blk.{b}.ada_up.bias"));
    }

    std::vector<float> freq(A);
    frequency_condition(m, freq.data(), nullptr);
    std::vector<float> cond(static_cast<size_t>(T) * A);
    std::vector<std::vector<float>> mods(cfg.dit_layers, std::vector<float>(static_cast<size_t>(T) * 6 * A));
    TimeConditioning tc;
    for (int g = 0; g < T; ++g) {
        compute_time_conditioning(m, grid[g], freq.data(), tc, nullptr);
        std::memcpy(&cond[static_cast<size_t>(g) * A], tc.cond.data(), sizeof(float) * A);
        for (int b = 0; b < cfg.dit_layers; ++b)
            std::memcpy(&mods[b][static_cast<size_t>(g) * 6 * A], &tc.mods[static_cast<size_t>(b) * 6 * A],
                        sizeof(float) * 6 * A);
    }
    std::vector<GGUFValue> grid_values;
    for (float t : grid) grid_values.push_back(GGUFValue::f32(t));
    w.set("thinkproprio.precomputed.t_grid", GGUFValue::arr(GGUFType::FLOAT32, grid_values));
    add("pre.freq_cond", freq);
    add("pre.cond", cond);
    for (int b = 0; b < cfg.dit_layers; ++b) add(tensor_name("pre.blk.{b}.mod", -1, -1, b), mods[b]);

    if (!cfg.flower_mode) {
        // Normalised proprio guidance rows for every bin: rms(tok_embd[V - 1 - b]) * prop.guide_norm.
        std::vector<float> embd = get_f32("t.tok_embd");
        if (static_cast<int64_t>(embd.size()) != static_cast<int64_t>(cfg.vocab_rows) * D)
            fail("precompute: t.tok_embd has ", embd.size(), " values, expected ", cfg.vocab_rows, " x ", D);
        std::vector<float> norm_w = get_f32("s.prop.guide_norm.weight");
        if (!norm_w.empty() && static_cast<int>(norm_w.size()) != D)
            fail("precompute: s.prop.guide_norm.weight has ", norm_w.size(), " values, expected ", D);
        std::vector<float> prop_guide(static_cast<size_t>(cfg.n_bins) * D);
        for (int b = 0; b < cfg.n_bins; ++b) {
            const int id = cfg.vocab_V - 1 - b;
            if (id < 0 || id >= cfg.vocab_rows) fail("precompute: proprio token id ", id, " outside the vocabulary");
            selector_guide_rows(&embd[static_cast<size_t>(id) * D], 1, D, norm_w.empty() ? nullptr : norm_w.data(),
                                1e-6, &prop_guide[static_cast<size_t>(b) * D]);
        }
        add("pre.prop_guide", prop_guide);
    }
}

std::vector<int64_t> exact_embedding_row_ids(const ModelConfig& cfg, int n_first,
                                             const std::vector<int32_t>& template_ids, int64_t flow_id) {
    std::vector<int64_t> ids;
    for (int64_t i = 0; i < std::min<int64_t>(n_first, cfg.vocab_rows); ++i) ids.push_back(i);
    for (int32_t t : template_ids) ids.push_back(t);
    if (!cfg.flower_mode)
        for (int b = 0; b < cfg.n_bins; ++b) ids.push_back(cfg.vocab_V - 1 - b);
    ids.push_back(flow_id);
    std::sort(ids.begin(), ids.end());
    ids.erase(std::unique(ids.begin(), ids.end()), ids.end());
    for (int64_t id : ids)
        if (id < 0 || id >= cfg.vocab_rows) fail("exact embedding rows: token id ", id, " outside the vocabulary");
    return ids;
}

void add_exact_embedding_rows(const ModelConfig& cfg, const std::vector<int64_t>& ids, const std::vector<float>& embd,
                              GGUFWriter& w) {
    const int64_t D = cfg.text_d;
    if (static_cast<int64_t>(embd.size()) != static_cast<int64_t>(cfg.vocab_rows) * D)
        fail("exact embedding rows: t.tok_embd has ", embd.size(), " values, expected ", cfg.vocab_rows, " x ", D);
    std::vector<float> rows(ids.size() * static_cast<size_t>(D));
    std::vector<GGUFValue> id_values;
    for (size_t i = 0; i < ids.size(); ++i) {
        std::memcpy(&rows[i * D], &embd[static_cast<size_t>(ids[i] * D)], sizeof(float) * D);
        id_values.push_back(GGUFValue::i32(static_cast<int32_t>(ids[i])));
    }
    w.set("thinkproprio.precomputed.embd_row_ids", GGUFValue::arr(GGUFType::INT32, id_values));
    add_table(w, "pre.tok_embd_rows", {D, static_cast<int64_t>(ids.size())}, rows);
}

}  // namespace tp
