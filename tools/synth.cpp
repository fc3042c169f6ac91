// thinkproprio synth --config tiny|full|FILE.json --seed N --out X.safetensors|X.ckpt [--flower] [--dtype f32|f16|bf16]
//                    [--ema] [--quiet]
// Random-weight checkpoints under the real FLOWER / ThinkProprio key names, plus X.config.json (see converter/synth.h
// for the generator and the scales).
#include <sys/resource.h>

#include <chrono>
#include <cstdio>
#include <string>

#include "base/error.h"
#include "converter/synth.h"
#include "tools/command.h"

namespace {

int run_synth(int argc, char** argv) {
    CLI::App app{"Write a synthetic checkpoint with random weights (tiny: tests; full: ~0.95 B parameters)",
                 "thinkproprio synth"};
    std::string which = "tiny", out, dtype = "f32";
    uint64_t seed = 0;
    bool flower = false, ema = false, quiet = false;
    app.add_option("--config", which, "tiny, full, or a configuration JSON file (spec 10.1)")->capture_default_str();
    app.add_option("--seed", seed, "random seed (same seed -> byte-identical file)")->capture_default_str();
    app.add_option("--out", out, "output .safetensors, .ckpt, .pt or .pth")->required();
    app.add_flag("--flower", flower, "plain FLOWER checkpoint: no selector tensors, no prompt_embeds");
    app.add_option("--dtype", dtype, "stored dtype: f32, f16 or bf16")
        ->check(CLI::IsMember({"f32", "f16", "bf16"}))
        ->capture_default_str();
    app.add_flag("--ema", ema, "also write callbacks.EMA.ema_weights (.ckpt only)");
    app.add_flag("--quiet,-q", quiet, "print nothing but errors");
    tp_cli::parse_or_exit(app, argc, argv);

    auto t0 = std::chrono::steady_clock::now();
    tp::SynthOptions opt;
    opt.seed = seed;
    opt.flower = flower;
    opt.ema = ema;
    opt.dtype = dtype == "f16" ? tp::DType::F16 : dtype == "bf16" ? tp::DType::BF16 : tp::DType::F32;
    tp::ModelConfig cfg = tp::synth_config(which, flower);
    tp::SynthResult r = tp::write_synth_checkpoint(out, cfg, opt);
    double secs = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    if (!quiet) {
        struct rusage ru {};
        getrusage(RUSAGE_SELF, &ru);
        std::printf("synth: wrote %s (%s, %s): %zu tensors, %lld values, %.1f MiB, %.1f s, peak RSS %.0f MiB; config %s\n",
                    out.c_str(), cfg.name.c_str(), dtype.c_str(), r.n_tensors, static_cast<long long>(r.n_values),
                    r.bytes / 1048576.0, secs, ru.ru_maxrss / 1024.0, r.config_path.c_str());
    }
    return 0;
}

tp_cli::Command reg("synth", "write a synthetic random-weight checkpoint (tiny or full) for tests and benchmarks",
                    &run_synth);

}  // namespace
