// The synthetic tiny models and generated observations shared by the runtime tests (header-only: every test
// binary already links test_util.cpp and tp_core). Each process makes the models once, in a temporary folder.
#pragma once
#include <cmath>
#include <cstdint>
#include <stdexcept>
#include <string>
#include <vector>

#include "runtime/policy.h"
#include "tests/test_util.h"
#include "thinkproprio.h"

namespace tp_test {

struct TinyModels {
    std::string dir, gguf, flower_gguf;
};

// A synthetic tiny model (ThinkProprio and FLOWER mode, synth seed 11), converted at f32.
inline const TinyModels& tiny_models() {
    static TinyModels f = [] {
        TinyModels x;
        x.dir = temp_dir("policy");
        const std::string tok = " --tokenizer '" + source_dir() + "/tests/data/florence2/tokenizer.json' --quiet";
        for (int flower = 0; flower < 2; ++flower) {
            const std::string ck = x.dir + (flower ? "/flower.safetensors" : "/tiny.safetensors");
            const std::string out = x.dir + (flower ? "/flower.gguf" : "/tiny.gguf");
            auto r = run(cli() + " synth --config tiny --seed 11 " + (flower ? "--flower " : "") + "--out '" + ck + "'");
            if (r.exit_code != 0) throw std::runtime_error("synth failed: " + r.err);
            r = run(cli() + " convert '" + ck + "' --out '" + out + "' --type f32 --embed-type f32" + tok);
            if (r.exit_code != 0) throw std::runtime_error("convert failed: " + r.err);
            (flower ? x.flower_gguf : x.gguf) = out;
        }
        return x;
    }();
    return f;
}

inline std::vector<uint8_t> pattern_image(int size, int seed) {
    std::vector<uint8_t> img(static_cast<size_t>(size) * size * 3);
    for (int y = 0; y < size; ++y)
        for (int x = 0; x < size; ++x)
            for (int c = 0; c < 3; ++c)
                img[(static_cast<size_t>(y) * size + x) * 3 + c] =
                    static_cast<uint8_t>(128 + 100 * std::sin(0.05 * (x + 3 * c + seed) * (1 + seed % 3)) * std::cos(0.07 * y));
    return img;
}

// Two pattern images, an instruction, a 15-D proprio vector and a seed; obs points into a and b.
struct Inputs {
    std::vector<uint8_t> a, b;
    tp::Observation obs;
};

inline Inputs make_inputs(int size, int seed, const std::string& instruction = "push the red block to the left") {
    Inputs in;
    in.a = pattern_image(size, seed);
    in.b = pattern_image(size, seed + 5);
    in.obs.static_rgb = in.a.data();
    in.obs.static_width = in.obs.static_height = size;
    in.obs.gripper_rgb = in.b.data();
    in.obs.gripper_width = in.obs.gripper_height = size;
    in.obs.instruction = instruction;
    for (int k = 0; k < 15; ++k) in.obs.proprio.push_back(0.3 * std::sin(k + seed) - 0.1 * k);
    in.obs.seed = 1234 + seed;
    return in;
}

// The C API's view of in (pointers into it; in must outlive the result): both views, instruction, proprio, seed.
inline tp_observation c_observation(const Inputs& in) {
    tp_observation o{};
    o.static_view = {in.a.data(), in.obs.static_width, in.obs.static_height, 3, 0};
    o.gripper_view = {in.b.data(), in.obs.gripper_width, in.obs.gripper_height, 3, 0};
    o.instruction = in.obs.instruction.c_str();
    o.proprio = in.obs.proprio.data();
    o.n_proprio = static_cast<int>(in.obs.proprio.size());
    o.seed = in.obs.seed;
    return o;
}

}  // namespace tp_test
