// Model hyperparameters: the flat configuration JSON of model-spec section 10.1, as the converter reads it and as
// GGUF metadata stores it (keys "thinkproprio.<json key>"). Missing JSON keys take the Florence-2-large / FLOWER
// values (the `full` column of section 10); the tiny test configuration is ModelConfig::tiny().
#pragma once
#include <cstdint>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

namespace tp {

class GGUFReader;
class GGUFWriter;

struct ModelConfig {
    // vision (DaViT + image projection)
    std::vector<int> davit_dims{256, 512, 1024, 2048};
    std::vector<int> davit_depths{1, 1, 9, 1};
    std::vector<int> davit_heads{8, 16, 32, 64};
    std::vector<int> davit_groups{8, 16, 32, 64};
    int window_size = 12;
    std::vector<int> patch_size{7, 3, 3, 3};
    std::vector<int> patch_stride{4, 2, 2, 2};
    std::vector<int> patch_padding{3, 1, 1, 1};
    std::vector<bool> patch_prenorm{false, true, true, true};
    double mlp_ratio = 4.0;
    int pos_embed_rows = 50;
    int temporal_max = 100;
    int image_size = 224;
    // text encoder (BART-large-like, post-LN)
    int text_d = 1024;
    int text_layers = 12;
    int text_heads = 16;
    int text_ffn = 4096;
    int vocab_rows = 51290;
    int max_positions = 1024;
    int pos_offset = 2;
    int max_text_length = 77;
    double eps_ln = 1e-5;
    // action head (FLOWER flow transformer)
    int dit_dim = 1024;
    int dit_layers = 18;
    int dit_heads = 16;
    int dit_head_dim = 64;
    int dit_mlp_hidden = 2816;
    int lora_dim = 256;
    int freq_emb_size = 256;
    int query_seq_len = 100;
    double rope_theta = 32.0;
    int act_window = 10;
    int action_dim = 7;
    std::string action_type = "eef_delta";
    int n_action_spaces = 3;
    int num_sampling_steps = 4;
    double frequency_value = 3.0;
    double eps_rms = 1e-6;
    // proprio tokens (spec 9.2)
    int d_q = 15;
    std::vector<double> proprio_mean = std::vector<double>(15, 0.0);
    std::vector<double> proprio_std = std::vector<double>(15, 1.0);
    double q_min = -3.0;
    double q_max = 3.0;
    int n_bins = 256;
    int vocab_V = 51289;
    // mode
    bool flower_mode = false;  // true: plain FLOWER checkpoint (spec 9.7), no selector and no proprio tokens
    std::string name;          // informational

    static ModelConfig full();
    static ModelConfig tiny();

    // Reads the flat JSON object; missing keys keep their defaults. Unknown keys are appended to `warnings`
    // (never silently dropped); informational keys (name, seed, n_tensors, n_values, train_*, batch, lr) are
    // accepted. Wrong types / impossible values throw tp::Error naming `source` and the key.
    static ModelConfig from_json(const nlohmann::json& j, const std::string& source,
                                 std::vector<std::string>* warnings);
    nlohmann::json to_json() const;

    void write_gguf(GGUFWriter& w) const;                 // keys "thinkproprio.<json key>"
    static ModelConfig from_gguf(const GGUFReader& r);    // throws naming file and key

    // Checks internal consistency (list lengths = 4 stages, head dims divide, d_q = stats length, ...).
    void validate(const std::string& source) const;

    // Derived sizes.
    int n_stages() const { return static_cast<int>(davit_dims.size()); }
    int vision_dim() const { return davit_dims.back(); }
};

}  // namespace tp
