// One control step, top to bottom: two camera images, an instruction and a robot state -> a 10 x 7 action chunk.
// The loaded Model is read-only and shared; every buffer a step writes lives in PolicyState, created once and
// reused, so repeated steps allocate nothing new once sizes are known.
#pragma once
#include <cstdint>
#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "base/error.h"
#include "kernels/kernels.h"
#include "runtime/action_head.h"
#include "runtime/davit.h"
#include "runtime/encoder.h"
#include "runtime/image.h"
#include "runtime/model.h"
#include "runtime/selector.h"

namespace tp {

struct Observation {
    const uint8_t* static_rgb = nullptr;  // height x width x 3, RGB
    int static_width = 0, static_height = 0;
    const uint8_t* gripper_rgb = nullptr;
    int gripper_width = 0, gripper_height = 0;
    size_t static_stride = 0, gripper_stride = 0;  // bytes per row; 0: tightly packed (width * 3)
    std::string instruction;
    std::vector<double> proprio;          // d_q raw values (ignored in FLOWER mode)
    const float* noise = nullptr;         // act_window x action_dim initial z at t = 1; null: drawn from seed
    uint64_t seed = 0;
};

// An observation whose two views point into decoded images (which must outlive it); the rest is left default.
Observation observation_from_images(const RgbImage& static_view, const RgbImage& gripper_view);

struct PolicyOptions {
    int image_size = 0;      // 0: the model's image_size; else images are brought to this size (e.g. 112)
    int n_steps = 0;         // 0: the model's num_sampling_steps
    bool keep_intermediates = false;  // fill the debug fields of PolicyResult (for --dump and tests)
    // Asked between stages and before every velocity evaluation; true stops the step by throwing Aborted (the
    // state stays usable for the next step).
    std::function<bool()> should_abort;
};

// What policy_predict throws when should_abort says so.
struct Aborted : Error {
    Aborted() : Error("aborted by the abort callback") {}
};

struct StageTimings {
    double preprocess = 0, vision = 0, selector = 0, encoder = 0, action = 0, total = 0;  // milliseconds
};

struct PolicyResult {
    std::vector<float> actions, actions_preclamp;  // act_window x action_dim
    std::vector<int> kept_lang, kept_prop, kept;   // indices into the N_v visual tokens (static view first)
    int lang_only = 0, prop_only = 0, both = 0;
    int selector_fallback_rows = 0;                // votes not certified in f32, recomputed in double (selector.h)
    std::vector<int32_t> token_ids, proprio_ids;
    int n_visual_tokens = 0, n_encoder_tokens = 0;
    int nfe = 0;  // velocity evaluations of the sampler
    StageTimings timings;
    // intermediates (keep_intermediates)
    std::vector<float> noise, pixel_static, davit_static, visual_tokens, context_token, encoder_input,
        encoder_output, context;
    std::vector<int> selector_lang_argmax, selector_prop_argmax;
    std::vector<std::vector<float>> velocities;
    int davit_grid = 0;
};

class PolicyState {
public:
    PolicyState(const Model& m, int n_threads);
    ThreadPool& pool() { return pool_; }

    // buffers
    DavitScratch davit;
    EncoderScratch encoder;
    ActionScratch action;
    ActionContext action_ctx;
    TimeConditioning time_cond;
    SelectorResult selection;
    std::vector<float> pixels, view_pixels, grid_tokens, pooled, visual, text_embd, prop_embd, prop_guide, sequence, z;

private:
    ThreadPool pool_;
};

// Validates the observation (image sizes and channels, proprio length and finiteness) and runs the step.
void policy_predict(const Model& m, PolicyState& st, const Observation& obs, const PolicyOptions& opt,
                    PolicyResult& out);

// B observations, each exactly as a single call (FLOWER pads a batch's prompts with unmasked <pad> tokens, which
// makes its results depend on the batch; here every observation keeps its own sequence length).
void policy_predict_batch(const Model& m, PolicyState& st, const std::vector<Observation>& obs,
                          const PolicyOptions& opt, std::vector<PolicyResult>& out);

}  // namespace tp
