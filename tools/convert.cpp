// thinkproprio convert IN --out MODEL.gguf [--type f32|f16|bf16|q8_0|q4_0] [--embed-type f32|f16|bf16|q8_0|q4_0]
//     [--tensor-type PATTERN=TYPE ...] [--preset NAME]
//     [--config FILE.json] [--stats FILE.json] [--tokenizer tokenizer.json] [--map FILE] [--motion FILE.json] [--ema]
//     [--allow-unknown] [--allow-unknown-pickle-globals] [--force] [--verbose] [--quiet]
// See converter/convert.h for the pipeline and docs/gguf-layout.md for the output; this file prints the report.
#include <unistd.h>

#include <cstdio>
#include <map>
#include <string>
#include <vector>

#include "base/error.h"
#include "converter/convert.h"
#include "tools/command.h"

namespace {

// The report's tables and summary line, printed after the conversion (convert_checkpoint itself prints only the
// messages of the run: the config source, the mode, tied aliases, warnings).
void print_report(const tp::ConvertReport& rep, const tp::ConvertOptions& opt, std::FILE* out) {
    using tp::ConvertedTensor;
    using tp::GGMLType;
    if (!rep.dropped.empty()) {
        std::string groups;
        for (auto& [k, n] : rep.dropped_groups) groups += (groups.empty() ? "" : ", ") + k + " " + std::to_string(n);
        std::fprintf(out, "dropped %zu source tensors inference never uses: %s\n", rep.dropped.size(), groups.c_str());
    }
    for (const auto& t : rep.tensors)
        if (!t.fallback.empty()) std::fprintf(out, "fallback: %s: %s\n", t.gguf.c_str(), t.fallback.c_str());
    // Quantization error of non-f32 tensors: per type in the default mode, per tensor with --verbose.
    std::map<std::string, std::vector<const ConvertedTensor*>> by_type;
    for (const auto& t : rep.tensors)
        if (t.type != GGMLType::F32) by_type[tp::ggml_type_name(t.type)].push_back(&t);
    if (!by_type.empty()) {
        if (opt.verbose) {
            std::fprintf(out, "%-40s %-5s %-16s %10s %10s\n", "tensor", "type", "shape", "rel_rmse", "rel_max");
            for (const auto& t : rep.tensors)
                if (t.type != GGMLType::F32)
                    std::fprintf(out, "%-40s %-5s %-16s %10.3e %10.3e\n", t.gguf.c_str(), tp::ggml_type_name(t.type),
                                 tp::shape_string(t.shape).c_str(), t.rel_rmse, t.rel_max_abs);
        } else {
            std::fprintf(out, "%-6s %7s %12s %12s  %s\n", "type", "tensors", "mean_rmse", "worst_rmse",
                         "worst tensor (rel_max)");
            for (auto& [ty, list] : by_type) {
                double sum = 0;
                const ConvertedTensor* worst = list.front();
                for (auto* t : list) {
                    sum += t->rel_rmse;
                    if (t->rel_rmse > worst->rel_rmse) worst = t;
                }
                std::fprintf(out, "%-6s %7zu %12.3e %12.3e  %s (%.3e)\n", ty.c_str(), list.size(), sum / list.size(),
                             worst->rel_rmse, worst->gguf.c_str(), worst->rel_max_abs);
            }
        }
    }
    const size_t n_all = rep.tensors.size() + rep.n_precomputed;
    std::fprintf(out,
                 "convert: wrote %s: %zu tensors (%zu + %zu precomputed), %lld params, %.1f MiB, %.2f bits/weight, "
                 "%.1f s, peak RSS %.0f MiB\n",
                 opt.output.c_str(), n_all, rep.tensors.size(), rep.n_precomputed,
                 static_cast<long long>(rep.n_params), rep.bytes / 1048576.0,
                 rep.n_params ? rep.bytes * 8.0 / rep.n_params : 0.0, rep.seconds, rep.peak_rss_mib);
}

int run_convert(int argc, char** argv) {
    CLI::App app{"Convert a FLOWER / ThinkProprio checkpoint (.safetensors, .ckpt, .pt, .pth) to GGUF",
                 "thinkproprio convert"};
    tp::ConvertOptions opt;
    std::string type = "f32", embed_type = "q8_0";
    app.add_option("input", opt.input, "source checkpoint")->required();
    app.add_option("--out,-o", opt.output, "output GGUF file")->required();
    const std::vector<std::string>& types = tp::tensor_type_names();
    app.add_option("--type", type, "2-D weight matrices (1-D tensors, convs and small tables stay f32)")
        ->check(CLI::IsMember(types))
        ->capture_default_str();
    app.add_option("--embed-type", embed_type, "the shared word embedding (vocab_rows x text_d)")
        ->check(CLI::IsMember(types))
        ->capture_default_str();
    std::vector<std::string> tensor_types;
    app.add_option("--tensor-type", tensor_types,
                   "PATTERN=TYPE (repeatable): store the matrices / word embedding whose GGUF name matches the glob "
                   "PATTERN (e.g. 't.blk.*.ffn_*=q4_0', names as `inspect` shows them) as TYPE; the first matching "
                   "pattern wins, over --preset, --type and --embed-type; a pattern matching nothing is an error")
        ->expected(1)
        ->multi_option_policy(CLI::MultiOptionPolicy::TakeAll);
    std::string preset;
    std::string preset_help = "a named set of types (explicit --type, --embed-type and --tensor-type win):";
    for (const tp::QuantPreset& p : tp::quant_presets())
        preset_help += std::string("\n  ") + p.name + ": " + p.summary;
    app.add_option("--preset", preset, preset_help);
    app.add_option("--embed-f32-rows", opt.embed_f32_rows,
                   "when the word embedding is not f32: also store the f32 rows of ids 0..N-1, the prompt template, "
                   "the proprio bins and <Flow>, read instead of the compressed ones (0: none)")
        ->check(CLI::NonNegativeNumber)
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
    app.add_flag("--force", opt.force,
                 "replace an existing --out file that is not a GGUF (an input is never overwritten)");
    app.add_flag("--verbose,-v", opt.verbose, "one line per converted tensor with its quantization error");
    app.add_flag("--quiet,-q", opt.quiet, "print nothing but errors");
    tp_cli::parse_or_exit(app, argc, argv);
    opt.type = tp::convert_type_from_name(type);
    opt.embed_type = tp::convert_type_from_name(embed_type);
    try {
        for (const std::string& a : tensor_types) opt.tensor_types.push_back(tp::parse_tensor_type_override(a));
        if (!preset.empty())
            tp::apply_quant_preset(opt, preset, app.count("--type") > 0, app.count("--embed-type") > 0);
    } catch (const tp::Error& e) {  // a bad argument: one line, exit 2, as CLI11's own checks
        std::fprintf(stderr, "%s: %s (see --help)\n", app.get_name().c_str(), e.what());
        return 2;
    }
    opt.progress = ::isatty(2) != 0;
    const tp::ConvertReport rep = tp::convert_checkpoint(opt, stdout);
    if (!opt.quiet) print_report(rep, opt, stdout);
    return 0;
}

tp_cli::Command reg("convert", "convert a FLOWER / ThinkProprio checkpoint to GGUF (quantized, precomputed tables)",
                    &run_convert);

}  // namespace
