#include "analysis/selection_stats.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <iterator>
#include <map>

#include "base/error.h"
#include "formats/text_file.h"

namespace tp {
namespace {

long double log_choose(int n, int k) {
    return std::lgammal(n + 1.0L) - std::lgammal(k + 1.0L) - std::lgammal(n - k + 1.0L);
}

size_t intersection_size(const std::vector<int>& a, const std::vector<int>& b) {
    size_t n = 0;
    for (size_t i = 0, j = 0; i < a.size() && j < b.size();) {
        if (a[i] < b[j]) ++i;
        else if (b[j] < a[i]) ++j;
        else { ++n; ++i; ++j; }
    }
    return n;
}

const std::vector<int>& set_of(const StepRecord& r, int s) {
    return s == kLangBranch ? r.kept_lang : s == kPropBranch ? r.kept_prop : r.kept;
}

// Collects per-step counts, then summarises them.
struct SourceCounts {
    std::vector<double> lang, prop, lang_only, prop_only, both, kept;
    void add(const StepRecord& r) {
        lang.push_back(static_cast<double>(r.kept_lang.size()));
        prop.push_back(static_cast<double>(r.kept_prop.size()));
        const double b = static_cast<double>(intersection_size(r.kept_lang, r.kept_prop));
        both.push_back(b);
        lang_only.push_back(static_cast<double>(r.kept_lang.size()) - b);
        prop_only.push_back(static_cast<double>(r.kept_prop.size()) - b);
        kept.push_back(static_cast<double>(r.kept.size()));
    }
    TokenSources summary() const {
        return TokenSources{summarize(lang), summarize(prop), summarize(lang_only), summarize(prop_only),
                            summarize(both), summarize(kept)};
    }
};

struct PairCounts {
    std::vector<double> iou[kNumSelectionSets];
    double random_sum[kNumSelectionSets] = {0, 0, 0};
    void add(const StepRecord& a, const StepRecord& b, int n) {
        for (int s = 0; s < kNumSelectionSets; ++s) {
            const auto& A = set_of(a, s);
            const auto& B = set_of(b, s);
            iou[s].push_back(tp::iou(A, B));
            random_sum[s] += random_iou_expected(n, static_cast<int>(A.size()), static_cast<int>(B.size()));
        }
    }
    Consistency summary() const {
        Consistency c;
        c.n_pairs = static_cast<int>(iou[0].size());
        for (int s = 0; s < kNumSelectionSets; ++s) {
            c.iou[s] = summarize(iou[s]);
            c.random_iou[s] = c.n_pairs ? random_sum[s] / c.n_pairs : 0.0;
        }
        return c;
    }
};

}  // namespace

double iou(const std::vector<int>& a, const std::vector<int>& b) {
    if (a.empty() && b.empty()) return 1.0;
    const size_t inter = intersection_size(a, b);
    return static_cast<double>(inter) / static_cast<double>(a.size() + b.size() - inter);
}

double random_iou_expected(int n, int a, int b) {
    if (n < 0 || a < 0 || b < 0 || a > n || b > n) fail("random IoU: set sizes ", a, " and ", b, " of ", n);
    if (a == 0 && b == 0) return 1.0;
    const long double log_total = log_choose(n, b);
    long double e = 0;
    for (int k = std::max(0, a + b - n); k <= std::min(a, b); ++k) {
        if (k == 0) continue;  // contributes IoU 0
        const long double p = std::exp(log_choose(a, k) + log_choose(n - a, b - k) - log_total);
        e += p * k / static_cast<long double>(a + b - k);
    }
    return static_cast<double>(e);
}

Summary summarize(const std::vector<double>& v) {
    Summary s;
    s.n = static_cast<int>(v.size());
    if (v.empty()) return s;
    double sum = 0;
    for (double x : v) sum += x;
    s.mean = sum / s.n;
    double ss = 0;
    for (double x : v) ss += (x - s.mean) * (x - s.mean);
    s.std = std::sqrt(ss / s.n);
    s.min = *std::min_element(v.begin(), v.end());
    s.max = *std::max_element(v.begin(), v.end());
    return s;
}

const char* selection_set_name(SelectionSet s) {
    return s == kLangBranch ? "lang" : s == kPropBranch ? "prop" : "union";
}

std::vector<std::pair<int, int>> align_by_relative_time(int na, int nb) {
    std::vector<std::pair<int, int>> out;
    const int m = std::min(na, nb);
    for (int i = 0; i < m; ++i) {
        const double tau = m > 1 ? static_cast<double>(i) / (m - 1) : 0.0;
        out.emplace_back(static_cast<int>(std::lround(tau * (na - 1))), static_cast<int>(std::lround(tau * (nb - 1))));
    }
    return out;
}

SelectionStats selection_stats(const std::vector<std::vector<StepRecord>>& episodes) {
    SelectionStats out;
    if (episodes.empty()) fail("selection-stats: no episodes");
    out.n_visual_tokens = episodes[0].at(0).id.n_visual_tokens;
    const int N = out.n_visual_tokens;
    SourceCounts all_sources;
    PairCounts all_temporal, same, other;
    for (const auto& ep : episodes) {
        if (ep.empty()) fail("selection-stats: an episode without steps");
        if (ep[0].id.n_visual_tokens != N)
            fail("selection-stats: episode ", ep[0].id.episode, " has N_v = ", ep[0].id.n_visual_tokens, ", episode ",
                 episodes[0][0].id.episode, " has ", N, " (replay them at the same image size)");
        EpisodeSelection e;
        e.name = ep[0].id.episode;
        e.n_steps = static_cast<int>(ep.size());
        e.instruction = ep[0].id.instruction;
        for (const auto& r : ep)
            if (r.id.instruction != e.instruction) e.constant_instruction = false;
        if (!e.constant_instruction) e.instruction = "(per step)";
        SourceCounts sources;
        PairCounts temporal;
        for (size_t t = 0; t < ep.size(); ++t) {
            sources.add(ep[t]);
            all_sources.add(ep[t]);
            if (t + 1 < ep.size()) {
                temporal.add(ep[t], ep[t + 1], N);
                all_temporal.add(ep[t], ep[t + 1], N);
            }
        }
        e.sources = sources.summary();
        e.temporal = temporal.summary();
        out.episodes.push_back(e);
        out.n_steps += e.n_steps;
    }
    out.n_episodes = static_cast<int>(episodes.size());
    for (size_t a = 0; a < episodes.size(); ++a)
        for (size_t b = a + 1; b < episodes.size(); ++b) {
            const EpisodeSelection &ea = out.episodes[a], &eb = out.episodes[b];
            if (!ea.constant_instruction || !eb.constant_instruction) continue;
            PairCounts& target = ea.instruction == eb.instruction ? same : other;
            for (auto [i, j] : align_by_relative_time(ea.n_steps, eb.n_steps))
                target.add(episodes[a][static_cast<size_t>(i)], episodes[b][static_cast<size_t>(j)], N);
        }
    for (const auto& e : out.episodes)
        if (!e.constant_instruction)
            out.notes.push_back("episode " + e.name + " changes its instruction during the episode: left out of the "
                                "cross-scene rows");
    out.sources = all_sources.summary();
    out.temporal = all_temporal.summary();
    out.cross_same_instruction = same.summary();
    out.cross_other_instruction = other.summary();
    if (out.cross_same_instruction.n_pairs == 0)
        out.notes.push_back("no two episodes share an instruction: the cross-scene same-instruction row is empty");
    return out;
}

namespace {

std::string fmt(const char* f, double a) {
    char buf[64];
    std::snprintf(buf, sizeof buf, f, a);
    return buf;
}

void source_rows(std::string& s, const TokenSources& t, int N) {
    auto row = [&](const char* name, const Summary& x) {
        char buf[160];
        std::snprintf(buf, sizeof buf, "  %-22s %7.2f %6.2f %5.0f %5.0f %7.1f %%\n", name, x.mean, x.std, x.min, x.max,
                      100.0 * x.mean / N);
        s += buf;
    };
    row("instruction branch", t.lang_branch);
    row("proprio branch", t.prop_branch);
    row("instruction only", t.lang_only);
    row("proprio only", t.prop_only);
    row("both", t.both);
    row("union (kept)", t.kept);
}

void consistency_row(std::string& s, const char* name, const Consistency& c) {
    char buf[200];
    std::snprintf(buf, sizeof buf, "  %-32s %6d", name, c.n_pairs);
    s += buf;
    for (int k = 0; k < kNumSelectionSets; ++k) {
        if (c.n_pairs == 0) {
            s += "        -       -";
            continue;
        }
        std::snprintf(buf, sizeof buf, "   %6.3f  %6.3f", c.iou[k].mean, c.random_iou[k]);
        s += buf;
    }
    s += "\n";
}

nlohmann::ordered_json summary_json(const Summary& x) {
    return {{"n", x.n}, {"mean", x.mean}, {"std", x.std}, {"min", x.min}, {"max", x.max}};
}

nlohmann::ordered_json sources_json(const TokenSources& t) {
    return {{"lang_branch", summary_json(t.lang_branch)}, {"prop_branch", summary_json(t.prop_branch)},
            {"lang_only", summary_json(t.lang_only)},     {"prop_only", summary_json(t.prop_only)},
            {"both", summary_json(t.both)},               {"union", summary_json(t.kept)}};
}

nlohmann::ordered_json consistency_json(const Consistency& c) {
    nlohmann::ordered_json j;
    j["n_pairs"] = c.n_pairs;
    for (int k = 0; k < kNumSelectionSets; ++k) {
        nlohmann::ordered_json x = summary_json(c.iou[k]);
        x["random_iou"] = c.random_iou[k];
        j[selection_set_name(static_cast<SelectionSet>(k))] = x;
    }
    return j;
}

}  // namespace

std::string selection_stats_text(const SelectionStats& st) {
    std::string s;
    const int N = st.n_visual_tokens;
    s += "Token sources: kept visual tokens per step, of N_v = " + std::to_string(N) + " (" +
         std::to_string(st.n_steps) + " steps, " + std::to_string(st.n_episodes) + " episode" +
         (st.n_episodes == 1 ? "" : "s") + ")\n";
    s += "                            mean    std   min   max   of N_v\n";
    source_rows(s, st.sources, N);
    s += "\nConsistency: IoU of kept sets (mean over pairs) against the exact expected IoU of uniform random sets of\n"
         "the same sizes (random)\n";
    s += "                                    pairs   instruction branch   proprio branch    union (kept)\n";
    s += "                                              IoU  random          IoU  random      IoU  random\n";
    consistency_row(s, "temporal (consecutive steps)", st.temporal);
    consistency_row(s, "cross-scene, same instruction", st.cross_same_instruction);
    consistency_row(s, "cross-scene, other instruction", st.cross_other_instruction);
    s += "\nPer episode\n";
    s += "  episode            steps  kept mean  lang  prop  both  temporal IoU (union)  instruction\n";
    for (const auto& e : st.episodes) {
        char buf[400];
        std::snprintf(buf, sizeof buf, "  %-18s %5d  %9.2f %5.1f %5.1f %5.1f  %s  %s\n", e.name.c_str(), e.n_steps,
                      e.sources.kept.mean, e.sources.lang_branch.mean, e.sources.prop_branch.mean, e.sources.both.mean,
                      e.temporal.n_pairs ? (fmt("%6.3f", e.temporal.iou[kUnion].mean) + " (random " +
                                            fmt("%.3f", e.temporal.random_iou[kUnion]) + ")").c_str()
                                         : "     -              ",
                      e.instruction.c_str());
        s += buf;
    }
    for (const auto& n : st.notes) s += "note: " + n + "\n";
    return s;
}

nlohmann::ordered_json selection_stats_json(const SelectionStats& st) {
    nlohmann::ordered_json j;
    j["n_visual_tokens"] = st.n_visual_tokens;
    j["n_episodes"] = st.n_episodes;
    j["n_steps"] = st.n_steps;
    j["token_sources"] = sources_json(st.sources);
    j["consistency"] = {{"temporal", consistency_json(st.temporal)},
                        {"cross_same_instruction", consistency_json(st.cross_same_instruction)},
                        {"cross_other_instruction", consistency_json(st.cross_other_instruction)}};
    nlohmann::ordered_json eps = nlohmann::ordered_json::array();
    for (const auto& e : st.episodes) {
        nlohmann::ordered_json x;
        x["episode"] = e.name;
        x["instruction"] = e.constant_instruction ? nlohmann::ordered_json(e.instruction) : nlohmann::ordered_json();
        x["n_steps"] = e.n_steps;
        x["token_sources"] = sources_json(e.sources);
        x["temporal"] = consistency_json(e.temporal);
        eps.push_back(x);
    }
    j["episodes"] = eps;
    j["notes"] = st.notes;
    return j;
}

std::string selection_stats_csv(const SelectionStats& st) {
    std::string s = "table,episode,row,set,n,mean,std,min,max,random_iou\n";
    auto num = [](double v) { return fmt("%.17g", v); };
    auto quote = [](const std::string& x) { return csv_field(x); };
    auto summary_cells = [&](const Summary& x) {
        return std::to_string(x.n) + "," + num(x.mean) + "," + num(x.std) + "," + num(x.min) + "," + num(x.max);
    };
    auto sources = [&](const std::string& ep, const TokenSources& t) {
        const std::pair<const char*, const Summary*> rows[] = {
            {"lang_branch", &t.lang_branch}, {"prop_branch", &t.prop_branch}, {"lang_only", &t.lang_only},
            {"prop_only", &t.prop_only},     {"both", &t.both},               {"union", &t.kept}};
        for (auto& [name, x] : rows) s += "token_sources," + quote(ep) + "," + name + ",," + summary_cells(*x) + ",\n";
    };
    auto consistency = [&](const std::string& ep, const char* row, const Consistency& c) {
        for (int k = 0; k < kNumSelectionSets; ++k)
            s += std::string("consistency,") + quote(ep) + "," + row + "," +
                 selection_set_name(static_cast<SelectionSet>(k)) + "," + summary_cells(c.iou[k]) + "," +
                 (c.n_pairs ? num(c.random_iou[k]) : "") + "\n";
    };
    sources("all", st.sources);
    consistency("all", "temporal", st.temporal);
    consistency("all", "cross_same_instruction", st.cross_same_instruction);
    consistency("all", "cross_other_instruction", st.cross_other_instruction);
    for (const auto& e : st.episodes) {
        sources(e.name, e.sources);
        consistency(e.name, "temporal", e.temporal);
    }
    return s;
}

}  // namespace tp
