/* thinkproprio: C API of the ThinkProprio / FLOWER policy runtime.
 *
 * A model (weights, read-only, memory-mapped, shareable between threads) is separate from a context (per-run
 * buffers and a thread pool; use one context per thread). Every function returns a tp_status; on failure the
 * context's (or, for loading, the thread's) last-error text says what was wrong, naming the file, tensor, key or
 * argument.
 *
 *   tp_model* model; tp_context* ctx;
 *   if (tp_model_load("model.gguf", tp_model_default_params(), &model) != TP_OK) puts(tp_last_error(NULL));
 *   tp_context_params cp = tp_context_default_params(); cp.n_threads = 2;
 *   tp_context_new(model, cp, &ctx);
 *   float actions[70]; tp_predict(ctx, &obs, actions, 70);
 *   tp_context_free(ctx); tp_model_free(model);
 */
#ifndef THINKPROPRIO_H
#define THINKPROPRIO_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

typedef enum {
    TP_OK = 0,
    TP_ERR_INVALID_ARGUMENT = 1, /* a null pointer, a wrong buffer length, a bad parameter */
    TP_ERR_MODEL = 2,            /* the model file is missing, corrupt or inconsistent */
    TP_ERR_INPUT = 3,            /* a bad observation: image size / channels, proprio length, NaN or Inf */
    TP_ERR_INTERNAL = 4          /* anything else (out of memory, ...) */
} tp_status;

const char* tp_status_string(tp_status status);

/* Log messages (level 0 = info, 1 = warning, 2 = error). NULL restores the default (stderr for warnings and errors). */
typedef void (*tp_log_callback)(int level, const char* message, void* user_data);
void tp_set_log_callback(tp_log_callback callback, void* user_data);

typedef struct tp_model tp_model;
typedef struct tp_context tp_context;

typedef struct {
    int validate_only; /* reserved, 0 */
} tp_model_params;
tp_model_params tp_model_default_params(void);

tp_status tp_model_load(const char* path, tp_model_params params, tp_model** out_model);
void tp_model_free(tp_model* model);

/* Shape of the action chunk (act_window x action_dim, 10 x 7 for FLOWER) and of the proprio vector (d_q). */
int tp_model_action_window(const tp_model* model);
int tp_model_action_dim(const tp_model* model);
int tp_model_proprio_dim(const tp_model* model); /* 0 for a plain FLOWER model */
int tp_model_image_size(const tp_model* model);

typedef struct {
    int n_threads;  /* >= 1; default 1 */
    int image_size; /* 0: the model's; else images are resized to this size */
    int n_steps;    /* 0: the model's num_sampling_steps (Euler) */
} tp_context_params;
tp_context_params tp_context_default_params(void);

tp_status tp_context_new(const tp_model* model, tp_context_params params, tp_context** out_context);
void tp_context_free(tp_context* context);

typedef struct {
    const uint8_t* rgb; /* height x width x channels, row-major; channels must be 3 (RGB) */
    int width, height, channels;
} tp_image;

typedef struct {
    tp_image static_view, gripper_view; /* square images; resized to the model's size when needed */
    const char* instruction;            /* UTF-8, may be "" */
    const double* proprio;              /* n_proprio values (tp_model_proprio_dim) */
    int n_proprio;
    const float* noise; /* act_window * action_dim initial z at t = 1, or NULL to draw it from seed */
    uint64_t seed;
} tp_observation;

/* actions receives act_window * action_dim floats (row-major, clamped to [-1, 1]); n_actions must equal that. */
tp_status tp_predict(tp_context* context, const tp_observation* observation, float* actions, size_t n_actions);
/* n observations; actions receives n * act_window * action_dim floats. Same results as n single calls. */
tp_status tp_predict_batch(tp_context* context, const tp_observation* observations, int n, float* actions,
                           size_t n_actions);

/* After a successful predict: the kept visual-token indices of the last observation (static view first).
 * Writes up to capacity indices and returns the total count in *n_kept. */
tp_status tp_last_kept_tokens(const tp_context* context, int* indices, int capacity, int* n_kept);

/* The last error of the context, or (context NULL) of the calling thread's last tp_model_load / tp_context_new. */
const char* tp_last_error(const tp_context* context);

#ifdef __cplusplus
}
#endif

#endif /* THINKPROPRIO_H */
