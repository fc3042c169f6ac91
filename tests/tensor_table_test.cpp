// The runtime's tensor table (runtime/tensor_table.h) is consistent with itself and with the converter's source
// spellings: optional exactly when a default is named, the loader's tables are f32 tables, every shape symbol
// evaluates for the tiny and full configurations, names are unique and fit GGUF's 63 bytes, and every tensor that
// is not precomputed has exactly one source spelling (name_rules() checks the join both ways).
#include <gtest/gtest.h>

#include <set>

#include "converter/name_table.h"
#include "runtime/tensor_table.h"

using namespace tp;

TEST(TensorTable, OptionalExactlyWhenADefaultIsNamed) {
    for (const TensorRule& r : tensor_rules()) {
        EXPECT_EQ((r.flags & kOptional) != 0, r.absent != Absent::NotAllowed) << r.name;
        if (loader_makes_table(r.absent)) {
            EXPECT_EQ(r.role, TensorRole::Table) << r.name;
        }
        if (r.flags & (kTimeGrid | kEmbdRows)) {
            EXPECT_TRUE(r.flags & kPrecomputed) << r.name;
            EXPECT_FALSE(r.flags & kOptional) << r.name << ": present exactly when its metadata is";
        }
        EXPECT_EQ(&tensor_rule(r.name), &r);
    }
}

TEST(TensorTable, ExpandsForTinyAndFullWithAndWithoutTimeGridAndExactEmbeddingRows) {
    for (bool full : {false, true})
        for (bool flower : {false, true})
            for (int grid : {0, 4})
              for (int embd_rows : {0, 300}) {
                ModelConfig c = full ? ModelConfig::full() : ModelConfig::tiny();
                c.flower_mode = flower;
                std::set<std::string> names;
                size_t time_grid = 0, selector = 0, exact_rows = 0;
                for (const ModelTensor& t : model_tensors(c, grid, embd_rows)) {
                    EXPECT_TRUE(names.insert(t.name).second) << "twice: " << t.name;
                    EXPECT_LE(t.name.size(), 63u) << t.name;
                    EXPECT_EQ(t.shape.size(), t.dim_from.size()) << t.name;
                    for (int64_t d : t.shape) EXPECT_GT(d, 0) << t.name;
                    time_grid += (t.rule->flags & kTimeGrid) != 0;
                    selector += (t.rule->flags & kThinkProprio) != 0;
                    if (t.rule->flags & kEmbdRows) {
                        ++exact_rows;
                        EXPECT_EQ(t.shape, (std::vector<int64_t>{embd_rows, c.text_d})) << t.name;
                    }
                }
                EXPECT_EQ(exact_rows, embd_rows ? 1u : 0u);
                EXPECT_EQ(time_grid, grid ? 2u + c.dit_layers : 0u);
                EXPECT_EQ(selector, flower ? 0u : 8u);  // 7 selector tensors + pre.prop_guide
            }
}

TEST(TensorTable, EveryTensorButThePrecomputedHasOneSourceSpelling) {
    size_t from_source = 0;
    for (const TensorRule& r : tensor_rules()) from_source += (r.flags & kPrecomputed) == 0;
    ASSERT_EQ(name_rules().size(), from_source);
    for (const NameRule& n : name_rules()) {
        EXPECT_EQ(n.gguf, n.tensor->name);
        EXPECT_FALSE(n.tensor->flags & kPrecomputed) << n.gguf;
    }
}

TEST(TensorTable, ShapeMismatchNamesTheConfigKey) {
    ModelConfig c = ModelConfig::tiny();
    for (const ModelTensor& t : model_tensors(c, 0)) {
        if (t.name != "v.conv.1.weight") continue;
        std::vector<int64_t> got = t.shape;
        got[1] += 1;
        EXPECT_EQ(shape_mismatch(t, got), "dim 1 is " + std::to_string(got[1]) + " but config davit_dims[0] gives " +
                                              std::to_string(t.shape[1]));
        EXPECT_EQ(shape_mismatch(t, {1, 2}), "2 dims instead of 4");
        EXPECT_EQ(shape_mismatch(t, t.shape), "");
        return;
    }
    FAIL() << "v.conv.1.weight not expanded";
}

// The layers nearest the votes take two int8 activation passes (runtime/tensor_table.h): every matrix of the last
// DaViT stage and the image projection, for Q8_0 / Q4_0 weights only; `inspect` and Model::kernel_layouts say so.
TEST(TensorTable, ResidualActivationsInTheLastVisionStageAndProjection) {
    for (bool full : {false, true}) {
        const ModelConfig c = full ? ModelConfig::full() : ModelConfig::tiny();
        const std::string last = "v.blk." + std::to_string(c.n_stages() - 1) + ".";
        size_t n = 0;
        for (const ModelTensor& t : model_tensors(c, 0)) {
            if (!used_through_linear(*t.rule)) continue;
            const bool want = t.name == "v.proj.weight" || t.name.rfind(last, 0) == 0;
            for (GGMLType type : {GGMLType::Q8_0, GGMLType::Q4_0}) {
                EXPECT_EQ(uses_residual_activations(c, t.name, type), want) << t.name;
                EXPECT_EQ(kernel_layout(c, t.name, type).find("int8 x2 activations") != std::string::npos, want);
            }
            for (GGMLType type : {GGMLType::F32, GGMLType::F16, GGMLType::BF16})
                EXPECT_FALSE(uses_residual_activations(c, t.name, type)) << t.name;
            n += want;
        }
        EXPECT_EQ(n, 1u + 8u * size_t(c.davit_depths.back())) << "v.proj + 8 matrices per depth unit";
    }
}
