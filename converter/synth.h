// Synthetic FLOWER / ThinkProprio checkpoints with random weights under the real key names (model-spec 3.1, 1.3,
// 1.4, 9.9), for tests, demos and benchmarks (no downloads exist here).
//
// Determinism: every tensor has its own random stream, seeded from (seed, tensor name) only:
//   stream = splitmix64 state initialised to mix64(seed * 0x9E3779B97F4A7C15 + fnv1a64(name))
//   uniform u = ((next() >> 11) + 1) * 2^-53 in (0, 1]
//   normals by Box-Muller in double: r = sqrt(-2 ln u1), z0 = r cos(2 pi u2), z1 = r sin(2 pi u2) (both used, in order)
//   value = float(mean + std * z), rounded once to the output dtype.
// So the same seed gives a byte-identical file, independent of thread count and tensor order.
//
// Scales ("sane": activations stay O(1) through the network):
//   nn.Linear / conv weights  N(0, (gain / sqrt(fan_in))^2), gain 1; depthwise 3x3 convs gain 0.3 (they sit on a
//                             residual path without a norm); image_projection (x·W, [in, out]) fan_in = rows;
//                             adaLN modCX gain 0.5; adaLN_modulation.2 gain 0.5 (NON-zero: the paths are exercised);
//                             channel attention's q and k rows (the first 2C rows of qkv) gain n^-1/4, n = the stage's
//                             token count at image_size: its logits sum q k over all n tokens, so on a smooth image
//                             (coherent tokens) gain 1 gives logits ~ sqrt(n), a near one-hot softmax that amplifies
//                             weight rounding ~40x (seen with seed 8); trained Florence weights do not do that
//   biases                    N(0, 0.02^2)
//   norm weights              1 + N(0, 0.05^2);  LayerNorm biases N(0, 0.02^2)
//   word embedding (shared)   N(0, 0.5^2) (large enough that text and proprio tokens matter); the encoder
//                             embed_tokens alias is a byte copy of it; prompt_embeds N(0, 0.5^2) (its own row, not
//                             row 51289, as FLOWER's captured <Flow> embedding)
//   embed_positions N(0, 0.1^2), image_pos_embed rows/cols N(0, 0.5^2), action_space_embedder table N(0, 1)
//   final_logits_bias         zeros (a zero-initialised buffer in Florence-2)
//   RoPE cos / sin            [query_seq_len, head_dim/2], and pos_idx_to_embed [temporal_max, Vl]: the values the
//                             loader makes when they are absent (absent_table_values, runtime/tensor_table.cpp)
#pragma once
#include <cstdint>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "formats/checkpoint.h"
#include "runtime/config.h"

namespace tp {

class SplitMix64 {
public:
    explicit SplitMix64(uint64_t state) : s_(state) {}
    uint64_t next();
    double uniform();  // (0, 1]
    double normal();   // Box-Muller, standard normal
    static uint64_t mix(uint64_t z);

private:
    uint64_t s_;
    bool have_spare_ = false;
    double spare_ = 0.0;
};

uint64_t synth_stream_seed(uint64_t seed, const std::string& tensor_name);

struct SynthOptions {
    uint64_t seed = 0;
    bool flower = false;      // plain FLOWER: no selector.* tensors, no prompt_embeds, flower_mode = true
    DType dtype = DType::F32; // F32, F16 or BF16
    bool ema = false;         // .ckpt only: also write callbacks.EMA.ema_weights (state-dict order)
};

enum class SynthInit { Normal, NormOnes, Zeros, CopyOf, RopeCos, RopeSin, TemporalSinCos };

struct SynthSpec {
    std::string name;
    std::vector<int64_t> shape;  // PyTorch order
    SynthInit init = SynthInit::Normal;
    double mean = 0.0, std = 0.0;  // Normal: mean + std * z; NormOnes: 1 + std * z
    int64_t head_elems = 0;        // Normal: the first head_elems values use head_std instead of std
    double head_std = 0.0;
    std::string copy_of;           // CopyOf
    int64_t numel() const;
};

// The state dict of a FLOWER (flower) or ThinkProprio model for cfg, in the order the modules register them (the
// order of the trained tiny checkpoint). Includes keys inference drops (final_logits_bias, the embed_tokens alias,
// action_space_embedder.*, the joint_single / bimanual_nav action spaces with d = 8 / 16).
std::vector<SynthSpec> synth_layout(const ModelConfig& cfg, bool flower);

struct SynthTensor {
    std::string name;
    std::vector<int64_t> shape;
    DType dtype = DType::F32;
    std::vector<uint8_t> data;  // contiguous, row-major
};

// Generates the values (threads over tensors; the result does not depend on the thread count).
// `ema_of`: when true, returns EMA weights instead: every random tensor gets value + 0.1 * std * z from the stream
// of "<name>#ema"; deterministic tensors (buffers, copies) are equal to the state dict's.
std::vector<SynthTensor> synth_tensors(const ModelConfig& cfg, const SynthOptions& opt, bool ema_of = false);

// "tiny" / "full" (spec 10), else a configuration JSON file; flower sets flower_mode.
ModelConfig synth_config(const std::string& which, bool flower);
// The X.config.json contents: cfg.to_json() plus seed, n_tensors, n_values.
nlohmann::json synth_config_json(const ModelConfig& cfg, const SynthOptions& opt, size_t n_tensors, int64_t n_values);

struct SynthResult {
    size_t n_tensors = 0;
    int64_t n_values = 0;
    uint64_t bytes = 0;
    std::string config_path;
};
// Writes out (.safetensors: flat state dict, __metadata__ {"format": "pt", "config": JSON};
// .ckpt / .pt / .pth: Lightning layout with hyper_parameters = the config JSON) and out + ".config.json".
SynthResult write_synth_checkpoint(const std::string& out, const ModelConfig& cfg, const SynthOptions& opt);

}  // namespace tp
