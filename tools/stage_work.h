// The work of one control step per stage, for the roofline columns of `bench` and `make bench-compare`: model
// FLOPs (2 per multiply-add of the matrix products, convolutions and attention products this runtime performs; norms,
// softmax and activations are not counted) and the bytes of weight matrices a stage must read, in the model file's
// storage types. Counted from the model's configuration and tensors and the step's token counts.
#pragma once
#include <nlohmann/json.hpp>

#include "runtime/model.h"
#include "runtime/policy.h"

namespace tp_cli {

struct StageWork {
    double flop = 0;
    double weight_bytes = 0;        // every weight matrix of the stage once, as stored
    double weight_bytes_f32 = 0;    // the same matrices at 4 bytes per value (what an f32 engine reads)
};

struct StepWork {
    StageWork vision, selector, encoder, action;
    // Action-head weight bytes: matrices read once per chunk (cond_linear, every block's cross-attention K / V of
    // the context) and per Euler step (the rest); streamed = once + steps x per_step. Stored types and at f32.
    double action_once_bytes = 0, action_per_step_bytes = 0, action_once_bytes_f32 = 0, action_per_step_bytes_f32 = 0;
    double action_streamed_bytes = 0, action_streamed_bytes_f32 = 0;
    int views = 2, steps = 0;
};

// r: a finished step of m at image_size px (r.n_encoder_tokens, token counts).
StepWork step_work(const tp::Model& m, const tp::PolicyResult& r, int image_size);
nlohmann::json to_json(const StepWork& w);

}  // namespace tp_cli
