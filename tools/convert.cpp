// thinkproprio convert IN --out MODEL.gguf [--type f32|f16|bf16|q8_0|q4_0] [--embed-type f32|f16|bf16|q8_0|q4_0]
//     [--config FILE.json] [--stats FILE.json] [--tokenizer tokenizer.json] [--map FILE] [--ema] [--allow-unknown]
//     [--verbose] [--quiet]
// See converter/convert.h for the pipeline and docs/gguf-layout.md for the output.
#include <unistd.h>

#include <cstdio>
#include <string>

#include "base/error.h"
#include "converter/convert.h"
#include "tools/command.h"

namespace {

int run_convert(int argc, char** argv) {
    CLI::App app{"Convert a FLOWER / ThinkProprio checkpoint (.safetensors, .ckpt, .pt, .pth) to GGUF",
                 "thinkproprio convert"};
    tp::ConvertOptions opt;
    std::string type = "f32", embed_type = "q8_0";
    app.add_option("input", opt.input, "source checkpoint")->required();
    app.add_option("--out,-o", opt.output, "output GGUF file")->required();
    const std::vector<std::string> types = {"f32", "f16", "bf16", "q8_0", "q4_0"};
    app.add_option("--type", type, "2-D weight matrices (1-D tensors, convs and small tables stay f32)")
        ->check(CLI::IsMember(types))
        ->capture_default_str();
    app.add_option("--embed-type", embed_type, "the shared word embedding (vocab_rows x text_d)")
        ->check(CLI::IsMember(types))
        ->capture_default_str();
    app.add_option("--config", opt.config_path, "configuration JSON (spec 10.1); overrides what the checkpoint has");
    app.add_option("--stats", opt.stats_path,
                   "proprio statistics JSON {proprio_mean, proprio_std, q_min?, q_max?, n_bins?, vocab_V?}");
    app.add_option("--tokenizer", opt.tokenizer_path,
                   "Florence-2 tokenizer.json (default: tokenizer.json beside the checkpoint)");
    app.add_option("--map", opt.map_path, "extra renames, one 'old_name new_name' per line, applied first");
    app.add_option("--motion", opt.motion_path,
                   "the safety shield's motion model JSON (proprio indices of the tool pose, action scales, frame; "
                   "default: CALVIN's; docs/shield.md)")->check(CLI::ExistingFile);
    app.add_flag("--ema", opt.ema, "use callbacks.EMA.ema_weights instead of the state dict (Lightning .ckpt)");
    app.add_flag("--allow-unknown", opt.allow_unknown,
                 "drop (with a warning) source tensors the name table does not know, instead of failing");
    app.add_flag("--allow-unknown-pickle-globals", opt.allow_unknown_pickle_globals,
                 "Lightning checkpoints whose hyper_parameters hold e.g. OmegaConf objects: drop those values (with "
                 "a warning) instead of failing; nothing from the checkpoint is ever executed");
    app.add_flag("--verbose,-v", opt.verbose, "one line per converted tensor with its quantization error");
    app.add_flag("--quiet,-q", opt.quiet, "print nothing but errors");
    tp_cli::parse_or_exit(app, argc, argv);
    opt.type = tp::convert_type_from_name(type);
    opt.embed_type = tp::convert_type_from_name(embed_type);
    opt.progress = ::isatty(2) != 0;
    tp::convert_checkpoint(opt, stdout);
    return 0;
}

tp_cli::Command reg("convert", "convert a FLOWER / ThinkProprio checkpoint to GGUF (quantized, precomputed tables)",
                    &run_convert);

}  // namespace
