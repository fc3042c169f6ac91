/* A C program that embeds the policy through include/thinkproprio.h only.
 *
 *   predict MODEL.gguf STATIC.ppm GRIPPER.ppm INSTRUCTION [PROPRIO [SEED]]
 *
 * STATIC / GRIPPER: binary PPM (P6, 8-bit RGB) camera images, square, any size (resized to the model's);
 * PROPRIO: the robot state, comma-separated (tp_model_proprio_dim values); SEED: the noise seed (default 0).
 * Prints the action chunk, one row per line, every value exact (%.9g reads back as the same float), then the
 * kept visual tokens. Exit status 0 on success, 1 on a failure (the log callback has printed why), 2 on bad usage. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "thinkproprio.h"

static void on_log(int level, const char* message, void* user) {
    (void)user;
    fprintf(stderr, "[thinkproprio %s] %s\n", level >= 2 ? "error" : level == 1 ? "warning" : "info", message);
}

/* A binary PPM (P6, maxval 255): the header's numbers, separated by whitespace or # comments, then the pixels. */
static unsigned char* read_ppm(const char* path, int* width, int* height) {
    FILE* f = fopen(path, "rb");
    if (!f) {
        fprintf(stderr, "%s: cannot open\n", path);
        return NULL;
    }
    int values[3], c = 0;
    int ok = fgetc(f) == 'P' && fgetc(f) == '6';
    for (int k = 0; ok && k < 3; ++k) {
        while ((c = fgetc(f)) == '#' || c == ' ' || c == '\t' || c == '\n' || c == '\r')
            if (c == '#')
                while ((c = fgetc(f)) != '\n' && c != EOF) {
                }
        ungetc(c, f);
        ok = fscanf(f, "%d", &values[k]) == 1 && values[k] > 0;
    }
    ok = ok && values[2] == 255 && values[0] <= 16384 && values[1] <= 16384 && fgetc(f) != EOF;
    size_t n = ok ? (size_t)values[0] * (size_t)values[1] * 3 : 0;
    unsigned char* rgb = ok ? malloc(n) : NULL;
    if (rgb && fread(rgb, 1, n, f) != n) {
        free(rgb);
        rgb = NULL;
    }
    fclose(f);
    if (!rgb) {
        fprintf(stderr, "%s: not a complete binary PPM (P6, 8-bit)\n", path);
        return NULL;
    }
    *width = values[0];
    *height = values[1];
    return rgb;
}

int main(int argc, char** argv) {
    if (argc < 5 || argc > 7) {
        fprintf(stderr, "usage: %s MODEL.gguf STATIC.ppm GRIPPER.ppm INSTRUCTION [PROPRIO [SEED]]\n", argv[0]);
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

    tp_observation obs;
    memset(&obs, 0, sizeof obs);
    obs.static_view.channels = obs.gripper_view.channels = 3;
    obs.static_view.rgb = read_ppm(argv[2], &obs.static_view.width, &obs.static_view.height);
    obs.gripper_view.rgb = read_ppm(argv[3], &obs.gripper_view.width, &obs.gripper_view.height);
    obs.instruction = argv[4];
    double proprio[64];
    for (const char* p = argc > 5 ? argv[5] : ""; *p && obs.n_proprio < 64; ++obs.n_proprio) {
        char* end;
        proprio[obs.n_proprio] = strtod(p, &end);
        p = *end == ',' ? end + 1 : end;
    }
    obs.proprio = proprio;
    obs.seed = argc > 6 ? strtoull(argv[6], NULL, 10) : 0;

    const int T = tp_model_action_window(model), A = tp_model_action_dim(model);
    float* actions = malloc(sizeof(float) * (size_t)(T * A));
    tp_status st = TP_ERR_INPUT;
    if (obs.static_view.rgb && obs.gripper_view.rgb) st = tp_predict(ctx, &obs, actions, (size_t)(T * A));
    if (st == TP_OK) {
        printf("actions (%d x %d):\n", T, A);
        for (int t = 0; t < T; ++t)
            for (int k = 0; k < A; ++k) printf("%.9g%c", actions[t * A + k], k + 1 < A ? ' ' : '\n');
        int n_kept = 0;
        tp_last_kept_tokens(ctx, NULL, 0, &n_kept); /* the count first, then a buffer that fits */
        int* kept = malloc(sizeof(int) * (size_t)(n_kept > 0 ? n_kept : 1));
        tp_last_kept_tokens(ctx, kept, n_kept, &n_kept);
        printf("kept %d visual tokens:", n_kept);
        for (int i = 0; i < n_kept; ++i) printf(" %d", kept[i]);
        printf("\n");
        free(kept);
    }
    free(actions);
    free((void*)obs.static_view.rgb);
    free((void*)obs.gripper_view.rgb);
    tp_context_free(ctx);
    tp_model_free(model);
    return st == TP_OK ? 0 : 1;
}
