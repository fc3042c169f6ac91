// The source -> GGUF name table: every canonical key maps or drops, historical spellings, drops, aliases, errors.
#include <gtest/gtest.h>

#include <set>

#include "converter/name_table.h"
#include "converter/synth.h"

using namespace tp;

namespace {

NameMatch::Kind kind_of(const NameTable& t, const std::string& k) { return t.classify(canonical_source_name(k)).kind; }

}  // namespace

TEST(NameTable, EverySynthKeyOfTinyAndFullMapsOrDrops) {
    for (bool full : {false, true}) {
        for (bool flower : {false, true}) {
            ModelConfig c = full ? ModelConfig::full() : ModelConfig::tiny();
            c.flower_mode = flower;
            NameTable table(c);
            std::set<int> hit;
            size_t dropped = 0, alias = 0;
            for (const SynthSpec& s : synth_layout(c, flower)) {
                NameMatch m = table.classify(s.name);
                ASSERT_TRUE(m.kind == NameMatch::Mapped || m.kind == NameMatch::Dropped || m.kind == NameMatch::Alias)
                    << s.name << " kind " << m.kind << " " << m.detail;
                if (m.kind == NameMatch::Mapped) {
                    EXPECT_TRUE(hit.insert(m.expected_index).second) << "two keys map to one tensor: " << s.name;
                    EXPECT_EQ(table.expected()[m.expected_index].shape, s.shape) << s.name;
                }
                if (m.kind == NameMatch::Dropped) ++dropped;
                if (m.kind == NameMatch::Alias) ++alias;
            }
            // Every expected tensor (required and optional) is produced by synth: the two tables agree. A plain
            // FLOWER state dict has no prompt_embeds (FLOWER keeps it outside the state dict).
            EXPECT_EQ(hit.size(), table.expected().size() - (flower ? 1 : 0));
            EXPECT_EQ(alias, 1u);
            EXPECT_EQ(dropped, 1u /*final_logits_bias*/ + 5u /*action_space_embedder*/ + 14u /*2 other spaces*/);
        }
    }
}

TEST(NameTable, ExpectedNamesFollowTheLayoutDocument) {
    ModelConfig c = ModelConfig::full();
    NameTable t(c);
    std::set<std::string> names;
    for (const auto& e : t.expected()) {
        EXPECT_LE(e.gguf.size(), 63u) << e.gguf;
        EXPECT_TRUE(names.insert(e.gguf).second) << "duplicate " << e.gguf;
    }
    auto g = [&](const std::string& k) { return t.gguf_name(k); };
    EXPECT_EQ(g("vlm.vision_tower.convs.0.proj.weight"), "v.conv.0.weight");
    EXPECT_EQ(g("vlm.vision_tower.convs.3.norm.bias"), "v.conv.3.norm.bias");
    EXPECT_EQ(g("vlm.vision_tower.blocks.2.8.spatial_block.conv1.fn.dw.weight"), "v.blk.2.8.sp.dw1.weight");
    EXPECT_EQ(g("vlm.vision_tower.blocks.2.8.channel_block.channel_attn.fn.qkv.bias"), "v.blk.2.8.ch.attn_qkv.bias");
    EXPECT_EQ(g("vlm.vision_tower.blocks.1.0.spatial_block.window_attn.norm.weight"), "v.blk.1.0.sp.attn_norm.weight");
    EXPECT_EQ(g("vlm.vision_tower.blocks.0.0.channel_block.ffn.fn.net.fc2.weight"), "v.blk.0.0.ch.ffn_down.weight");
    EXPECT_EQ(g("vlm.image_projection"), "v.proj.weight");
    EXPECT_EQ(g("vlm.image_pos_embed.column_embeddings.weight"), "v.pos_col");
    EXPECT_EQ(g("vlm.visual_temporal_embed.pos_idx_to_embed"), "v.temporal");
    EXPECT_EQ(g("vlm.language_model.model.shared.weight"), "t.tok_embd");
    EXPECT_EQ(g("vlm.language_model.model.encoder.embed_tokens.weight"), "t.tok_embd");  // alias
    EXPECT_EQ(g("prompt_embeds"), "t.flow_embd");
    EXPECT_EQ(g("vlm.language_model.model.encoder.layers.11.final_layer_norm.weight"), "t.blk.11.ffn_norm.weight");
    EXPECT_EQ(g("vlm.language_model.model.encoder.layers.0.self_attn.out_proj.bias"), "t.blk.0.attn_out.bias");
    EXPECT_EQ(g("selector.prop.guide_norm.weight"), "s.prop.guide_norm.weight");
    EXPECT_EQ(g("selector.ctx_proj.bias"), "s.ctx_proj.bias");
    EXPECT_EQ(g("cond_linear.weight"), "a.cond_proj.weight");
    EXPECT_EQ(g("frequency_embedder.mlp.2.bias"), "a.f_embd.fc2.bias");
    EXPECT_EQ(g("adaln.eef_delta.modCX.1.weight"), "a.adaln_global.weight");
    EXPECT_EQ(g("action_decoders.eef_delta.weight"), "a.act_dec.weight");
    EXPECT_EQ(g("dit.17.self_attn.cos"), "a.blk.17.rope_cos");
    EXPECT_EQ(g("dit.5.mlp.fc1.weight"), "a.blk.5.ffn_gate.weight");
    EXPECT_EQ(g("dit.5.mlp.fc2.weight"), "a.blk.5.ffn_up.weight");
    EXPECT_EQ(g("dit.5.mlp.proj.weight"), "a.blk.5.ffn_down.weight");
    EXPECT_EQ(g("dit.5.adaLN_modulation.2.bias"), "a.blk.5.ada_up.bias");
    EXPECT_EQ(g("dit.0.cross_attn.proj.weight"), "a.blk.0.ca_out.weight");
    // Shapes of the full model (spec 3.1 / 1.3 / 1.4).
    auto shape = [&](const std::string& k) {
        NameMatch m = t.classify(k);
        return m.expected_index >= 0 ? t.expected()[m.expected_index].shape : std::vector<int64_t>{};
    };
    EXPECT_EQ(shape("vlm.image_projection"), (std::vector<int64_t>{2048, 1024}));
    EXPECT_EQ(shape("vlm.vision_tower.convs.1.norm.weight"), (std::vector<int64_t>{256}));  // prenorm: input ch
    EXPECT_EQ(shape("vlm.vision_tower.convs.0.norm.weight"), (std::vector<int64_t>{256}));
    EXPECT_EQ(shape("vlm.vision_tower.convs.2.proj.weight"), (std::vector<int64_t>{1024, 512, 3, 3}));
    EXPECT_EQ(shape("vlm.language_model.model.encoder.embed_positions.weight"), (std::vector<int64_t>{1026, 1024}));
    EXPECT_EQ(shape("adaln.eef_delta.modCX.1.weight"), (std::vector<int64_t>{9216, 1024}));
    EXPECT_EQ(shape("dit.3.mlp.fc1.weight"), (std::vector<int64_t>{2816, 1024}));
    EXPECT_EQ(shape("dit.3.self_attn.sin"), (std::vector<int64_t>{100, 32}));
    EXPECT_EQ(shape("dit.3.adaLN_modulation.2.weight"), (std::vector<int64_t>{6144, 256}));
    EXPECT_EQ(shape("action_encoders.eef_delta.fc1.weight"), (std::vector<int64_t>{1024, 7}));
    // 1-D tensors are vectors, the embedding is the embedding, image_projection is transposed.
    for (const auto& e : t.expected()) {
        if (e.shape.size() == 1) {
            EXPECT_EQ(e.rule->role, TensorRole::Vector) << e.gguf;
        }
        if (e.shape.size() == 4) {
            EXPECT_EQ(e.rule->role, TensorRole::Conv) << e.gguf;
        }
        EXPECT_EQ((e.rule->flags & kTranspose) != 0, e.gguf == "v.proj.weight") << e.gguf;
        EXPECT_EQ(e.rule->role == TensorRole::Embed, e.gguf == "t.tok_embd") << e.gguf;
    }
    EXPECT_EQ(t.expected().size(), 4u * 4 + 12u * 16 * 2 + 6 + 5 + 12 * 16 + 7 + 17 + 18 * 22);
}

TEST(NameTable, HistoricalSpellingsMap) {
    EXPECT_EQ(canonical_source_name("agent.dit.0.norm1.weight"), "dit.0.norm1.weight");
    EXPECT_EQ(canonical_source_name("agent.vlm.language_encoder.layers.1.fc1.weight"),
              "vlm.language_model.model.encoder.layers.1.fc1.weight");
    EXPECT_EQ(canonical_source_name("vlm.language_encoder.embed_positions.weight"),
              "vlm.language_model.model.encoder.embed_positions.weight");
    EXPECT_EQ(canonical_source_name("dit.3.mlp.c_fc1.weight"), "dit.3.mlp.fc1.weight");
    EXPECT_EQ(canonical_source_name("dit.3.mlp.c_fc2.weight"), "dit.3.mlp.fc2.weight");
    EXPECT_EQ(canonical_source_name("agent.dit.3.mlp.c_proj.weight"), "dit.3.mlp.proj.weight");
    // Only a prefix `agent.` is stripped; canonical names pass unchanged.
    EXPECT_EQ(canonical_source_name("x.agent.y"), "x.agent.y");
    EXPECT_EQ(canonical_source_name("vlm.image_projection"), "vlm.image_projection");
    NameTable t(ModelConfig::tiny());
    EXPECT_EQ(t.gguf_name(canonical_source_name("agent.vlm.language_encoder.layers.1.self_attn.q_proj.weight")),
              "t.blk.1.attn_q.weight");
    EXPECT_EQ(t.gguf_name(canonical_source_name("agent.dit.1.mlp.c_proj.weight")), "a.blk.1.ffn_down.weight");
}

TEST(NameTable, UnusedKeysDropByGroup) {
    NameTable t(ModelConfig::tiny());
    auto group = [&](const std::string& k) {
        NameMatch m = t.classify(k);
        EXPECT_EQ(m.kind, NameMatch::Dropped) << k;
        return m.group;
    };
    EXPECT_EQ(group("vlm.language_model.model.decoder.layers.3.fc1.weight"), "decoder");
    EXPECT_EQ(group("vlm.language_model.model.decoder.embed_tokens.weight"), "decoder");
    EXPECT_EQ(group("vlm.language_model.lm_head.weight"), "lm_head");
    EXPECT_EQ(group("vlm.language_model.final_logits_bias"), "final_logits_bias");
    EXPECT_EQ(group("action_space_embedder.action_embeddings"), "action_space_embedder");
    EXPECT_EQ(group("action_space_embedder.mlp.2.bias"), "action_space_embedder");
    EXPECT_EQ(group("adaln.joint_single.modCX.1.weight"), "unused action spaces");
    EXPECT_EQ(group("adaln.bimanual_nav.modCX.1.weight"), "unused action spaces");
    EXPECT_EQ(group("action_encoders.bimanual_nav.fc2.bias"), "unused action spaces");
    EXPECT_EQ(group("action_decoders.joint_single.weight"), "unused action spaces");
    // The configured action space is mapped, not dropped; with another action_type the roles swap.
    EXPECT_EQ(t.classify("action_encoders.eef_delta.fc1.weight").kind, NameMatch::Mapped);
    ModelConfig js = ModelConfig::tiny();
    js.action_type = "joint_single";
    js.action_dim = 8;
    NameTable tj(js);
    EXPECT_EQ(tj.gguf_name("action_encoders.joint_single.fc1.weight"), "a.act_enc.fc1.weight");
    EXPECT_EQ(tj.classify("action_encoders.eef_delta.fc1.weight").kind, NameMatch::Dropped);
    // The embed_tokens alias.
    NameMatch a = t.classify("vlm.language_model.model.encoder.embed_tokens.weight");
    EXPECT_EQ(a.kind, NameMatch::Alias);
    EXPECT_EQ(a.group, "embed_tokens alias");
}

TEST(NameTable, UnknownAndOutOfRangeKeys) {
    NameTable t(ModelConfig::tiny());
    EXPECT_EQ(kind_of(t, "foo.bar"), NameMatch::Unknown);
    EXPECT_EQ(kind_of(t, "vlm.vision_tower.blocks.0.0.spatial_block.bogus.weight"), NameMatch::Unknown);
    EXPECT_EQ(kind_of(t, "dit.0.norm4.weight"), NameMatch::Unknown);
    EXPECT_EQ(kind_of(t, "vlm.vision_tower.head.weight"), NameMatch::Unknown);
    EXPECT_EQ(kind_of(t, "dit.01.norm1.weight"), NameMatch::Unknown);  // no leading zeros
    NameMatch m = t.classify("vlm.vision_tower.blocks.2.2.spatial_block.ffn.norm.weight");
    EXPECT_EQ(m.kind, NameMatch::OutOfRange);
    EXPECT_NE(m.detail.find("davit_depths[2]"), std::string::npos) << m.detail;
    m = t.classify("vlm.vision_tower.convs.4.proj.weight");
    EXPECT_EQ(m.kind, NameMatch::OutOfRange);
    EXPECT_NE(m.detail.find("davit_dims"), std::string::npos) << m.detail;
    m = t.classify("dit.2.norm1.weight");
    EXPECT_EQ(m.kind, NameMatch::OutOfRange);
    EXPECT_NE(m.detail.find("dit_layers"), std::string::npos) << m.detail;
    m = t.classify("vlm.language_model.model.encoder.layers.5.fc1.bias");
    EXPECT_EQ(m.kind, NameMatch::OutOfRange);
    EXPECT_NE(m.detail.find("text_layers"), std::string::npos) << m.detail;
    ModelConfig fl = ModelConfig::tiny();
    fl.flower_mode = true;
    NameTable tf(fl);
    m = tf.classify("selector.ctx_proj.weight");
    EXPECT_EQ(m.kind, NameMatch::OutOfRange);
    EXPECT_NE(m.detail.find("flower_mode"), std::string::npos) << m.detail;
    for (const auto& e : tf.expected()) EXPECT_NE(e.gguf.rfind("s.", 0), 0u) << e.gguf;
}

TEST(NameTable, PatternMatcher) {
    std::map<char, int> idx;
    EXPECT_TRUE(match_name_pattern("dit.{b}.norm1.weight", "dit.17.norm1.weight", "eef_delta", &idx));
    EXPECT_EQ(idx['b'], 17);
    EXPECT_TRUE(match_name_pattern("a.{s}.{j}.x", "a.3.0.x", "", &idx));
    EXPECT_EQ(idx['s'], 3);
    EXPECT_EQ(idx['j'], 0);
    EXPECT_FALSE(match_name_pattern("dit.{b}.norm1.weight", "dit.x.norm1.weight", "", nullptr));
    EXPECT_FALSE(match_name_pattern("dit.{b}.norm1.weight", "dit.1.norm1.weightx", "", nullptr));
    EXPECT_TRUE(match_name_pattern("adaln.{a}.w", "adaln.eef_delta.w", "eef_delta", nullptr));
    EXPECT_FALSE(match_name_pattern("adaln.{a}.w", "adaln.joint_single.w", "eef_delta", nullptr));
    EXPECT_TRUE(match_name_pattern("adaln.{w}.*", "adaln.joint_single.modCX.1.weight", "", nullptr));
    EXPECT_FALSE(match_name_pattern("adaln.{w}.*", "adaln..x", "", nullptr));
    EXPECT_TRUE(match_name_pattern("x.*", "x.", "", nullptr));
    EXPECT_FALSE(match_name_pattern("x.*", "y.a", "", nullptr));
}
