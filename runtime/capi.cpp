// The C boundary: checks every argument, turns tp::Error into status codes plus last-error text.
#include <cmath>
#include <cstdio>
#include <cstring>
#include <memory>
#include <mutex>
#include <new>
#include <string>

#include "base/error.h"
#include "runtime/capi_internal.h"
#include "runtime/model.h"
#include "runtime/policy.h"
#include "thinkproprio.h"

struct tp_model {
    std::unique_ptr<tp::Model> model;
};

struct tp_context {
    const tp_model* model = nullptr;
    tp_context_params params{};
    std::unique_ptr<tp::PolicyState> state;
    tp::SamplerSpec sampler;  // parsed once from params.sampler / params.n_steps
    bool has_result = false;
    tp::PolicyResult last;
    std::string error;
};

namespace {

thread_local std::string g_thread_error;
std::mutex g_log_mutex;
tp_log_callback g_log = nullptr;
void* g_log_user = nullptr;

void log_message(int level, const std::string& msg) {
    std::lock_guard<std::mutex> lock(g_log_mutex);
    if (g_log)
        g_log(level, msg.c_str(), g_log_user);
    else if (level >= 1)
        std::fprintf(stderr, "thinkproprio: %s\n", msg.c_str());
}

}  // namespace

// Shared with the other C API files (runtime/capi_internal.h).
tp_status tp_capi::set_error(std::string* slot, tp_status s, const std::string& msg) {
    if (slot) *slot = msg;
    g_thread_error = msg;
    log_message(2, msg);
    return s;
}
const tp::Model* tp_capi::model_of(const tp_model* m) { return m ? m->model.get() : nullptr; }
using tp_capi::set_error;

namespace {

// Converts one C observation, rejecting what the runtime would otherwise misread.
tp_status to_observation(const tp_context* ctx, const tp_observation* in, tp::Observation& out, std::string* err) {
    const tp::ModelConfig& c = ctx->model->model->config();
    const tp_image* views[2] = {&in->static_view, &in->gripper_view};
    const char* names[2] = {"static_view", "gripper_view"};
    for (int v = 0; v < 2; ++v) {
        if (!views[v]->rgb) return set_error(err, TP_ERR_INPUT, std::string(names[v]) + ": rgb is NULL");
        if (views[v]->channels != 3)
            return set_error(err, TP_ERR_INPUT, std::string(names[v]) + ": " + std::to_string(views[v]->channels) +
                                                     " channels; only 3-channel RGB is accepted (convert first)");
        if (views[v]->width <= 0 || views[v]->height <= 0)
            return set_error(err, TP_ERR_INPUT, std::string(names[v]) + ": width and height must be positive");
    }
    out.static_rgb = in->static_view.rgb;
    out.static_width = in->static_view.width;
    out.static_height = in->static_view.height;
    out.gripper_rgb = in->gripper_view.rgb;
    out.gripper_width = in->gripper_view.width;
    out.gripper_height = in->gripper_view.height;
    out.instruction = in->instruction ? in->instruction : "";
    if (in->n_proprio < 0 || (in->n_proprio > 0 && !in->proprio))
        return set_error(err, TP_ERR_INVALID_ARGUMENT, "proprio: NULL pointer or negative count");
    out.proprio.assign(in->proprio, in->proprio + in->n_proprio);
    out.noise = in->noise;
    out.seed = in->seed;
    (void)c;
    return TP_OK;
}

}  // namespace

extern "C" {

const char* tp_status_string(tp_status s) {
    switch (s) {
        case TP_OK: return "ok";
        case TP_ERR_INVALID_ARGUMENT: return "invalid argument";
        case TP_ERR_MODEL: return "model error";
        case TP_ERR_INPUT: return "invalid input";
        case TP_ERR_INTERNAL: return "internal error";
    }
    return "unknown status";
}

void tp_set_log_callback(tp_log_callback cb, void* user) {
    std::lock_guard<std::mutex> lock(g_log_mutex);
    g_log = cb;
    g_log_user = user;
}

tp_model_params tp_model_default_params(void) { return tp_model_params{0}; }

tp_status tp_model_load(const char* path, tp_model_params, tp_model** out) {
    if (!out) return set_error(nullptr, TP_ERR_INVALID_ARGUMENT, "tp_model_load: out_model is NULL");
    *out = nullptr;
    if (!path) return set_error(nullptr, TP_ERR_INVALID_ARGUMENT, "tp_model_load: path is NULL");
    try {
        auto m = std::make_unique<tp_model>();
        m->model = tp::Model::load(path);
        *out = m.release();
        return TP_OK;
    } catch (const tp::Error& e) {
        return set_error(nullptr, TP_ERR_MODEL, e.what());
    } catch (const std::exception& e) {
        return set_error(nullptr, TP_ERR_INTERNAL, e.what());
    }
}

void tp_model_free(tp_model* m) { delete m; }

int tp_model_action_window(const tp_model* m) { return m ? m->model->config().act_window : 0; }
int tp_model_action_dim(const tp_model* m) { return m ? m->model->config().action_dim : 0; }
int tp_model_proprio_dim(const tp_model* m) {
    return m ? (m->model->has_selector() ? m->model->config().d_q : 0) : 0;
}
int tp_model_image_size(const tp_model* m) { return m ? m->model->config().image_size : 0; }

tp_context_params tp_context_default_params(void) { return tp_context_params{1, 0, 0, nullptr}; }

tp_status tp_context_new(const tp_model* m, tp_context_params p, tp_context** out) {
    if (!out) return set_error(nullptr, TP_ERR_INVALID_ARGUMENT, "tp_context_new: out_context is NULL");
    *out = nullptr;
    if (!m) return set_error(nullptr, TP_ERR_INVALID_ARGUMENT, "tp_context_new: model is NULL");
    if (p.n_threads < 1 || p.n_threads > 256)
        return set_error(nullptr, TP_ERR_INVALID_ARGUMENT, "tp_context_new: n_threads must be 1..256, got " + std::to_string(p.n_threads));
    if (p.image_size < 0 || p.n_steps < 0)
        return set_error(nullptr, TP_ERR_INVALID_ARGUMENT, "tp_context_new: image_size and n_steps must be >= 0");
    tp::SamplerSpec sampler;
    if (p.sampler && p.n_steps > 0)
        return set_error(nullptr, TP_ERR_INVALID_ARGUMENT,
                         "tp_context_new: give sampler or n_steps, not both (n_steps N means sampler \"euler:N\")");
    try {
        if (p.sampler) sampler = tp::parse_sampler_spec(p.sampler);
        else if (p.n_steps > 0) sampler = tp::parse_sampler_spec("euler:" + std::to_string(p.n_steps));
    } catch (const tp::Error& e) {
        return set_error(nullptr, TP_ERR_INVALID_ARGUMENT, std::string("tp_context_new: ") + e.what());
    }
    try {
        auto c = std::make_unique<tp_context>();
        c->model = m;
        c->params = p;
        c->params.sampler = nullptr;  // the caller's string is not kept; c->sampler is the parsed copy
        c->sampler = sampler;
        c->state = std::make_unique<tp::PolicyState>(*m->model, p.n_threads);
        *out = c.release();
        return TP_OK;
    } catch (const std::exception& e) {
        return set_error(nullptr, TP_ERR_INTERNAL, e.what());
    }
}

void tp_context_free(tp_context* c) { delete c; }

tp_status tp_predict_batch(tp_context* ctx, const tp_observation* obs, int n, float* actions, size_t n_actions) {
    if (!ctx) return set_error(nullptr, TP_ERR_INVALID_ARGUMENT, "tp_predict: context is NULL");
    if (!obs || n <= 0) return set_error(&ctx->error, TP_ERR_INVALID_ARGUMENT, "tp_predict: no observations");
    if (!actions) return set_error(&ctx->error, TP_ERR_INVALID_ARGUMENT, "tp_predict: actions is NULL");
    const tp::Model& m = *ctx->model->model;
    const size_t per = static_cast<size_t>(m.config().act_window) * m.config().action_dim;
    if (n_actions != per * static_cast<size_t>(n))
        return set_error(&ctx->error, TP_ERR_INVALID_ARGUMENT,
                         "tp_predict: n_actions is " + std::to_string(n_actions) + ", expected " + std::to_string(per * n));
    tp::PolicyOptions opt;
    opt.image_size = ctx->params.image_size;
    opt.sampler = ctx->sampler;
    ctx->has_result = false;
    for (int i = 0; i < n; ++i) {
        tp::Observation o;
        tp_status s = to_observation(ctx, &obs[i], o, &ctx->error);
        if (s != TP_OK) return s;
        try {
            tp::policy_predict(m, *ctx->state, o, opt, ctx->last);
        } catch (const tp::Error& e) {
            return set_error(&ctx->error, TP_ERR_INPUT, (n > 1 ? "observation " + std::to_string(i) + ": " : std::string()) + e.what());
        } catch (const std::exception& e) {
            return set_error(&ctx->error, TP_ERR_INTERNAL, e.what());
        }
        std::memcpy(actions + per * i, ctx->last.actions.data(), sizeof(float) * per);
        ctx->has_result = true;
    }
    ctx->error.clear();
    return TP_OK;
}

tp_status tp_predict(tp_context* ctx, const tp_observation* obs, float* actions, size_t n_actions) {
    return tp_predict_batch(ctx, obs, 1, actions, n_actions);
}

tp_status tp_last_kept_tokens(const tp_context* ctx, int* idx, int capacity, int* n_kept) {
    if (!ctx || !n_kept || (capacity > 0 && !idx)) return TP_ERR_INVALID_ARGUMENT;
    const auto& k = ctx->last.kept;
    *n_kept = static_cast<int>(k.size());
    for (int i = 0; i < capacity && i < static_cast<int>(k.size()); ++i) idx[i] = k[i];
    return TP_OK;
}

tp_status tp_last_sampler_stats(const tp_context* ctx, tp_sampler_stats* out) {
    if (!ctx || !out) return set_error(nullptr, TP_ERR_INVALID_ARGUMENT, "tp_last_sampler_stats: NULL argument");
    if (!ctx->has_result)
        return set_error(nullptr, TP_ERR_INVALID_ARGUMENT, "tp_last_sampler_stats: no successful predict yet");
    const tp::SamplerStats& s = ctx->last.sampler_stats;
    out->sampler = ctx->last.sampler.c_str();
    out->nfe = s.nfe;
    out->steps = s.steps;
    out->failed_steps = s.failed_steps;
    out->jacobian_evals = s.jacobian_evals;
    out->wall_ms = s.wall_ms;
    return TP_OK;
}

const char* tp_last_error(const tp_context* ctx) { return ctx ? ctx->error.c_str() : g_thread_error.c_str(); }

}  // extern "C"
