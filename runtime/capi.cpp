// The C boundary: checks every argument, turns tp::Error into status codes plus last-error text.
#include <cmath>
#include <cstdio>
#include <cstring>
#include <memory>
#include <mutex>
#include <new>
#include <string>
#include <thread>

#include <nlohmann/json.hpp>

#include "base/error.h"
#include "kernels/kernels.h"
#include "runtime/capi_internal.h"
#include "runtime/davit.h"
#include "runtime/finite_check.h"
#include "runtime/model.h"
#include "runtime/policy.h"
#include "thinkproprio.h"

#ifndef TP_VERSION
#error "TP_VERSION (the project version) must be defined by the build"
#endif

struct tp_model {
    std::unique_ptr<tp::Model> model;
};

struct tp_context {
    const tp_model* model = nullptr;
    tp_context_params params{};
    std::unique_ptr<tp::PolicyState> state;
    tp::SamplerSpec sampler;  // parsed once from params.sampler / params.n_steps
    std::vector<tp::PolicyResult> results;  // of the last successful predict (one per observation)
    int n_results = 0;
    mutable std::string error;  // the const queries (tp_last_result, ...) report their errors too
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
tp_status to_observation(const tp_observation* in, const std::string& where, tp::Observation& out, std::string* err) {
    const tp_image* views[2] = {&in->static_view, &in->gripper_view};
    const char* names[2] = {"static_view", "gripper_view"};
    for (int v = 0; v < 2; ++v) {
        if (!views[v]->rgb) return set_error(err, TP_ERR_INPUT, where + names[v] + ": rgb is NULL");
        if (views[v]->channels != 3)
            return set_error(err, TP_ERR_INPUT, where + names[v] + ": " + std::to_string(views[v]->channels) +
                                                     " channels; only 3-channel RGB is accepted (convert first)");
        if (views[v]->width <= 0 || views[v]->height <= 0)
            return set_error(err, TP_ERR_INPUT, where + names[v] + ": width and height must be positive");
        const size_t packed = static_cast<size_t>(views[v]->width) * 3;
        if (views[v]->stride != 0 && views[v]->stride < packed)
            return set_error(err, TP_ERR_INPUT, where + names[v] + ": stride " + std::to_string(views[v]->stride) +
                                                     " bytes is less than width x channels = " + std::to_string(packed));
    }
    out.static_rgb = in->static_view.rgb;
    out.static_width = in->static_view.width;
    out.static_height = in->static_view.height;
    out.static_stride = in->static_view.stride;
    out.gripper_rgb = in->gripper_view.rgb;
    out.gripper_width = in->gripper_view.width;
    out.gripper_height = in->gripper_view.height;
    out.gripper_stride = in->gripper_view.stride;
    out.instruction = in->instruction ? in->instruction : "";
    if (in->n_proprio < 0 || (in->n_proprio > 0 && !in->proprio))
        return set_error(err, TP_ERR_INVALID_ARGUMENT, where + "proprio: NULL pointer or negative count");
    out.proprio.assign(in->proprio, in->proprio + in->n_proprio);
    out.noise = in->noise;
    out.seed = in->seed;
    return TP_OK;
}

tp_status model_status(tp::ErrorKind kind) {
    switch (kind) {
        case tp::ErrorKind::NotFound: return TP_ERR_FILE_NOT_FOUND;
        case tp::ErrorKind::WrongFormat: return TP_ERR_NOT_A_MODEL;
        case tp::ErrorKind::Unsupported: return TP_ERR_UNSUPPORTED;
        case tp::ErrorKind::Corrupt: return TP_ERR_CORRUPT;
        case tp::ErrorKind::Generic: break;
    }
    return TP_ERR_MODEL;
}

// A metadata value as text (tp_model_meta_string's contract).
std::string meta_json(const tp::GGUFValue& v);
std::string meta_text(const tp::GGUFValue& v) {
    using T = tp::GGUFType;
    char buf[64];
    switch (v.type) {
        case T::UINT8: case T::UINT16: case T::UINT32: case T::UINT64: return std::to_string(v.u);
        case T::INT8: case T::INT16: case T::INT32: case T::INT64: return std::to_string(v.i);
        case T::FLOAT32: std::snprintf(buf, sizeof buf, "%.9g", v.f); return buf;
        case T::FLOAT64: std::snprintf(buf, sizeof buf, "%.17g", v.f); return buf;
        case T::BOOL: return v.u ? "true" : "false";
        case T::STRING: return v.s;
        case T::ARRAY: return meta_json(v);
    }
    return std::string();
}
std::string meta_json(const tp::GGUFValue& v) {
    using T = tp::GGUFType;
    if (v.type == T::STRING) return nlohmann::json(v.s).dump(-1, ' ', false, nlohmann::json::error_handler_t::replace);
    if (v.type != T::ARRAY) return meta_text(v);
    std::string out = "[";
    for (size_t k = 0; k < v.array.size(); ++k) out += (k ? "," : "") + meta_json(v.array[k]);
    return out + "]";
}

int snprintf_string(const std::string& s, char* buf, size_t size) {
    if (buf && size > 0) {
        const size_t n = s.size() < size - 1 ? s.size() : size - 1;
        std::memcpy(buf, s.data(), n);
        buf[n] = '\0';
    }
    return static_cast<int>(s.size());
}

// The results of observation `observation` of the last successful predict, or null with the context's error text
// naming the call and why (a NULL context: the thread's text).
const tp::PolicyResult* result_of(const tp_context* ctx, int observation, const char* fn) {
    if (!ctx) {
        set_error(nullptr, TP_ERR_INVALID_ARGUMENT, std::string(fn) + ": context is NULL");
        return nullptr;
    }
    if (ctx->n_results == 0) {
        set_error(&ctx->error, TP_ERR_INVALID_ARGUMENT,
                  std::string(fn) + ": no successful predict on this context yet (or the last one failed)");
        return nullptr;
    }
    if (observation < 0 || observation >= ctx->n_results) {
        set_error(&ctx->error, TP_ERR_INVALID_ARGUMENT,
                  std::string(fn) + ": observation " + std::to_string(observation) + " is out of range (the last " +
                      "predict had " + std::to_string(ctx->n_results) + ")");
        return nullptr;
    }
    return &ctx->results[observation];
}

// tp_last_indices and tp_last_kept_tokens; fn names the call in the error text.
tp_status indices_of(const tp_context* ctx, int observation, tp_index_list which, int* idx, int capacity, int* n,
                     const char* fn) {
    const tp::PolicyResult* r = result_of(ctx, observation, fn);
    if (!r) return TP_ERR_INVALID_ARGUMENT;
    if (!n) return set_error(&ctx->error, TP_ERR_INVALID_ARGUMENT, std::string(fn) + ": n is NULL");
    if (capacity < 0)
        return set_error(&ctx->error, TP_ERR_INVALID_ARGUMENT,
                         std::string(fn) + ": capacity is " + std::to_string(capacity) + " (must be >= 0)");
    if (capacity > 0 && !idx)
        return set_error(&ctx->error, TP_ERR_INVALID_ARGUMENT,
                         std::string(fn) + ": indices is NULL but capacity is " + std::to_string(capacity));
    const std::vector<int>* ints = nullptr;
    const std::vector<int32_t>* ids = nullptr;
    switch (which) {
        case TP_INDICES_KEPT: ints = &r->kept; break;
        case TP_INDICES_KEPT_INSTRUCTION: ints = &r->kept_lang; break;
        case TP_INDICES_KEPT_PROPRIO: ints = &r->kept_prop; break;
        case TP_INDICES_PROMPT_TOKENS: ids = &r->token_ids; break;
        case TP_INDICES_PROPRIO_TOKENS: ids = &r->proprio_ids; break;
        default:
            return set_error(&ctx->error, TP_ERR_INVALID_ARGUMENT,
                             std::string(fn) + ": which is " + std::to_string(static_cast<int>(which)) +
                                 ", not a tp_index_list value");
    }
    const int total = static_cast<int>(ints ? ints->size() : ids->size());
    *n = total;
    for (int i = 0; i < capacity && i < total; ++i) idx[i] = ints ? (*ints)[i] : static_cast<int>((*ids)[i]);
    return TP_OK;
}

}  // namespace

extern "C" {

const char* tp_version(void) { return TP_VERSION; }

const char* tp_system_info(void) {
    thread_local std::string info;
    info = std::string("isa=") + tp::isa_name(tp::active_isa()) + " cpu=" + tp::cpu_features().describe() +
           " hardware_threads=" + std::to_string(std::thread::hardware_concurrency());
    return info.c_str();
}

const char* tp_status_string(tp_status s) {
    switch (s) {
        case TP_OK: return "ok";
        case TP_ERR_INVALID_ARGUMENT: return "invalid argument";
        case TP_ERR_MODEL: return "model error";
        case TP_ERR_INPUT: return "invalid input";
        case TP_ERR_INTERNAL: return "internal error";
        case TP_ERR_ABORTED: return "aborted";
        case TP_ERR_FILE_NOT_FOUND: return "file not found";
        case TP_ERR_NOT_A_MODEL: return "not a thinkproprio model";
        case TP_ERR_UNSUPPORTED: return "unsupported version or type";
        case TP_ERR_CORRUPT: return "corrupt file";
        case TP_ERR_NONFINITE: return "non-finite value (NaN or Inf) in a stage";
    }
    return "unknown status";
}

void tp_set_log_callback(tp_log_callback cb, void* user) {
    std::lock_guard<std::mutex> lock(g_log_mutex);
    g_log = cb;
    g_log_user = user;
}

tp_model_params tp_model_default_params(void) { return tp_model_params{0, 0}; }

tp_status tp_model_load(const char* path, tp_model_params params, tp_model** out) {
    if (!out) return set_error(nullptr, TP_ERR_INVALID_ARGUMENT, "tp_model_load: out_model is NULL");
    *out = nullptr;
    if (!path) return set_error(nullptr, TP_ERR_INVALID_ARGUMENT, "tp_model_load: path is NULL");
    try {
        auto m = std::make_unique<tp_model>();
        tp::ModelLoadOptions opt;
        opt.verify_checksums = params.verify_checksums != 0;
        m->model = tp::Model::load(path, opt);
        *out = m.release();
        return TP_OK;
    } catch (const tp::Error& e) {
        return set_error(nullptr, model_status(e.kind), e.what());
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
int tp_model_vocab_size(const tp_model* m) { return m ? static_cast<int>(m->model->tokenizer().vocab_size()) : 0; }
int tp_model_max_kept_tokens(const tp_model* m) {
    if (!m) return 0;
    const int grid = tp::davit_grid_size(m->model->config(), m->model->config().image_size);
    return 2 * (1 + grid * grid);
}

int tp_model_meta_count(const tp_model* m) { return m ? static_cast<int>(m->model->gguf().metadata().size()) : 0; }
int tp_model_meta_key(const tp_model* m, int index, char* buf, size_t size) {
    if (!m || index < 0 || index >= tp_model_meta_count(m)) return -1;
    return snprintf_string(m->model->gguf().metadata()[index].first, buf, size);
}
int tp_model_meta_string(const tp_model* m, const char* key, char* buf, size_t size) {
    if (!m || !key) return -1;
    const tp::GGUFValue* v = m->model->gguf().find(key);
    return v ? snprintf_string(meta_text(*v), buf, size) : -1;
}

tp_context_params tp_context_default_params(void) { return tp_context_params{1, 0, 0, nullptr, nullptr, nullptr}; }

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
    if (ctx->params.abort_callback) {
        const tp_abort_callback cb = ctx->params.abort_callback;
        void* data = ctx->params.abort_callback_data;
        opt.should_abort = [cb, data] { return cb(data) != 0; };
    }
    ctx->n_results = 0;  // a failed call leaves no results to query
    if (ctx->results.size() < static_cast<size_t>(n)) ctx->results.resize(n);
    for (int i = 0; i < n; ++i) {
        const std::string where = n > 1 ? "observation " + std::to_string(i) + ": " : std::string();
        tp::Observation o;
        tp_status s = to_observation(&obs[i], where, o, &ctx->error);
        if (s != TP_OK) return s;
        try {
            tp::policy_predict(m, *ctx->state, o, opt, ctx->results[i]);
        } catch (const tp::Aborted& e) {
            return set_error(&ctx->error, TP_ERR_ABORTED, where + e.what());
        } catch (const tp::NonFiniteError& e) {
            return set_error(&ctx->error, TP_ERR_NONFINITE, where + e.what());
        } catch (const tp::Error& e) {
            return set_error(&ctx->error, TP_ERR_INPUT, where + e.what());
        } catch (const std::exception& e) {
            return set_error(&ctx->error, TP_ERR_INTERNAL, where + e.what());
        }
        std::memcpy(actions + per * i, ctx->results[i].actions.data(), sizeof(float) * per);
    }
    ctx->n_results = n;
    ctx->error.clear();
    return TP_OK;
}

tp_status tp_predict(tp_context* ctx, const tp_observation* obs, float* actions, size_t n_actions) {
    return tp_predict_batch(ctx, obs, 1, actions, n_actions);
}

tp_status tp_last_kept_tokens(const tp_context* ctx, int* idx, int capacity, int* n_kept) {
    return indices_of(ctx, ctx ? ctx->n_results - 1 : 0, TP_INDICES_KEPT, idx, capacity, n_kept,
                      "tp_last_kept_tokens");
}

tp_status tp_last_result(const tp_context* ctx, int observation, tp_result* out) {
    const tp::PolicyResult* r = result_of(ctx, observation, "tp_last_result");
    if (!r) return TP_ERR_INVALID_ARGUMENT;
    if (!out) return set_error(&ctx->error, TP_ERR_INVALID_ARGUMENT, "tp_last_result: result is NULL");
    out->n_visual_tokens = r->n_visual_tokens;
    out->n_encoder_tokens = r->n_encoder_tokens;
    out->n_kept = static_cast<int>(r->kept.size());
    out->n_kept_instruction_only = r->lang_only;
    out->n_kept_proprio_only = r->prop_only;
    out->n_kept_both = r->both;
    out->selector_fallback_rows = r->selector_fallback_rows;
    out->nfe = static_cast<int>(r->sampler_stats.nfe);
    out->ms_preprocess = r->timings.preprocess;
    out->ms_vision = r->timings.vision;
    out->ms_selector = r->timings.selector;
    out->ms_encoder = r->timings.encoder;
    out->ms_action = r->timings.action;
    out->ms_total = r->timings.total;
    out->ms_sampler = r->timings.sampler;
    return TP_OK;
}

tp_status tp_last_indices(const tp_context* ctx, int observation, tp_index_list which, int* idx, int capacity,
                          int* n) {
    return indices_of(ctx, observation, which, idx, capacity, n, "tp_last_indices");
}

tp_status tp_last_actions_preclamp(const tp_context* ctx, int observation, float* actions, size_t n_actions) {
    const tp::PolicyResult* r = result_of(ctx, observation, "tp_last_actions_preclamp");
    if (!r) return TP_ERR_INVALID_ARGUMENT;
    if (!actions) return set_error(&ctx->error, TP_ERR_INVALID_ARGUMENT, "tp_last_actions_preclamp: actions is NULL");
    if (n_actions != r->actions_preclamp.size())
        return set_error(&ctx->error, TP_ERR_INVALID_ARGUMENT,
                         "tp_last_actions_preclamp: n_actions is " + std::to_string(n_actions) + ", expected " +
                             std::to_string(r->actions_preclamp.size()));
    std::memcpy(actions, r->actions_preclamp.data(), sizeof(float) * n_actions);
    return TP_OK;
}

tp_status tp_last_sampler_stats(const tp_context* ctx, tp_sampler_stats* out) {
    if (!ctx) return set_error(nullptr, TP_ERR_INVALID_ARGUMENT, "tp_last_sampler_stats: context is NULL");
    if (!out) return set_error(&ctx->error, TP_ERR_INVALID_ARGUMENT, "tp_last_sampler_stats: stats is NULL");
    const tp::PolicyResult* r = result_of(ctx, ctx->n_results - 1, "tp_last_sampler_stats");
    if (!r) return TP_ERR_INVALID_ARGUMENT;
    const tp::SamplerStats& s = r->sampler_stats;
    out->sampler = r->sampler.c_str();
    out->nfe = s.nfe;
    out->steps = s.steps;
    out->failed_steps = s.failed_steps;
    out->jacobian_evals = s.jacobian_evals;
    out->wall_ms = s.wall_ms;
    return TP_OK;
}

const char* tp_last_error(const tp_context* ctx) { return ctx ? ctx->error.c_str() : g_thread_error.c_str(); }

}  // extern "C"
