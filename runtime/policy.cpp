// The whole control step, like llama2.c's forward(): read it top to bottom.
#include "runtime/policy.h"

#include <chrono>
#include <cmath>
#include <cstring>

#include "base/error.h"
#include "runtime/finite_check.h"
#include "runtime/image.h"
#include "runtime/image_tokens.h"
#include "runtime/prompt.h"
#include "runtime/proprio.h"

namespace tp {
namespace {

using Clock = std::chrono::steady_clock;
double ms_since(Clock::time_point t0) {
    return std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
}

void embed_rows(const TextWeights& text, const std::vector<int32_t>& ids, int D, std::vector<float>& out) {
    out.resize(ids.size() * static_cast<size_t>(D));
    for (size_t i = 0; i < ids.size(); ++i) text.token_row(ids[i], &out[i * D]);
}

// The cross-attention inputs of every block: a corrupt k_proj / v_proj shows here, before any velocity.
void check_action_context(const ActionContext& ctx) {
    const size_t A = ctx.n_tokens > 0 ? ctx.context.size() / ctx.n_tokens : 0;
    check_stage_finite("action head context", ctx.context.data(), ctx.context.size(), A, "token");
    for (size_t b = 0; b < ctx.keys.size(); ++b) {
        for (int kv = 0; kv < 2; ++kv) {
            const std::vector<float>& x = kv ? ctx.vals[b] : ctx.keys[b];
            if (first_non_finite(x.data(), x.size()) != x.size())
                throw_non_finite(std::string("action head cross-attention ") + (kv ? "values" : "keys") + " of block " +
                                     std::to_string(b),
                                 x.data(), x.size(), A, "token");
        }
    }
}

}  // namespace

Observation observation_from_images(const RgbImage& static_view, const RgbImage& gripper_view) {
    Observation obs;
    obs.static_rgb = static_view.rgb.data();
    obs.static_width = static_view.width;
    obs.static_height = static_view.height;
    obs.gripper_rgb = gripper_view.rgb.data();
    obs.gripper_width = gripper_view.width;
    obs.gripper_height = gripper_view.height;
    return obs;
}

PolicyState::PolicyState(const Model& m, int n_threads) : pool_(n_threads < 1 ? 1 : n_threads) { (void)m; }

void policy_encode(const Model& m, PolicyState& st, const Observation& obs, const PolicyOptions& opt,
                   PolicyResult& out) {
    const ModelConfig& c = m.config();
    ThreadPool* pool = &st.pool();
    const auto t_start = Clock::now();
    const int size = opt.image_size > 0 ? opt.image_size : c.image_size;
    const int D = c.text_d, n_act = c.act_window * c.action_dim;
    const bool keep = opt.keep_intermediates;
    auto check_abort = [&] {
        if (opt.should_abort && opt.should_abort()) throw Aborted();
    };

    // ---- 1. inputs: proprio ids, prompt ids, images
    if (!m.has_selector() && !obs.proprio.empty() && static_cast<int>(obs.proprio.size()) != c.d_q)
        fail("proprio: expected ", c.d_q, " values, got ", obs.proprio.size());
    std::vector<int>& bins = st.proprio_bins;
    if (m.has_selector()) proprio_token_ids(c, obs.proprio, out.proprio_ids, &bins);
    else out.proprio_ids.clear();
    // The prompt ids depend only on the instruction, which stays the same over a rollout: tokenize on change.
    if (!st.prompt_ids_valid || st.prompt_instruction != obs.instruction) {
        st.prompt_ids_valid = false;
        st.prompt_ids = m.tokenizer().encode(build_prompt(m, obs.instruction), c.max_text_length);
        st.prompt_instruction = obs.instruction;
        st.prompt_ids_valid = true;
    }
    out.token_ids = st.prompt_ids;
    if (obs.noise)  // before the (long) forward pass: a bad input fails at once
        for (int i = 0; i < n_act; ++i)
            if (!std::isfinite(obs.noise[i]) || std::fabs(obs.noise[i]) > kMaxNoiseAbs)
                fail("noise: value at index ", i, " is ", obs.noise[i], " (must be finite with |z| <= ", kMaxNoiseAbs,
                     ": the initial noise is a standard normal draw)");

    const int views = 2;
    const uint8_t* rgb[views] = {obs.static_rgb, obs.gripper_rgb};
    const size_t strides[views] = {obs.static_stride, obs.gripper_stride};
    const int widths[views] = {obs.static_width, obs.gripper_width};
    const int heights[views] = {obs.static_height, obs.gripper_height};
    const char* names[views] = {"static image", "gripper image"};

    // ---- 2. vision tower, both views in one pass -> visual tokens H_v = [static | gripper]
    auto t0 = Clock::now();
    const size_t view_pixels = static_cast<size_t>(3) * size * size;
    st.pixels.resize(views * view_pixels);
    for (int v = 0; v < views; ++v) {
        prepare_image(rgb[v], widths[v], heights[v], size, names[v], st.view_pixels, strides[v]);
        std::copy(st.view_pixels.begin(), st.view_pixels.end(), st.pixels.begin() + v * view_pixels);
    }
    out.timings.preprocess = ms_since(t0);
    t0 = Clock::now();
    int gh = 0, gw = 0;
    davit_forward(m, st.pixels.data(), views, size, size, st.davit, pool, st.grid_tokens, gh, gw);
    const size_t grid_floats = static_cast<size_t>(gh) * gw * c.vision_dim();
    if (keep) {
        out.pixel_static.assign(st.pixels.begin(), st.pixels.begin() + view_pixels);
        out.davit_static.assign(st.grid_tokens.begin(), st.grid_tokens.begin() + grid_floats);
        out.davit_gripper.assign(st.grid_tokens.begin() + grid_floats, st.grid_tokens.begin() + 2 * grid_floats);
        out.davit_grid = gh;
    }
    // Each stage's output is checked before the next stage reads it (after --dump's copy, to keep the bad values
    // for debugging): the first stage with a NaN / Inf is the one named.
    check_stage_finite("vision tower (DaViT) output", st.grid_tokens.data(), views * grid_floats, c.vision_dim(),
                       "grid token");
    const int tokens_per_view = 1 + gh * gw;
    st.visual.resize(static_cast<size_t>(views) * tokens_per_view * D);
    for (int v = 0; v < views; ++v)
        image_tokens(m, &st.grid_tokens[v * grid_floats], gh, gw, st.pooled,
                     &st.visual[static_cast<size_t>(v) * tokens_per_view * D], pool);
    check_abort();
    const int Nv = views * tokens_per_view;
    check_stage_finite("visual tokens (image projection)", st.visual.data(), st.visual.size(), D, "visual token");
    out.timings.vision = ms_since(t0);
    out.n_visual_tokens = Nv;

    // ---- 3. text and proprio embeddings, selector, encoder sequence (spec 9.6 / 9.7)
    t0 = Clock::now();
    embed_rows(m.text, out.token_ids, D, st.text_embd);
    const int L = static_cast<int>(out.token_ids.size());
    const int n_prop = static_cast<int>(out.proprio_ids.size());
    std::vector<float>& flow = st.flow_embd;
    flow.resize(D);
    if (m.text.flow_embd.present())
        std::memcpy(flow.data(), m.text.flow_embd.f32(), sizeof(float) * D);
    else
        m.text.token_row(m.flow_token_id(), flow.data());
    check_stage_finite("prompt token embeddings", st.text_embd.data(), st.text_embd.size(), D, "prompt token");
    check_stage_finite("<Flow> token embedding", flow.data(), flow.size(), D, "row");

    st.sequence.clear();
    auto append = [&](const float* rows, int n) { st.sequence.insert(st.sequence.end(), rows, rows + static_cast<size_t>(n) * D); };
    if (m.has_selector()) {
        embed_rows(m.text, out.proprio_ids, D, st.prop_embd);
        st.prop_guide.resize(static_cast<size_t>(n_prop) * D);
        if (m.selector.prop_guide_table.present()) {
            for (int k = 0; k < n_prop; ++k)
                std::memcpy(&st.prop_guide[static_cast<size_t>(k) * D],
                            m.selector.prop_guide_table.f32() + static_cast<size_t>(bins[k]) * D, sizeof(float) * D);
        } else {
            const float* w = m.selector.prop_guide_norm.present() ? m.selector.prop_guide_norm.f32() : nullptr;
            selector_guide_rows(st.prop_embd.data(), n_prop, D, w, 1e-6, st.prop_guide.data());
        }
        check_stage_finite("proprio token embeddings", st.prop_embd.data(), st.prop_embd.size(), D, "proprio token");
        check_stage_finite("selector proprio guide rows", st.prop_guide.data(), st.prop_guide.size(), D, "row");
        selector_select(m, st.visual.data(), Nv, st.text_embd.data(), L, st.prop_guide.data(), n_prop, st.selection, pool);
        check_stage_finite("selector context token", st.selection.ctx.data(), st.selection.ctx.size(), D, "row");
        out.kept_lang = st.selection.kept_lang;
        out.kept_prop = st.selection.kept_prop;
        out.kept = st.selection.kept;
        out.lang_only = st.selection.lang_only;
        out.prop_only = st.selection.prop_only;
        out.both = st.selection.both;
        out.selector_fallback_rows = st.selection.fallback_rows;
        out.timings.selector = ms_since(t0);
        for (int j : out.kept) append(&st.visual[static_cast<size_t>(j) * D], 1);
        append(st.selection.ctx.data(), 1);
        append(flow.data(), 1);
        append(st.prop_embd.data(), n_prop);
        append(st.text_embd.data(), L);
    } else {
        out.kept_lang.clear();
        out.kept_prop.clear();
        out.kept.clear();
        for (int j = 0; j < Nv; ++j) out.kept.push_back(j);
        out.lang_only = out.prop_only = out.both = 0;
        out.selector_fallback_rows = 0;
        out.timings.selector = 0;
        append(st.visual.data(), Nv);
        append(flow.data(), 1);
        append(st.text_embd.data(), L);
    }
    const int N = static_cast<int>(st.sequence.size() / D);
    out.n_encoder_tokens = N;
    if (keep) {
        out.visual_tokens = st.visual;
        out.encoder_input = st.sequence;
        out.selector_lang_argmax = m.has_selector() ? st.selection.lang_argmax : std::vector<int>();
        out.selector_prop_argmax = m.has_selector() ? st.selection.prop_argmax : std::vector<int>();
        out.context_token = m.has_selector() ? st.selection.ctx : std::vector<float>();
    }

    // ---- 4. BART encoder
    check_abort();
    t0 = Clock::now();
    encoder_forward(m, st.sequence.data(), N, st.encoder, pool);
    out.timings.encoder = ms_since(t0);
    if (keep) out.encoder_output = st.sequence;
    check_stage_finite("encoder output", st.sequence.data(), st.sequence.size(), D, "token");

    // ---- 5. action head: the cross-attention keys / values once per chunk, whatever the sampler
    check_abort();
    t0 = Clock::now();
    action_context(m, st.sequence.data(), N, st.action_ctx, pool);
    if (keep) out.context = st.action_ctx.context;
    check_action_context(st.action_ctx);
    st.noise.resize(n_act);
    if (obs.noise)
        std::memcpy(st.noise.data(), obs.noise, sizeof(float) * n_act);
    else
        gaussian_noise(obs.seed, st.noise.data(), n_act);
    if (keep) out.noise = st.noise;
    out.timings.action = ms_since(t0);
    out.timings.sampler = 0;
    out.timings.total = ms_since(t_start);
}

void policy_sample(const Model& m, PolicyState& st, const SamplerSpec& spec, bool keep_intermediates,
                   PolicyResult& out, const std::function<bool()>& should_abort) {
    const ModelConfig& c = m.config();
    ThreadPool* pool = &st.pool();
    const int n_act = c.act_window * c.action_dim;
    if (static_cast<int>(st.noise.size()) != n_act) fail("policy_sample: no encoded observation (call policy_encode)");
    const auto t0 = Clock::now();
    const SamplerSpec resolved = resolve_sampler_spec(spec, c.num_sampling_steps);
    st.z = st.noise;
    // ---- 6. the sampler: the velocity v(z, t) is one flow-transformer pass over the act_window tokens; the
    // sampler rejects a non-finite velocity (runtime/samplers/counted_velocity.h, a NonFiniteError naming it)
    auto velocity = [&m, &st, pool, &should_abort](const float* z, double t, float* v) {
        // asked before each velocity evaluation; Aborted passes through the SUNDIALS callbacks (rethrown)
        if (should_abort && should_abort()) throw Aborted();
        time_conditioning(m, t, st.time_cond, pool);
        flow_velocity(m, st.action_ctx, st.time_cond, z, v, st.action, pool);
    };
    if (!keep_intermediates) out.velocities.clear();
    sample_flow(resolved, velocity, st.z.data(), n_act, st.sampler, out.sampler_stats,
                keep_intermediates ? &out.velocities : nullptr);
    out.sampler = sampler_spec_string(resolved);
    check_stage_finite("actions (sampler output before the clamp)", st.z.data(), n_act, c.action_dim, "action step");
    out.actions_preclamp = st.z;
    out.actions.resize(n_act);
    for (int i = 0; i < n_act; ++i) out.actions[i] = st.z[i] < -1.0f ? -1.0f : (st.z[i] > 1.0f ? 1.0f : st.z[i]);
    const double ms = ms_since(t0);
    out.timings.sampler = out.sampler_stats.wall_ms;
    out.timings.action += ms;
    out.timings.total += ms;
}

void policy_predict(const Model& m, PolicyState& st, const Observation& obs, const PolicyOptions& opt,
                    PolicyResult& out) {
    policy_encode(m, st, obs, opt, out);
    policy_sample(m, st, opt.sampler, opt.keep_intermediates, out, opt.should_abort);
}

void policy_predict_batch(const Model& m, PolicyState& st, const std::vector<Observation>& obs,
                          const PolicyOptions& opt, std::vector<PolicyResult>& out) {
    out.resize(obs.size());
    for (size_t i = 0; i < obs.size(); ++i) {
        try {
            policy_predict(m, st, obs[i], opt, out[i]);
        } catch (const NonFiniteError& e) {  // keep the type: callers tell a non-finite stage from bad input
            throw NonFiniteError("observation " + std::to_string(i) + ": " + e.what());
        } catch (const Aborted&) {
            throw;
        } catch (const Error& e) {
            fail("observation ", i, ": ", e.what());
        }
    }
}

}  // namespace tp
