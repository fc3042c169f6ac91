#include "analysis/quant_report.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <iterator>
#include <map>

#include "base/error.h"
#include "formats/text_file.h"

namespace tp {

const char* quant_stage_name(QuantStage s) {
    switch (s) {
        case kStageDavit: return "davit";
        case kStageVisual: return "visual_tokens";
        case kStageEncoderInput: return "encoder_input";
        case kStageEncoderOutput: return "encoder_output";
        case kStageVelocity: return "velocity";
        default: return "?";
    }
}

namespace {

int symmetric_difference(const std::vector<int>& a, const std::vector<int>& b) {  // both sorted, unique
    std::vector<int> d;
    std::set_symmetric_difference(a.begin(), a.end(), b.begin(), b.end(), std::back_inserter(d));
    return static_cast<int>(d.size());
}

std::vector<int> sorted(std::vector<int> v) {
    std::sort(v.begin(), v.end());
    return v;
}

int votes_changed(const std::vector<int>& a, const std::vector<int>& b) {
    int n = 0;
    for (size_t i = 0; i < a.size() && i < b.size(); ++i) n += a[i] != b[i];
    return n;
}

// a and b concatenated per side, compared as one array.
ArrayDifference difference_of(const std::vector<const std::vector<float>*>& x,
                              const std::vector<const std::vector<float>*>& ref) {
    std::vector<float> xs, rs;
    for (auto* v : x) xs.insert(xs.end(), v->begin(), v->end());
    for (auto* v : ref) rs.insert(rs.end(), v->begin(), v->end());
    return array_difference(xs.data(), rs.data(), xs.size());
}

void compare_step(const PolicyResult& b, const PolicyResult& c, QuantStep& s) {
    const std::vector<int>* sets_b[kNumSelectionSets] = {&b.kept_lang, &b.kept_prop, &b.kept};
    const std::vector<int>* sets_c[kNumSelectionSets] = {&c.kept_lang, &c.kept_prop, &c.kept};
    for (int k = 0; k < kNumSelectionSets; ++k) {
        const std::vector<int> x = sorted(*sets_b[k]), y = sorted(*sets_c[k]);
        s.sym_diff[k] = symmetric_difference(x, y);
        s.differs[k] = s.sym_diff[k] != 0;
    }
    s.n_kept_base = static_cast<int>(b.kept.size());
    s.n_kept_candidate = static_cast<int>(c.kept.size());
    s.n_rows[0] = static_cast<int>(b.selector_lang_argmax.size());
    s.n_rows[1] = static_cast<int>(b.selector_prop_argmax.size());
    s.votes_changed[0] = votes_changed(b.selector_lang_argmax, c.selector_lang_argmax);
    s.votes_changed[1] = votes_changed(b.selector_prop_argmax, c.selector_prop_argmax);

    s.stage[kStageDavit] = difference_of({&c.davit_static, &c.davit_gripper}, {&b.davit_static, &b.davit_gripper});
    s.compared[kStageDavit] = true;
    s.stage[kStageVisual] = difference_of({&c.visual_tokens}, {&b.visual_tokens});
    s.compared[kStageVisual] = true;
    if (!s.differs[kUnion] && b.encoder_input.size() == c.encoder_input.size()) {
        s.stage[kStageEncoderInput] = difference_of({&c.encoder_input}, {&b.encoder_input});
        s.stage[kStageEncoderOutput] = difference_of({&c.encoder_output}, {&b.encoder_output});
        s.compared[kStageEncoderInput] = s.compared[kStageEncoderOutput] = true;
    }
    std::vector<const std::vector<float>*> vb, vc;
    for (auto& v : b.velocities) vb.push_back(&v);
    for (auto& v : c.velocities) vc.push_back(&v);
    s.stage[kStageVelocity] = difference_of(vc, vb);
    s.compared[kStageVelocity] = true;
}

void check_same_shapes(const PolicyResult& b, const PolicyResult& c, const std::string& where) {
    if (b.token_ids != c.token_ids || b.proprio_ids != c.proprio_ids)
        fail(where, ": the two models give different token ids (different tokenizers or proprio statistics?); "
             "quant-report compares conversions of one checkpoint");
    if (b.n_visual_tokens != c.n_visual_tokens || b.davit_static.size() != c.davit_static.size() ||
        b.visual_tokens.size() != c.visual_tokens.size())
        fail(where, ": the two models give different visual token counts (", b.n_visual_tokens, " and ",
             c.n_visual_tokens, "); compare conversions of one checkpoint at one image size");
    if (b.actions.size() != c.actions.size() || b.velocities.size() != c.velocities.size())
        fail(where, ": the two models give action chunks of different shapes or velocity counts");
    for (size_t i = 0; i < b.velocities.size(); ++i)
        if (b.velocities[i].size() != c.velocities[i].size()) fail(where, ": velocity ", i, " differs in size");
}

}  // namespace

QuantReport quant_report(const Model& base, const std::string& base_name, const Model& candidate,
                         const std::string& candidate_name, const std::vector<Episode>& episodes,
                         const QuantReportOptions& opt, const std::function<void(int, int)>& on_step) {
    const ModelConfig& cb = base.config();
    const ModelConfig& cc = candidate.config();
    if (cb.act_window != cc.act_window || cb.action_dim != cc.action_dim)
        fail("quant-report: ", candidate_name, " predicts ", cc.act_window, " x ", cc.action_dim, " chunks, ",
             base_name, " ", cb.act_window, " x ", cb.action_dim);
    if (base.has_selector() != candidate.has_selector())
        fail("quant-report: ", base_name, " and ", candidate_name, " differ in mode (one has the selector)");
    QuantReport r;
    r.base = base_name;
    r.candidate = candidate_name;
    r.seed_base = opt.seed_base;
    r.threads = opt.threads;
    PolicyOptions po = opt.policy;
    po.keep_intermediates = true;
    PolicyState sb(base, opt.threads), sc(candidate, opt.threads);
    PolicyResult rb, rc;
    int total = 0, done = 0;
    for (const Episode& ep : episodes) total += ep.n_steps();
    for (const Episode& ep : episodes) {
        r.episodes.push_back(ep.name);
        for (int k = 0; k < ep.n_steps(); ++k) {
            const std::string where = ep.dir + ": step " + std::to_string(k);
            const EpisodeFrame frame = load_episode_frame(ep, k);
            try {
                policy_predict(base, sb, episode_observation(ep, k, frame, base, opt.seed_base), po, rb);
                policy_predict(candidate, sc, episode_observation(ep, k, frame, candidate, opt.seed_base), po, rc);
            } catch (const Error& e) {
                fail(where, ": ", e.what());
            }
            check_same_shapes(rb, rc, where);
            QuantStep s;
            s.episode = ep.name;
            s.step = k;
            compare_step(rb, rc, s);
            s.action_max_pre = 0;
            ActionDeviation one;
            s.action_max_clamped = one.add(rc.actions_preclamp, rc.actions, rb.actions_preclamp, rb.actions,
                                           kQuantActionTolerance);
            s.action_max_pre = one.max_pre;
            s.chunk_differs = one.n_chunks_over > 0;
            r.actions.add(rc.actions_preclamp, rc.actions, rb.actions_preclamp, rb.actions, kQuantActionTolerance);
            for (int b = 0; b < kNumSelectionSets; ++b) {
                r.n_differs[b] += s.differs[b];
                r.sum_sym_diff[b] += s.sym_diff[b];
            }
            for (int b = 0; b < 2; ++b) {
                r.votes_changed[b] += s.votes_changed[b];
                r.n_rows[b] += s.n_rows[b];
            }
            for (int st = 0; st < kNumQuantStages; ++st)
                if (s.compared[st]) add_difference(r.stages[st], s.stage[st]);
            r.sampler = rb.sampler;
            r.n_visual_tokens = rb.n_visual_tokens;
            r.steps.push_back(s);
            if (on_step) on_step(++done, total);
        }
    }
    return r;
}

namespace {

double fraction(long n, long of) { return of > 0 ? static_cast<double>(n) / of : 0.0; }

const char* kSetLabel[kNumSelectionSets] = {"instruction branch", "proprio branch", "union (kept)"};
const char* kStageLabel[kNumQuantStages] = {"DaViT features (both views)", "visual tokens (projected)",
                                            "encoder input (same kept set)", "encoder output (same kept set)",
                                            "velocity (every evaluation)"};

struct EpisodeTotals {
    int n = 0, differs = 0, chunk_differs = 0;
    double max_clamped = 0;
};

std::vector<EpisodeTotals> per_episode(const QuantReport& r) {
    std::map<std::string, size_t> idx;
    for (size_t i = 0; i < r.episodes.size(); ++i) idx[r.episodes[i]] = i;
    std::vector<EpisodeTotals> t(r.episodes.size());
    for (const QuantStep& s : r.steps) {
        EpisodeTotals& e = t[idx[s.episode]];
        ++e.n;
        e.differs += s.differs[kUnion];
        e.chunk_differs += s.chunk_differs;
        if (s.action_max_clamped != s.action_max_clamped || s.action_max_clamped > e.max_clamped)
            e.max_clamped = s.action_max_clamped;
    }
    return t;
}

}  // namespace

std::string quant_report_text(const QuantReport& r) {
    const long n = static_cast<long>(r.steps.size());
    std::string o;
    char buf[512];
    std::snprintf(buf, sizeof buf,
                  "quant-report: base %s, candidate %s: %ld steps of %zu episode%s, sampler %s, noise seed %llu + "
                  "step, %d thread%s\n",
                  r.base.c_str(), r.candidate.c_str(), n, r.episodes.size(), r.episodes.size() == 1 ? "" : "s",
                  r.sampler.c_str(), static_cast<unsigned long long>(r.seed_base), r.threads,
                  r.threads == 1 ? "" : "s");
    o += buf;
    std::snprintf(buf, sizeof buf, "\nkept visual tokens (of N_v = %d) that differ from the base\n", r.n_visual_tokens);
    o += buf;
    std::snprintf(buf, sizeof buf, "  %-22s %8s %9s  %s\n", "", "steps", "of steps", "mean symmetric difference (tokens)");
    o += buf;
    for (int k = 0; k < kNumSelectionSets; ++k) {
        std::snprintf(buf, sizeof buf, "  %-22s %8d %8.1f%%  %.3f\n", kSetLabel[k], r.n_differs[k],
                      100.0 * fraction(r.n_differs[k], n), fraction(r.sum_sym_diff[k], n));
        o += buf;
    }
    std::snprintf(buf, sizeof buf, "  selector votes changed (one per visual-token row): instruction branch %ld of %ld, proprio branch %ld of %ld\n",
                  r.votes_changed[0], r.n_rows[0], r.votes_changed[1], r.n_rows[1]);
    o += buf;
    o += "\nactions (10 x 7 chunks), candidate - base\n";
    std::snprintf(buf, sizeof buf, "  %-22s %11s %11s\n", "", "max abs", "mean abs");
    o += buf;
    std::snprintf(buf, sizeof buf, "  %-22s %11.3e %11.3e\n", "before clamping", r.actions.max_pre, r.actions.mean_pre());
    o += buf;
    std::snprintf(buf, sizeof buf, "  %-22s %11.3e %11.3e\n", "after clamping", r.actions.max_clamped,
                  r.actions.mean_clamped());
    o += buf;
    std::snprintf(buf, sizeof buf, "  steps whose clamped chunk differs by > %g somewhere: %d (%.1f%%)\n",
                  kQuantActionTolerance, r.actions.n_chunks_over, 100.0 * fraction(r.actions.n_chunks_over, n));
    o += buf;
    o += "\nwhere the error enters: each stage's output, candidate - base (rel RMS = RMS(diff) / RMS(base))\n";
    std::snprintf(buf, sizeof buf, "  %-32s %6s %11s %13s %12s\n", "", "steps", "max abs", "mean rel RMS",
                  "max rel RMS");
    o += buf;
    for (int st = 0; st < kNumQuantStages; ++st) {
        const StageDeviation& d = r.stages[st];
        std::snprintf(buf, sizeof buf, "  %-32s %6d %11.3e %13.3e %12.3e\n", kStageLabel[st], d.n, d.max_abs,
                      d.mean_rel_rms(), d.max_rel_rms);
        o += buf;
    }
    if (r.episodes.size() > 1) {
        o += "\nper episode\n";
        std::snprintf(buf, sizeof buf, "  %-24s %6s %18s %22s %16s\n", "episode", "steps", "kept set differs",
                      "chunk differs > 0.05", "max abs action");
        o += buf;
        const auto t = per_episode(r);
        for (size_t i = 0; i < t.size(); ++i) {
            std::snprintf(buf, sizeof buf, "  %-24s %6d %10d (%4.1f%%) %14d (%4.1f%%) %16.3e\n", r.episodes[i].c_str(),
                          t[i].n, t[i].differs, 100.0 * fraction(t[i].differs, t[i].n), t[i].chunk_differs,
                          100.0 * fraction(t[i].chunk_differs, t[i].n), t[i].max_clamped);
            o += buf;
        }
    }
    return o;
}

namespace {
// JSON numbers must be finite: a non-finite deviation (a NaN in the candidate's output) is written as a string.
nlohmann::ordered_json num(double v) {
    if (std::isfinite(v)) return v;
    return std::isnan(v) ? "nan" : (v < 0 ? "-inf" : "inf");
}
}  // namespace

nlohmann::ordered_json quant_report_json(const QuantReport& r) {
    using J = nlohmann::ordered_json;
    const long n = static_cast<long>(r.steps.size());
    J j;
    j["base"] = r.base;
    j["candidate"] = r.candidate;
    j["sampler"] = r.sampler;
    j["seed"] = r.seed_base;
    j["threads"] = r.threads;
    j["n_visual_tokens"] = r.n_visual_tokens;
    j["n_steps"] = n;
    j["episodes"] = J::array();
    const auto t = per_episode(r);
    for (size_t i = 0; i < t.size(); ++i)
        j["episodes"].push_back(J{{"episode", r.episodes[i]},
                                  {"steps", t[i].n},
                                  {"kept_differs_steps", t[i].differs},
                                  {"chunk_differs_steps", t[i].chunk_differs},
                                  {"max_abs_clamped", num(t[i].max_clamped)}});
    J kept;
    for (int k = 0; k < kNumSelectionSets; ++k)
        kept[selection_set_name(static_cast<SelectionSet>(k))] =
            J{{"steps_differ", r.n_differs[k]},
              {"fraction_differ", fraction(r.n_differs[k], n)},
              {"mean_symmetric_difference", fraction(r.sum_sym_diff[k], n)}};
    j["kept"] = kept;
    j["votes_changed"] = J{{"lang", r.votes_changed[0]}, {"lang_rows", r.n_rows[0]},
                           {"prop", r.votes_changed[1]}, {"prop_rows", r.n_rows[1]}};
    j["actions"] = J{{"max_abs_preclamp", num(r.actions.max_pre)},
                     {"mean_abs_preclamp", num(r.actions.mean_pre())},
                     {"max_abs_clamped", num(r.actions.max_clamped)},
                     {"mean_abs_clamped", num(r.actions.mean_clamped())},
                     {"tolerance", kQuantActionTolerance},
                     {"steps_differ", r.actions.n_chunks_over},
                     {"fraction_differ", fraction(r.actions.n_chunks_over, n)}};
    J stages;
    for (int st = 0; st < kNumQuantStages; ++st) {
        const StageDeviation& d = r.stages[st];
        stages[quant_stage_name(static_cast<QuantStage>(st))] =
            J{{"steps", d.n}, {"max_abs", num(d.max_abs)}, {"mean_rel_rms", num(d.mean_rel_rms())},
              {"max_rel_rms", num(d.max_rel_rms)}};
    }
    j["stages"] = stages;
    j["steps"] = J::array();
    for (const QuantStep& s : r.steps) {
        J st{{"episode", s.episode}, {"step", s.step}};
        for (int k = 0; k < kNumSelectionSets; ++k)
            st[std::string("sym_diff_") + selection_set_name(static_cast<SelectionSet>(k))] = s.sym_diff[k];
        st["n_kept_base"] = s.n_kept_base;
        st["n_kept_candidate"] = s.n_kept_candidate;
        st["votes_changed_lang"] = s.votes_changed[0];
        st["votes_changed_prop"] = s.votes_changed[1];
        st["max_abs_preclamp"] = num(s.action_max_pre);
        st["max_abs_clamped"] = num(s.action_max_clamped);
        st["chunk_differs"] = s.chunk_differs;
        for (int q = 0; q < kNumQuantStages; ++q)
            st[std::string(quant_stage_name(static_cast<QuantStage>(q))) + "_rel_rms"] =
                s.compared[q] ? num(s.stage[q].rel_rms) : J(nullptr);
        j["steps"].push_back(st);
    }
    return j;
}

std::string quant_report_csv(const QuantReport& r) {
    std::string o = "episode,step,sym_diff_lang,sym_diff_prop,sym_diff_union,n_kept_base,n_kept_candidate,"
                    "votes_changed_lang,votes_changed_prop,max_abs_preclamp,max_abs_clamped,chunk_differs";
    for (int q = 0; q < kNumQuantStages; ++q)
        o += std::string(",") + quant_stage_name(static_cast<QuantStage>(q)) + "_max_abs," +
             quant_stage_name(static_cast<QuantStage>(q)) + "_rel_rms";
    o += "\n";
    char buf[128];
    for (const QuantStep& s : r.steps) {
        o += csv_field(s.episode);
        std::snprintf(buf, sizeof buf, ",%d,%d,%d,%d,%d,%d,%d,%d,%.6e,%.6e,%d", s.step, s.sym_diff[0], s.sym_diff[1],
                      s.sym_diff[2], s.n_kept_base, s.n_kept_candidate, s.votes_changed[0], s.votes_changed[1],
                      s.action_max_pre, s.action_max_clamped, s.chunk_differs ? 1 : 0);
        o += buf;
        for (int q = 0; q < kNumQuantStages; ++q) {
            if (s.compared[q]) {
                std::snprintf(buf, sizeof buf, ",%.6e,%.6e", s.stage[q].max_abs, s.stage[q].rel_rms);
                o += buf;
            } else {
                o += ",,";
            }
        }
        o += "\n";
    }
    return o;
}

}  // namespace tp
