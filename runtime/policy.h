// One control step, top to bottom: two camera images, an instruction and a robot state -> a 10 x 7 action chunk.
// The loaded Model is read-only and shared; the buffers a step writes live in PolicyState, created once per run
// and reused (all but one, below). Allocation contract (pinned by tests/policy_alloc_test.cpp): once the state's
// buffers have grown to a step's sizes (image size, kept-token count, prompt length), another such step with the
// default sampler makes no heap allocation on any thread; the prompt is tokenized again only when the instruction
// changes. Outside the contract: the SUNDIALS samplers (solver memory is created per chunk) and --dump's
// intermediates. The buffer not in PolicyState is matmul's per-thread scratch (kernels/kernels.h): once grown to
// its largest need it allocates nothing either (the test counts every thread's allocations).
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
#include "runtime/finite_check.h"
#include "runtime/image.h"
#include "runtime/model.h"
#include "runtime/samplers/sampler.h"
#include "runtime/selector.h"

namespace tp {

// Largest accepted |value| of a caller's initial noise. The noise is a standard normal draw (the seeded generator
// never exceeds 8.6); far larger values only overflow the action head (3e38 made every action NaN), so they are
// refused as bad input instead of being run.
constexpr float kMaxNoiseAbs = 1000.0f;

struct Observation {
    const uint8_t* static_rgb = nullptr;  // height x width x 3, RGB
    int static_width = 0, static_height = 0;
    const uint8_t* gripper_rgb = nullptr;
    int gripper_width = 0, gripper_height = 0;
    size_t static_stride = 0, gripper_stride = 0;  // bytes per row; 0: tightly packed (width * 3)
    std::string instruction;
    std::vector<double> proprio;          // d_q raw values (ignored in FLOWER mode)
    const float* noise = nullptr;         // act_window x action_dim initial z at t = 1 (finite, |z| <= kMaxNoiseAbs);
                                          // null: drawn from seed
    uint64_t seed = 0;
};

// An observation whose two views point into decoded images (which must outlive it); the rest is left default.
Observation observation_from_images(const RgbImage& static_view, const RgbImage& gripper_view);

struct PolicyOptions {
    int image_size = 0;      // 0: the model's image_size; else images are brought to this size (e.g. 112)
    SamplerSpec sampler;     // default-constructed: the model's euler:num_sampling_steps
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
    // milliseconds; action = the cross-attention context plus the sampler, sampler = the integration alone
    double preprocess = 0, vision = 0, selector = 0, encoder = 0, action = 0, sampler = 0, total = 0;
};

struct PolicyResult {
    std::vector<float> actions, actions_preclamp;  // act_window x action_dim
    std::vector<int> kept_lang, kept_prop, kept;   // indices into the N_v visual tokens (static view first)
    int lang_only = 0, prop_only = 0, both = 0;
    int selector_fallback_rows = 0;                // votes not certified in f32, recomputed in double (selector.h)
    std::vector<int32_t> token_ids, proprio_ids;
    int n_visual_tokens = 0, n_encoder_tokens = 0;
    StageTimings timings;
    std::string sampler;           // the spec that ran, canonical ("euler:4")
    SamplerStats sampler_stats;    // NFE, steps, failed steps, wall time
    // intermediates (keep_intermediates)
    std::vector<float> noise, pixel_static, davit_static, davit_gripper, visual_tokens, context_token, encoder_input,
        encoder_output, context;
    std::vector<int> selector_lang_argmax, selector_prop_argmax;
    std::vector<std::vector<float>> velocities;  // every velocity evaluation, in call order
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
    SamplerWorkspace sampler;
    std::vector<float> pixels, view_pixels, grid_tokens, pooled, visual, text_embd, prop_embd, prop_guide, sequence;
    std::vector<float> noise, z;  // the chunk's initial z at t = 1, and the sampler's state
    std::vector<float> flow_embd;
    std::vector<int> proprio_bins;
    // The prompt's ids for prompt_instruction (tokenized again only when the instruction changes).
    std::string prompt_instruction;
    std::vector<int32_t> prompt_ids;
    bool prompt_ids_valid = false;

private:
    ThreadPool pool_;
};

// Validates the observation (image sizes and channels, proprio length and finiteness, noise finite and within
// kMaxNoiseAbs; tp::Error naming the argument and index) and runs the step: policy_encode, then policy_sample with
// opt.sampler. Every stage's output is checked for NaN / Inf: the first stage that produced one is named in a
// NonFiniteError (runtime/finite_check.h), so a non-finite action is never returned.
void policy_predict(const Model& m, PolicyState& st, const Observation& obs, const PolicyOptions& opt,
                    PolicyResult& out);

// The two halves of policy_predict, for comparing samplers on one observation (`thinkproprio samplers`):
// policy_encode runs everything before the sampler (images to encoder, the action head's cross-attention K/V, the
// initial noise) into st; policy_sample integrates the flow from st's noise with one spec and fills the actions,
// the sampler fields and timings. policy_sample can run any number of times after one policy_encode.
void policy_encode(const Model& m, PolicyState& st, const Observation& obs, const PolicyOptions& opt,
                   PolicyResult& out);
// should_abort is asked before each velocity evaluation (policy_encode asks opt.should_abort between stages).
void policy_sample(const Model& m, PolicyState& st, const SamplerSpec& spec, bool keep_intermediates,
                   PolicyResult& out, const std::function<bool()>& should_abort = {});

// B observations, each exactly as a single call (FLOWER pads a batch's prompts with unmasked <pad> tokens, which
// makes its results depend on the batch; here every observation keeps its own sequence length).
void policy_predict_batch(const Model& m, PolicyState& st, const std::vector<Observation>& obs,
                          const PolicyOptions& opt, std::vector<PolicyResult>& out);

}  // namespace tp
