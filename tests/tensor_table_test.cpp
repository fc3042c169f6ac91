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
        if (r.flags & kTimeGrid) {
            EXPECT_TRUE(r.flags & kPrecomputed) << r.name;
        }
        EXPECT_EQ(&tensor_rule(r.name), &r);
    }
}

TEST(TensorTable, ExpandsForTinyAndFullWithAndWithoutTimeGrid) {
    for (bool full : {false, true})
        for (bool flower : {false, true})
            for (int grid : {0, 4}) {
                ModelConfig c = full ? ModelConfig::full() : ModelConfig::tiny();
                c.flower_mode = flower;
                std::set<std::string> names;
                size_t time_grid = 0, selector = 0;
                for (const ModelTensor& t : model_tensors(c, grid)) {
                    EXPECT_TRUE(names.insert(t.name).second) << "twice: " << t.name;
                    EXPECT_LE(t.name.size(), 63u) << t.name;
                    EXPECT_EQ(t.shape.size(), t.dim_from.size()) << t.name;
                    for (int64_t d : t.shape) EXPECT_GT(d, 0) << t.name;
                    time_grid += (t.rule->flags & kTimeGrid) != 0;
                    selector += (t.rule->flags & kThinkProprio) != 0;
                }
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
