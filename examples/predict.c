/* A C program that embeds the policy through include/thinkproprio.h only.
 * usage: predict MODEL.gguf   (runs one step on two synthetic 224 x 224 images and prints the chunk) */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>

#include "thinkproprio.h"

static void on_log(int level, const char* message, void* user) {
    (void)user;
    fprintf(stderr, "[thinkproprio %s] %s\n", level >= 2 ? "error" : level == 1 ? "warning" : "info", message);
}

int main(int argc, char** argv) {
    if (argc != 2) {
        fprintf(stderr, "usage: %s MODEL.gguf\n", argv[0]);
        return 2;
    }
    tp_set_log_callback(on_log, NULL);
    tp_model* model = NULL;
    if (tp_model_load(argv[1], tp_model_default_params(), &model) != TP_OK) return 1; /* the callback said why */

    tp_context_params cp = tp_context_default_params();
    cp.n_threads = 2;
    tp_context* ctx = NULL;
    if (tp_context_new(model, cp, &ctx) != TP_OK) {
        tp_model_free(model);
        return 1;
    }

    enum { S = 224 };
    static unsigned char static_rgb[S * S * 3], gripper_rgb[S * S * 3];
    for (int i = 0; i < S * S * 3; ++i) {
        static_rgb[i] = (unsigned char)(128 + 100 * sin(i * 0.001));
        gripper_rgb[i] = (unsigned char)(128 + 100 * cos(i * 0.002));
    }
    const int d_q = tp_model_proprio_dim(model);
    double* proprio = calloc(d_q > 0 ? (size_t)d_q : 1, sizeof(double));

    tp_observation obs = {0};
    obs.static_view.rgb = static_rgb;
    obs.static_view.width = obs.static_view.height = S;
    obs.static_view.channels = 3;
    obs.gripper_view = obs.static_view;
    obs.gripper_view.rgb = gripper_rgb;
    obs.instruction = "push the red block to the left";
    obs.proprio = proprio;
    obs.n_proprio = d_q;
    obs.seed = 7;

    const int T = tp_model_action_window(model), A = tp_model_action_dim(model);
    float* actions = malloc(sizeof(float) * (size_t)(T * A));
    tp_status st = tp_predict(ctx, &obs, actions, (size_t)(T * A));
    if (st != TP_OK) {
        fprintf(stderr, "predict failed: %s: %s\n", tp_status_string(st), tp_last_error(ctx));
    } else {
        int kept[512], n_kept = 0;
        tp_last_kept_tokens(ctx, kept, 512, &n_kept);
        for (int t = 0; t < T; ++t) {
            for (int k = 0; k < A; ++k) printf(" %+.4f", actions[t * A + k]);
            printf("\n");
        }
        printf("kept %d visual tokens\n", n_kept);
    }
    free(actions);
    free(proprio);
    tp_context_free(ctx);
    tp_model_free(model);
    return st == TP_OK ? 0 : 1;
}
