/* thinkproprio: C API of the ThinkProprio / FLOWER policy runtime.
 *
 * A model (weights, read-only, memory-mapped, shareable between threads) is separate from a context (per-run
 * buffers and a thread pool; use one context per thread). Every function that can fail returns a tp_status; on
 * failure the last-error text (tp_last_error) says what was wrong, naming the file, tensor, key or argument.
 *
 * Threads: a model and a scene may each be used by any number of threads at once; a context by one thread at
 * a time (calls on different contexts may run concurrently, also on one model). The thread's last error (context
 * NULL) is per thread. The log callback is global: it may be called from any thread that calls into the library,
 * one call at a time. tests/capi_test.cpp checks this contract (two contexts on one model from two threads give the
 * one-at-a-time results bitwise; errors stay in their own thread).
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

/* Everything declared here is exported from libthinkproprio.so; the library's other symbols are hidden. */
#if defined(__GNUC__)
#pragma GCC visibility push(default)
#endif

typedef enum {
    TP_OK = 0,
    TP_ERR_INVALID_ARGUMENT = 1, /* a null pointer, a wrong buffer length, a bad parameter */
    TP_ERR_MODEL = 2,            /* a thinkproprio GGUF whose contents are inconsistent: a missing tensor or key, a
                                    wrong shape, a bad configuration value */
    TP_ERR_INPUT = 3,            /* a bad observation (image size / channels / stride, proprio length, NaN or Inf),
                                    scene file or action chunk */
    TP_ERR_INTERNAL = 4,         /* anything else (out of memory, ...) */
    TP_ERR_ABORTED = 5,          /* the context's abort callback returned nonzero; the context stays usable */
    TP_ERR_FILE_NOT_FOUND = 6,   /* the model file does not exist or cannot be opened (the message has the OS's
                                    reason) */
    TP_ERR_NOT_A_MODEL = 7,      /* not a GGUF file, or a GGUF file of another architecture */
    TP_ERR_UNSUPPORTED = 8,      /* a GGUF version or tensor type this build does not read */
    TP_ERR_CORRUPT = 9,          /* a GGUF file with a broken structure: truncated, offsets or sizes out of range,
                                    or (verify on load) a tensor whose bytes do not match its stored checksum */
    TP_ERR_NONFINITE = 10        /* a stage produced NaN or Inf (corrupt weights, extreme inputs): no actions are
                                    returned; tp_last_error names the first stage that produced one */
} tp_status;

const char* tp_status_string(tp_status status);

/* The library's version, "MAJOR.MINOR.PATCH" (the CMake package's version). */
const char* tp_version(void);
/* One line: the kernel ISA in use, the CPU's flags and the hardware thread count, e.g.
 * "isa=avx512 cpu=sse4.2 avx avx2 fma f16c avx512f ... hardware_threads=2". Valid until the thread's next call. */
const char* tp_system_info(void);

/* Log messages. Every message today is an error (level 2): one per failing call, the text tp_last_error() then
 * returns; levels 0 (info) and 1 (warning) are reserved and not emitted yet, so a callback should accept any level.
 * NULL restores the default (each message printed to stderr). */
typedef void (*tp_log_callback)(int level, const char* message, void* user_data);
void tp_set_log_callback(tp_log_callback callback, void* user_data);

typedef struct tp_model tp_model;
typedef struct tp_context tp_context;

typedef struct {
    int validate_only;    /* reserved, 0 */
    int verify_checksums; /* nonzero: check every tensor's CRC-32C (stored by thinkproprio convert) before use; a
                             changed byte gives TP_ERR_CORRUPT naming the tensor, a file without checksums
                             TP_ERR_MODEL. Reads the whole file once. Default 0. */
} tp_model_params;
tp_model_params tp_model_default_params(void);

tp_status tp_model_load(const char* path, tp_model_params params, tp_model** out_model);
void tp_model_free(tp_model* model);

/* Shape of the action chunk (act_window x action_dim, 10 x 7 for FLOWER) and of the proprio vector (d_q). */
int tp_model_action_window(const tp_model* model);
int tp_model_action_dim(const tp_model* model);
int tp_model_proprio_dim(const tp_model* model); /* 0 for a plain FLOWER model */
int tp_model_image_size(const tp_model* model);
int tp_model_vocab_size(const tp_model* model);      /* the tokenizer's vocabulary */
/* The most kept visual-token indices a predict can report: the visual tokens of both views at the model's image
 * size (a context with another image_size: 2 * (1 + grid^2) for its grid). */
int tp_model_max_kept_tokens(const tp_model* model);

/* Metadata (the GGUF's key / value pairs), in the snprintf convention: writes at most size bytes including the
 * terminating NUL (nothing when size is 0, buf may then be NULL) and returns the full length without the NUL, or -1
 * when the key (index) does not exist. Values as text: strings as they are, integers and floats in decimal (floats
 * with enough digits to read back exactly), bools as true / false, arrays as JSON. */
int tp_model_meta_count(const tp_model* model);
int tp_model_meta_key(const tp_model* model, int index, char* buf, size_t size);
int tp_model_meta_string(const tp_model* model, const char* key, char* buf, size_t size);

/* Asked between the stages of a predict and before every velocity evaluation of the sampler; nonzero stops the
 * predict with TP_ERR_ABORTED. Called on the thread that called tp_predict. */
typedef int (*tp_abort_callback)(void* user_data);

typedef struct {
    int n_threads;  /* >= 1; default 1 */
    int image_size; /* 0: the model's; else images are resized to this size */
    int n_steps;    /* 0: the model's num_sampling_steps; N > 0: the same as sampler "euler:N" */
    tp_abort_callback abort_callback; /* NULL: never abort */
    void* abort_callback_data;
    /* The flow sampler, a spec string copied by tp_context_new; NULL: the model's default (euler with its
     * num_sampling_steps, FLOWER's 4). Fixed step: "euler:N", "heun:N", "midpoint:N", "rk4:N"; SUNDIALS:
     * "cvode-adams:RTOL[:ATOL]", "cvode-bdf:RTOL[:ATOL]", "arkode-erk:RTOL[:ATOL]", "arkode-fixed:TABLE:N".
     * A spec that does not parse, or a spec together with n_steps > 0, gives TP_ERR_INVALID_ARGUMENT. */
    const char* sampler;
} tp_context_params;
tp_context_params tp_context_default_params(void);

tp_status tp_context_new(const tp_model* model, tp_context_params params, tp_context** out_context);
void tp_context_free(tp_context* context);

typedef struct {
    const uint8_t* rgb; /* height rows of width x channels bytes; channels must be 3 (RGB) */
    int width, height, channels;
    size_t stride; /* bytes from one row to the next; 0: tightly packed (width * channels). Smaller than width *
                      channels: TP_ERR_INPUT. Lets a sub-image or a padded camera buffer be passed as it is. */
} tp_image;

typedef struct {
    tp_image static_view, gripper_view; /* square images; resized to the model's size when needed */
    const char* instruction;            /* UTF-8, may be "" */
    const double* proprio;              /* n_proprio values (tp_model_proprio_dim) */
    int n_proprio;
    const float* noise; /* act_window * action_dim initial z at t = 1, or NULL to draw it from seed */
    uint64_t seed;
} tp_observation;

/* actions receives act_window * action_dim floats (row-major, clamped to [-1, 1]); n_actions must equal that.
 * Every value written is finite. On any status but TP_OK, actions is left as it was. */
tp_status tp_predict(tp_context* context, const tp_observation* observation, float* actions, size_t n_actions);
/* n observations; actions receives n * act_window * action_dim floats. Same results as n single calls. When
 * observation I fails (n > 1), the error text starts with "observation I: " and the actions of observations I,
 * I + 1, ... are left as they were. */
tp_status tp_predict_batch(tp_context* context, const tp_observation* observations, int n, float* actions,
                           size_t n_actions);

/* After a successful predict: the kept visual-token indices of the last observation (static view first).
 * Writes up to capacity indices and returns the total count in *n_kept. TP_ERR_INVALID_ARGUMENT (with error text)
 * for NULL pointers, a negative capacity, or when the context's last predict failed or none ran yet. */
tp_status tp_last_kept_tokens(const tp_context* context, int* indices, int capacity, int* n_kept);

/* Result queries after a successful predict or predict_batch. observation: 0 .. n-1, the index in that call (0 for
 * tp_predict); another index, or no results (no predict yet, or the last one failed): TP_ERR_INVALID_ARGUMENT. */
typedef struct {
    int n_visual_tokens;         /* both views */
    int n_encoder_tokens;        /* the encoder's sequence length */
    int n_kept;                  /* kept visual tokens (the union of the two branches) */
    int n_kept_instruction_only, n_kept_proprio_only, n_kept_both;
    int selector_fallback_rows;  /* selector votes recomputed in double (not certified in f32) */
    int nfe;                     /* velocity evaluations of the sampler (one flow-transformer pass each) */
    double ms_preprocess, ms_vision, ms_selector, ms_encoder, ms_action, ms_total; /* stage wall times */
    double ms_sampler;           /* the sampler's integration alone (part of ms_action) */
} tp_result;
tp_status tp_last_result(const tp_context* context, int observation, tp_result* result);

typedef enum {
    TP_INDICES_KEPT = 0,             /* kept visual tokens, the union (as tp_last_kept_tokens) */
    TP_INDICES_KEPT_INSTRUCTION = 1, /* ... chosen by the instruction branch (empty for a FLOWER-mode model) */
    TP_INDICES_KEPT_PROPRIO = 2,     /* ... chosen by the proprio branch (empty for a FLOWER-mode model) */
    TP_INDICES_PROMPT_TOKENS = 3,    /* the prompt's token ids */
    TP_INDICES_PROPRIO_TOKENS = 4    /* the proprio token ids (empty for a FLOWER-mode model) */
} tp_index_list;
/* Writes up to capacity values (indices may be NULL when capacity is 0) and the total count in *n. */
tp_status tp_last_indices(const tp_context* context, int observation, tp_index_list which, int* indices,
                          int capacity, int* n);
/* The chunk before the clamp to [-1, 1]; n_actions must be act_window * action_dim. */
tp_status tp_last_actions_preclamp(const tp_context* context, int observation, float* actions, size_t n_actions);

/* After a successful predict or predict_batch: what the sampler did for the call's last observation. */
typedef struct {
    const char* sampler;    /* the spec that ran, canonical ("euler:4"); valid until the next predict or free */
    int64_t nfe;            /* velocity evaluations (one flow-transformer pass each) */
    int64_t steps;          /* accepted steps */
    int64_t failed_steps;   /* SUNDIALS: rejected steps (error test or nonlinear convergence); fixed step: 0 */
    int64_t jacobian_evals; /* cvode-bdf only: Jacobian evaluations (included in nfe) */
    double wall_ms;         /* the sampler's wall time, velocity evaluations included */
} tp_sampler_stats;
/* TP_ERR_INVALID_ARGUMENT when there are no results (no predict yet, or the last one failed). */
tp_status tp_last_sampler_stats(const tp_context* context, tp_sampler_stats* stats);

/* The last error of the context: why the last call on it that failed did (a predict or a result query); a
 * successful predict clears it. Context NULL: the calling thread's last failure of any call; the only place for the
 * errors of tp_model_load, tp_context_new, the tp_scene_* and tp_check_chunk functions. */
const char* tp_last_error(const tp_context* context);

/* ---- Safety shield (docs/shield.md) ----------------------------------------------------------------------------
 * Collision-checks an action chunk before a robot executes it: the chunk is integrated from the robot state into
 * tool poses, and each pose and the volume swept between consecutive poses is checked against a scene (workspace box
 * and named convex obstacles) with libccd.
 *
 *   tp_scene* scene;
 *   if (tp_scene_load("cell.json", &scene) != TP_OK) puts(tp_last_error(NULL));
 *   tp_shield_params sp = tp_shield_default_params();
 *   tp_model_shield_params(model, &sp);   (optional: the motion model stored in the model's metadata)
 *   sp.policy = TP_SHIELD_TRUNCATE;
 *   tp_shield_result res;
 *   tp_check_chunk(scene, proprio, 15, actions, 70, sp, &res);   (actions rewritten by truncate / stop)
 *   if (!res.safe) printf("unsafe from step %d\n", res.first_unsafe_step);
 *   tp_scene_free(scene);
 *
 * Scenes are read-only after loading and may be shared between threads. Errors: the calling thread's
 * tp_last_error(NULL). */
typedef struct tp_scene tp_scene;

/* Loads and checks a scene JSON file. TP_ERR_INPUT for a missing or bad file (the message names the file, the
 * obstacle and the field); *out_scene is then NULL. */
tp_status tp_scene_load(const char* path, tp_scene** out_scene);
void tp_scene_free(tp_scene* scene);
int tp_scene_n_obstacles(const tp_scene* scene);
const char* tp_scene_obstacle_name(const tp_scene* scene, int index); /* NULL when out of range */

typedef enum { TP_SHIELD_REPORT = 0, TP_SHIELD_TRUNCATE = 1, TP_SHIELD_STOP = 2 } tp_shield_policy;
typedef enum { TP_FRAME_WORLD = 0, TP_FRAME_TOOL = 1 } tp_action_frame;
typedef enum { TP_TOOL_SPHERE = 0, TP_TOOL_BOX = 1, TP_TOOL_CAPSULE = 2 } tp_tool_shape;

typedef struct {
    /* motion model (defaults: CALVIN's) */
    int position_index[3];     /* proprio indices of the tool position (m) */
    int orientation_index[3];  /* proprio indices of its Euler angles (rad); all -1: identity */
    double translation_scale;  /* metres per unit of action[0:3] (0.02) */
    double rotation_scale;     /* radians per unit of action[3:6] (0.05) */
    tp_action_frame frame;     /* TP_FRAME_WORLD: CALVIN (Euler angles added) */
    int action_dim;            /* columns per action row (7) */
    int gripper_action_index;  /* action column of the gripper command (6); -1: none */
    int gripper_state_index;   /* proprio index of the current gripper command (14), held by truncate / stop; -1 */
    /* tool, in the tool frame */
    tp_tool_shape tool_shape;  /* TP_TOOL_SPHERE */
    double tool_size[3];       /* sphere: [0] radius (0.05); box: full edge lengths; capsule: [0] radius, [1] length
                                  between the cap centres (along tool z) */
    double tool_offset[3];     /* centre of the tool shape (0, 0, 0) */
    double clearance;          /* grow the tool by this many metres (0) */
    int check_swept;           /* 1: also check the volume swept between poses (1) */
    tp_shield_policy policy;   /* TP_SHIELD_REPORT */
} tp_shield_params;
tp_shield_params tp_shield_default_params(void);
/* Replaces the motion-model fields of *params with the model's (metadata thinkproprio.motion.*; a model converted
 * before the shield existed leaves the defaults). */
tp_status tp_model_shield_params(const tp_model* model, tp_shield_params* params);

#define TP_SHIELD_MAX_STEPS 64
#define TP_STEP_COLLISION 1         /* the tool, or its sweep into this pose, meets an obstacle */
#define TP_STEP_SWEPT_ONLY 2        /* ... only the sweep does */
#define TP_STEP_OUTSIDE_WORKSPACE 4 /* the tool (or its sweep) leaves the workspace box */

typedef struct {
    int flags;               /* TP_STEP_* bits; 0: safe */
    int obstacle;            /* index of the deepest obstacle met (tp_scene_obstacle_name), -1 when none */
    int n_obstacles;         /* how many are met */
    double depth;            /* MPR penetration depth (m) */
    double direction[3];     /* moving the tool by depth along this unit vector separates it */
    double workspace_excess; /* how far outside the workspace (m), 0 inside */
    double position[3];      /* TCP pose after the step */
    double orientation[3];   /* as Euler angles (docs/shield.md) */
} tp_shield_step;

typedef struct {
    int n_steps;
    int safe;              /* 1: no step unsafe */
    int first_unsafe_step; /* -1 when safe */
    int modified;          /* 1: the policy rewrote the chunk */
    tp_shield_step steps[TP_SHIELD_MAX_STEPS];
} tp_shield_result;

/* Checks one chunk: n_actions = n_steps * params.action_dim floats, 1 <= n_steps <= TP_SHIELD_MAX_STEPS. With
 * truncate / stop an unsafe chunk is rewritten in place (docs/shield.md section 4); report never changes it.
 * TP_ERR_INVALID_ARGUMENT: NULL pointers, bad params (a bad enum or tool size, an index outside proprio), wrong
 * n_actions; TP_ERR_INPUT: NaN / Inf in proprio or actions (the chunk is then left unchanged). */
tp_status tp_check_chunk(const tp_scene* scene, const double* proprio, int n_proprio, float* actions,
                         size_t n_actions, tp_shield_params params, tp_shield_result* result);

#if defined(__GNUC__)
#pragma GCC visibility pop
#endif

#ifdef __cplusplus
}
#endif

#endif /* THINKPROPRIO_H */
