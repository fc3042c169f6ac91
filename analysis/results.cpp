#include "analysis/results.h"

#include <algorithm>
#include <cmath>
#include <map>
#include <set>

#include "base/error.h"
#include "formats/text_file.h"
#include "runtime/image_tokens.h"

namespace tp {
namespace {

nlohmann::json chunk_json(const std::vector<float>& a, int T, int A) {
    nlohmann::json rows = nlohmann::json::array();
    for (int t = 0; t < T; ++t) {
        nlohmann::json row = nlohmann::json::array();
        for (int k = 0; k < A; ++k) row.push_back(a[static_cast<size_t>(t) * A + k]);
        rows.push_back(row);
    }
    return rows;
}

const nlohmann::json& field(const nlohmann::json& j, const char* key, const std::string& where) {
    auto it = j.find(key);
    if (it == j.end()) fail(where, ": missing field \"", key, "\"");
    return *it;
}

int int_field(const nlohmann::json& j, const char* key, const std::string& where, int lo) {
    const auto& v = field(j, key, where);
    if (!v.is_number_integer() || v.get<int64_t>() < lo || v.get<int64_t>() > (1 << 30))
        fail(where, ": field \"", key, "\" must be an integer >= ", lo);
    return v.get<int>();
}

std::string string_field(const nlohmann::json& j, const char* key, const std::string& where) {
    const auto& v = field(j, key, where);
    if (!v.is_string()) fail(where, ": field \"", key, "\" must be a string");
    return v.get<std::string>();
}

std::vector<int> index_list(const nlohmann::json& v, const std::string& what, const std::string& where, int n) {
    if (!v.is_array()) fail(where, ": ", what, " must be an array of token indices");
    std::vector<int> out;
    for (size_t i = 0; i < v.size(); ++i) {
        if (!v[i].is_number_integer() || v[i].get<int64_t>() < 0 || v[i].get<int64_t>() >= n)
            fail(where, ": ", what, "[", i, "] must be an integer token index in [0, ", n, ")");
        out.push_back(v[i].get<int>());
    }
    std::vector<int> sorted = out;
    std::sort(sorted.begin(), sorted.end());
    if (std::adjacent_find(sorted.begin(), sorted.end()) != sorted.end())
        fail(where, ": ", what, " lists a token index twice");
    return sorted;
}

}  // namespace

nlohmann::json sampler_stats_json(const SamplerStats& s) {
    return {{"nfe", s.nfe},
            {"steps", s.steps},
            {"failed_steps", s.failed_steps},
            {"jacobian_evals", s.jacobian_evals},
            {"solver_nfe", s.solver_nfe}};
}

nlohmann::json policy_result_json(const PolicyResult& r, const ModelConfig& c) {
    const int T = c.act_window, A = c.action_dim;
    nlohmann::json j;
    j["actions"] = chunk_json(r.actions, T, A);
    j["actions_preclamp"] = chunk_json(r.actions_preclamp, T, A);
    j["kept"] = {{"lang", r.kept_lang}, {"prop", r.kept_prop}, {"union", r.kept}};
    j["token_ids"] = r.token_ids;
    j["proprio_ids"] = r.proprio_ids;
    j["n_encoder_tokens"] = r.n_encoder_tokens;
    j["sampler"] = r.sampler;
    j["nfe"] = r.sampler_stats.nfe;
    j["sampler_stats"] = sampler_stats_json(r.sampler_stats);
    j["timings_ms"] = {{"preprocess", r.timings.preprocess}, {"vision", r.timings.vision},
                       {"selector", r.timings.selector},     {"encoder", r.timings.encoder},
                       {"action", r.timings.action},         {"sampler", r.timings.sampler},
                       {"total", r.timings.total}};
    return j;
}

std::string results_line(const StepIdentity& id, const PolicyResult& r, const ModelConfig& c) {
    // nlohmann::ordered_json keeps the identity fields first, where a reader of the file looks for them.
    nlohmann::ordered_json j;
    j["episode"] = id.episode;
    j["step"] = id.step;
    j["n_steps"] = id.n_steps;
    j["seed"] = id.seed;
    j["instruction"] = id.instruction;
    j["model"] = id.model;
    j["image_size"] = id.image_size;
    j["n_visual_tokens"] = id.n_visual_tokens;
    const nlohmann::json fields = policy_result_json(r, c);
    for (auto& [k, v] : fields.items()) j[k] = v;
    return j.dump();
}

StepRecord parse_results_line(const std::string& line, const std::string& file, int line_no) {
    const std::string where = file + ":" + std::to_string(line_no);
    nlohmann::json j;
    try {
        j = nlohmann::json::parse(line);
    } catch (const nlohmann::json::parse_error& e) {
        fail(where, ": not a JSON object (", e.what(), ")");
    }
    if (!j.is_object()) fail(where, ": not a JSON object");
    StepRecord r;
    r.id.episode = string_field(j, "episode", where);
    r.id.model = string_field(j, "model", where);
    r.id.instruction = string_field(j, "instruction", where);
    r.id.n_steps = int_field(j, "n_steps", where, 1);
    r.id.step = int_field(j, "step", where, 0);
    if (r.id.step >= r.id.n_steps) fail(where, ": step ", r.id.step, " but n_steps is ", r.id.n_steps);
    const auto& seed = field(j, "seed", where);
    if (!seed.is_number_unsigned() && !(seed.is_number_integer() && seed.get<int64_t>() >= 0))
        fail(where, ": field \"seed\" must be a non-negative integer");
    r.id.seed = seed.get<uint64_t>();
    r.id.image_size = int_field(j, "image_size", where, 1);
    r.id.n_visual_tokens = int_field(j, "n_visual_tokens", where, 1);
    visual_grid_from_count(r.id.n_visual_tokens, where);
    if (j.contains("sampler")) r.sampler = string_field(j, "sampler", where);
    const auto& kept = field(j, "kept", where);
    if (!kept.is_object()) fail(where, ": field \"kept\" must be an object {lang, prop, union}");
    const int n = r.id.n_visual_tokens;
    r.kept_lang = index_list(field(kept, "lang", where), "kept.lang", where, n);
    r.kept_prop = index_list(field(kept, "prop", where), "kept.prop", where, n);
    r.kept = index_list(field(kept, "union", where), "kept.union", where, n);
    std::vector<int> expect;
    std::set_union(r.kept_lang.begin(), r.kept_lang.end(), r.kept_prop.begin(), r.kept_prop.end(),
                   std::back_inserter(expect));
    if (expect != r.kept) fail(where, ": kept.union is not the union of kept.lang and kept.prop");
    return r;
}

ResultsFile read_results(const std::string& path, bool allow_partial_last) {
    const std::string text = read_text_file(path, "results file");
    ResultsFile out;
    out.path = path;
    size_t pos = 0;
    int line_no = 0;
    while (pos < text.size()) {
        ++line_no;
        const size_t nl = text.find('\n', pos);
        if (nl == std::string::npos) {
            if (!allow_partial_last)
                fail(path, ":", line_no, ": the last line is incomplete (no newline; an interrupted replay? "
                     "finish it with replay --resume)");
            out.truncated_last_line = true;
            break;
        }
        std::string line = text.substr(pos, nl - pos);
        pos = nl + 1;
        if (!line.empty() && line.back() == '\r') line.pop_back();
        if (line.find_first_not_of(" \t") == std::string::npos) fail(path, ":", line_no, ": empty line");
        out.steps.push_back(parse_results_line(line, path, line_no));
    }
    return out;
}

std::vector<StepRecord> complete_episode(const ResultsFile& f) {
    if (f.steps.empty()) fail(f.path, ": no steps");
    const StepIdentity& first = f.steps[0].id;
    // Indexed by the steps present, not by n_steps: one line claiming n_steps = 2^30 must not allocate 8 GiB
    // (tests/selection_stats_test.cpp). Every step of 0 .. n_steps - 1 must appear, so a missing one is found
    // among the first steps.size() + 1.
    std::map<int, const StepRecord*> by_step;
    for (size_t i = 0; i < f.steps.size(); ++i) {
        const StepIdentity& id = f.steps[i].id;
        const std::string where = f.path + ":" + std::to_string(i + 1);
        if (id.episode != first.episode || id.n_steps != first.n_steps || id.model != first.model ||
            id.n_visual_tokens != first.n_visual_tokens || f.steps[i].sampler != f.steps[0].sampler)
            fail(where, ": episode / n_steps / model / n_visual_tokens / sampler differ from line 1 (one results file "
                 "holds one replay of one episode)");
        if (!by_step.emplace(id.step, &f.steps[i]).second) fail(where, ": step ", id.step, " appears twice");
    }
    std::vector<StepRecord> out;
    for (int s = 0; s < first.n_steps; ++s) {
        auto it = by_step.find(s);
        if (it == by_step.end())
            fail(f.path, ": step ", s, " of ", first.n_steps, " is missing (finish the replay with --resume)");
        out.push_back(*it->second);
    }
    return out;
}

int visual_grid_from_count(int n_visual_tokens, const std::string& what) {
    if (n_visual_tokens % 2 == 0) {
        const int per_view = n_visual_tokens / 2;
        const int g = static_cast<int>(std::lround(std::sqrt(std::max(per_view - 1, 0))));
        if (g >= 1 && visual_tokens_per_view(g) == per_view) return g;
    }
    fail(what, ": n_visual_tokens ", n_visual_tokens, " is not 2 x (1 + g * g) (two views, a mean token and a g x g grid each)");
}

}  // namespace tp
