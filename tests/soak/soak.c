/* The C API soak (make soak; README "Reliability"): N predicts on one context through include/thinkproprio.h only,
 * with a mix of inputs drawn from a fixed seed:
 *   - 90 %: one of K fixed observations, whose actions must equal bitwise those of its first predict,
 *   -  5 %: a fresh random valid observation (random images, instruction, proprio, seed, sometimes caller noise),
 *            which must succeed with finite actions in [-1, 1],
 *   -  5 %: an invalid one (NaN / Inf / wrong-length proprio, NULL or 4-channel image, a short stride, huge or NaN
 *            noise, a wrong n_actions, a NULL observation), which must fail with its status and an error text,
 *            leave the actions buffer untouched and the context usable;
 *   and every 50th call a batch of two fixed observations. RSS (/proc/self/statm) is read after the first K
 * predicts and at the end; the run fails when anything above does not hold or RSS grew by more than 8 MiB.
 *
 *   soak MODEL.gguf [N [SEED]]     (N = 10000, SEED = 1) */
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "thinkproprio.h"

enum { K = 8, MAX_PROPRIO = 64, MAX_ACTIONS = 4096 };

static uint64_t rng_state;
static uint64_t next_u64(void) { /* splitmix64 */
    uint64_t z = (rng_state += 0x9E3779B97F4A7C15ull);
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
    return z ^ (z >> 31);
}
static double uniform(void) { return (double)(next_u64() >> 11) / 9007199254740992.0; }

static double rss_mib(void) {
    FILE* f = fopen("/proc/self/statm", "r");
    long pages = 0, resident = 0;
    if (!f) return -1;
    if (fscanf(f, "%ld %ld", &pages, &resident) != 2) resident = -1;
    fclose(f);
    return resident < 0 ? -1 : (double)resident * (double)sysconf(_SC_PAGESIZE) / 1048576.0;
}

typedef struct {
    unsigned char *a, *b;
    double proprio[MAX_PROPRIO];
    float noise[MAX_ACTIONS];
    char instruction[64];
    tp_observation o;
} Obs;

static const char* kWords[] = {"push", "the", "red", "blue", "block", "to", "left", "right", "open", "drawer",
                               "lift", "pink", "slider", "turn", "on", "light", "", "  ", "\xc3\xa9t\xc3\xa9"};

static void random_obs(Obs* x, int size, int n_proprio, int n_actions, int with_noise) {
    for (int v = 0; v < 2; ++v) {
        unsigned char* img = v ? x->b : x->a;
        const int pattern = (int)(next_u64() % 4);
        for (int k = 0; k < size * size * 3; ++k)
            img[k] = pattern == 0 ? (unsigned char)next_u64() : (unsigned char)((k * (pattern + 3) + v * 17) % 256);
    }
    x->instruction[0] = '\0';
    const int words = (int)(next_u64() % 6);
    for (int w = 0; w < words; ++w) {
        if (w) strcat(x->instruction, " ");
        strcat(x->instruction, kWords[next_u64() % (sizeof kWords / sizeof kWords[0])]);
    }
    for (int k = 0; k < n_proprio; ++k) x->proprio[k] = (uniform() * 2 - 1) * (k % 3 == 0 ? 3.0 : 0.5);
    for (int k = 0; k < n_actions; ++k) x->noise[k] = (float)((uniform() * 2 - 1) * 3);
    memset(&x->o, 0, sizeof x->o);
    x->o.static_view.rgb = x->a;
    x->o.gripper_view.rgb = x->b;
    x->o.static_view.width = x->o.static_view.height = x->o.gripper_view.width = x->o.gripper_view.height = size;
    x->o.static_view.channels = x->o.gripper_view.channels = 3;
    x->o.instruction = x->instruction;
    x->o.proprio = x->proprio;
    x->o.n_proprio = n_proprio;
    x->o.noise = with_noise ? x->noise : NULL;
    x->o.seed = next_u64();
}

/* Errors are expected (the invalid observations): count them instead of printing each. */
static long n_logged = 0;
static void count_log(int level, const char* message, void* user) {
    (void)level;
    (void)message;
    (void)user;
    ++n_logged;
}

static int fail_count = 0;
#define CHECK(cond, ...)                                       \
    do {                                                       \
        if (!(cond)) {                                         \
            fprintf(stderr, "soak: call %d: ", call);          \
            fprintf(stderr, __VA_ARGS__);                      \
            fprintf(stderr, "\n");                             \
            if (++fail_count >= 10) exit(1);                   \
        }                                                      \
    } while (0)

int main(int argc, char** argv) {
    if (argc < 2 || argc > 4) {
        fprintf(stderr, "usage: %s MODEL.gguf [N [SEED]]\n", argv[0]);
        return 2;
    }
    const long n = argc > 2 ? atol(argv[2]) : 10000;
    rng_state = argc > 3 ? strtoull(argv[3], NULL, 10) : 1;
    tp_set_log_callback(count_log, NULL);
    tp_model* model = NULL;
    if (tp_model_load(argv[1], tp_model_default_params(), &model) != TP_OK) {
        fprintf(stderr, "soak: %s\n", tp_last_error(NULL));
        return 1;
    }
    tp_context* ctx = NULL;
    if (tp_context_new(model, tp_context_default_params(), &ctx) != TP_OK) {
        fprintf(stderr, "soak: %s\n", tp_last_error(NULL));
        return 1;
    }
    const int size = tp_model_image_size(model), n_proprio = tp_model_proprio_dim(model);
    const int n_act = tp_model_action_window(model) * tp_model_action_dim(model);
    if (n_act > MAX_ACTIONS || n_proprio > MAX_PROPRIO) return 2;
    Obs fixed[K], fresh;
    float want[K][MAX_ACTIONS], got[2 * MAX_ACTIONS];
    unsigned char* pixels = malloc((size_t)(2 * K + 2) * size * size * 3);
    for (int i = 0; i <= K; ++i) {
        Obs* x = i < K ? &fixed[i] : &fresh;
        x->a = pixels + (size_t)(2 * i) * size * size * 3;
        x->b = pixels + (size_t)(2 * i + 1) * size * size * 3;
    }
    int call = 0;
    for (int i = 0; i < K; ++i, ++call) {
        random_obs(&fixed[i], size, n_proprio, n_act, i % 2);
        CHECK(tp_predict(ctx, &fixed[i].o, want[i], (size_t)n_act) == TP_OK, "fixed %d: %s", i, tp_last_error(ctx));
    }
    const double rss_start = rss_mib();
    double rss_max = rss_start;
    long repeated = 0, fresh_ok = 0, invalid = 0, batches = 0;
    for (long it = 0; it < n; ++it, ++call) {
        const double r = uniform();
        if (it % 50 == 49) { /* a batch of two fixed observations equals their single predicts */
            const int i = (int)(next_u64() % K), j = (int)(next_u64() % K);
            tp_observation two[2] = {fixed[i].o, fixed[j].o};
            CHECK(tp_predict_batch(ctx, two, 2, got, 2 * (size_t)n_act) == TP_OK, "batch: %s", tp_last_error(ctx));
            CHECK(!memcmp(got, want[i], sizeof(float) * n_act) && !memcmp(got + n_act, want[j], sizeof(float) * n_act),
                  "batch of %d, %d differs from the single predicts", i, j);
            ++batches;
        } else if (r < 0.90) {
            const int i = (int)(next_u64() % K);
            CHECK(tp_predict(ctx, &fixed[i].o, got, (size_t)n_act) == TP_OK, "fixed %d: %s", i, tp_last_error(ctx));
            CHECK(!memcmp(got, want[i], sizeof(float) * n_act), "fixed observation %d: actions differ from its first "
                  "predict", i);
            ++repeated;
        } else if (r < 0.95) {
            random_obs(&fresh, size, n_proprio, n_act, (int)(next_u64() % 2));
            const tp_status s = tp_predict(ctx, &fresh.o, got, (size_t)n_act);
            CHECK(s == TP_OK, "fresh observation: %s", tp_last_error(ctx));
            for (int k = 0; s == TP_OK && k < n_act; ++k)
                CHECK(isfinite(got[k]) && got[k] >= -1 && got[k] <= 1, "fresh observation: action %d is %g", k, got[k]);
            ++fresh_ok;
        } else {
            random_obs(&fresh, size, n_proprio, n_act, 0);
            const int kind = (int)(next_u64() % 9);
            tp_status expect = TP_ERR_INPUT;
            size_t n_actions = (size_t)n_act;
            const tp_observation* po = &fresh.o;
            switch (kind) {
                case 0: fresh.proprio[next_u64() % (n_proprio ? n_proprio : 1)] = NAN; break;
                case 1: fresh.proprio[next_u64() % (n_proprio ? n_proprio : 1)] = -INFINITY; break;
                case 2: fresh.o.n_proprio = n_proprio + 1; break;
                case 3: fresh.o.gripper_view.rgb = NULL; break;
                case 4: fresh.o.static_view.channels = 4; break;
                case 5: fresh.o.static_view.stride = (size_t)size * 3 - 1; break;
                case 6:
                    fresh.o.noise = fresh.noise;
                    fresh.noise[next_u64() % n_act] = (next_u64() % 2) ? 3e38f : NAN;
                    break;
                case 7: n_actions = (size_t)n_act - 1; expect = TP_ERR_INVALID_ARGUMENT; break;
                default: po = NULL; expect = TP_ERR_INVALID_ARGUMENT; break;
            }
            if (n_proprio == 0 && kind <= 1) fresh.o.n_proprio = 1; /* FLOWER mode: a proprio vector is refused */
            for (int k = 0; k < n_act; ++k) got[k] = 42.0f;
            const tp_status s = tp_predict(ctx, po, got, n_actions);
            CHECK(s == expect, "invalid kind %d: status %d (%s), expected %d", kind, s, tp_last_error(ctx), expect);
            CHECK(tp_last_error(ctx)[0] != '\0', "invalid kind %d: no error text", kind);
            for (int k = 0; k < n_act; ++k) CHECK(got[k] == 42.0f, "invalid kind %d: actions were written", kind);
            ++invalid;
        }
        if (it % 500 == 0) {
            const double m = rss_mib();
            if (m > rss_max) rss_max = m;
        }
    }
    const double rss_end = rss_mib();
    if (rss_end > rss_max) rss_max = rss_end;
    printf("soak: %ld predicts (%ld repeated: bitwise equal, %ld fresh: finite, %ld invalid: refused, %ld batches)\n",
           n, repeated, fresh_ok, invalid, batches);
    printf("soak: RSS %.1f MiB after the first %d predicts, %.1f MiB at the end (max %.1f MiB)\n", rss_start, K,
           rss_end, rss_max);
    printf("soak: %ld error messages logged (one per refused call)\n", n_logged);
    if (rss_end - rss_start > 8.0) {
        fprintf(stderr, "soak: RSS grew by %.1f MiB (more than 8 MiB)\n", rss_end - rss_start);
        ++fail_count;
    }
    tp_context_free(ctx);
    tp_model_free(model);
    free(pixels);
    printf("soak: %s\n", fail_count ? "FAILED" : "ok");
    return fail_count ? 1 : 0;
}
