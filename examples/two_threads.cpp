// Two control loops, one model: the model is loaded once and shared read-only; each thread owns its context.
//
//   two_threads MODEL.gguf
//
// Runs two observations one after the other on one context, then both at once on two threads with a context each,
// prints the chunks, and exits 0 only if every thread's chunk equals the serial one bitwise.
#include <cmath>
#include <cstdio>
#include <cstring>
#include <thread>
#include <vector>

#include "thinkproprio.h"

namespace {

struct Observation {  // owns what a tp_observation points to
    std::vector<unsigned char> static_rgb, gripper_rgb;
    std::vector<double> proprio;
    tp_observation view() const {
        tp_observation obs;
        std::memset(&obs, 0, sizeof obs);
        obs.static_view = {static_rgb.data(), 224, 224, 3, 0};
        obs.gripper_view = {gripper_rgb.data(), 224, 224, 3, 0};
        obs.instruction = "push the red block to the left";
        obs.proprio = proprio.data();
        obs.n_proprio = static_cast<int>(proprio.size());
        obs.seed = 7;
        return obs;
    }
};

Observation make_observation(const tp_model* model, int seed) {
    Observation o;
    o.static_rgb.resize(224 * 224 * 3);
    o.gripper_rgb.resize(224 * 224 * 3);
    for (size_t i = 0; i < o.static_rgb.size(); ++i) {
        o.static_rgb[i] = static_cast<unsigned char>(128 + 100 * std::sin(0.001 * i * (seed + 1)));
        o.gripper_rgb[i] = static_cast<unsigned char>(128 + 100 * std::cos(0.002 * i + seed));
    }
    for (int k = 0; k < tp_model_proprio_dim(model); ++k) o.proprio.push_back(0.1 * seed - 0.05 * k);
    return o;
}

// One predict on a context of its own; false (and a message) on failure.
bool predict(const tp_model* model, const Observation& o, std::vector<float>& actions) {
    tp_context_params cp = tp_context_default_params();
    tp_context* ctx = nullptr;
    if (tp_context_new(model, cp, &ctx) != TP_OK) return false;
    tp_observation obs = o.view();
    actions.resize(static_cast<size_t>(tp_model_action_window(model)) * tp_model_action_dim(model));
    const tp_status st = tp_predict(ctx, &obs, actions.data(), actions.size());
    if (st != TP_OK) std::fprintf(stderr, "predict: %s: %s\n", tp_status_string(st), tp_last_error(ctx));
    tp_context_free(ctx);
    return st == TP_OK;
}

}  // namespace

int main(int argc, char** argv) {
    if (argc != 2) {
        std::fprintf(stderr, "usage: %s MODEL.gguf\n", argv[0]);
        return 2;
    }
    tp_model* model = nullptr;
    if (tp_model_load(argv[1], tp_model_default_params(), &model) != TP_OK) return 1;  // the log said why
    const Observation obs[2] = {make_observation(model, 1), make_observation(model, 2)};

    std::vector<float> serial[2], threaded[2];
    bool ok = predict(model, obs[0], serial[0]) && predict(model, obs[1], serial[1]);
    bool thread_ok[2] = {false, false};
    std::thread workers[2];
    for (int i = 0; i < 2; ++i)
        workers[i] = std::thread([&, i] { thread_ok[i] = predict(model, obs[i], threaded[i]); });
    for (auto& w : workers) w.join();

    for (int i = 0; ok && i < 2; ++i) {
        ok = thread_ok[i] && threaded[i] == serial[i];
        std::printf("thread %d: %s; first action", i, ok ? "same chunk as serial" : "DIFFERS from serial");
        for (int k = 0; k < tp_model_action_dim(model); ++k) std::printf(" %+.4f", threaded[i][k]);
        std::printf("\n");
    }
    tp_model_free(model);
    return ok ? 0 : 1;
}
