#include "runtime/selector.h"

#include <cmath>

namespace tp {
namespace {

constexpr double kSelectorEps = 1e-6;  // spec 9.4: rms(x) = x / sqrt(mean(x^2) + 1e-6) * w

void rms_rows_double(const double* x, int n, int D, const float* w, double* y) {
    for (int r = 0; r < n; ++r) {
        const double* xr = x + static_cast<size_t>(r) * D;
        double ss = 0.0;
        for (int i = 0; i < D; ++i) ss += xr[i] * xr[i];
        const double inv = 1.0 / std::sqrt(ss / D + kSelectorEps);
        for (int i = 0; i < D; ++i) y[static_cast<size_t>(r) * D + i] = xr[i] * inv * (w ? w[i] : 1.0);
    }
}

// One branch: z[i] = argmax_j ( rms(softmax(Hv~ G~^T / sqrt D) G~) . Hv~_j ) / sqrt D, lowest j on ties.
// g: guide rows as double [Ng, D]; rows: per-worker scratch of (Ng + 2 D) doubles.
void branch_votes(const std::vector<double>& hv, int Nv, int D, const float* guide, int Ng, const float* query_norm,
                  std::vector<int>& z, std::vector<double>& g, std::vector<double>& rows_scratch, ThreadPool* pool) {
    z.assign(Nv, 0);
    if (Ng == 0) return;  // no guidance tokens: every query is zero, all scores tie -> column 0
    g.resize(static_cast<size_t>(Ng) * D);
    for (size_t i = 0; i < g.size(); ++i) g[i] = guide[i];
    const double inv_sqrt_d = 1.0 / std::sqrt(static_cast<double>(D));
    const int n_workers = pool ? pool->size() : 1;
    const size_t per_worker = static_cast<size_t>(Ng) + 2 * static_cast<size_t>(D);
    rows_scratch.resize(per_worker * n_workers);
    auto rows = [&](int64_t begin, int64_t end, int worker) {
        double* a = &rows_scratch[per_worker * worker];
        double* q = a + Ng;
        double* qn = q + D;
        for (int64_t i = begin; i < end; ++i) {
            const double* hi = &hv[static_cast<size_t>(i) * D];
            double mx = -INFINITY;
            for (int k = 0; k < Ng; ++k) {
                double acc = 0.0;
                const double* gk = &g[static_cast<size_t>(k) * D];
                for (int d = 0; d < D; ++d) acc += hi[d] * gk[d];
                a[k] = acc * inv_sqrt_d;
                mx = a[k] > mx ? a[k] : mx;
            }
            double sum = 0.0;
            for (int k = 0; k < Ng; ++k) {
                a[k] = std::exp(a[k] - mx);
                sum += a[k];
            }
            for (int d = 0; d < D; ++d) q[d] = 0.0;
            for (int k = 0; k < Ng; ++k) {
                const double p = a[k] / sum;
                const double* gk = &g[static_cast<size_t>(k) * D];
                for (int d = 0; d < D; ++d) q[d] += p * gk[d];
            }
            rms_rows_double(q, 1, D, query_norm, qn);
            int best = 0;
            double best_score = -INFINITY;
            for (int j = 0; j < Nv; ++j) {
                const double* hj = &hv[static_cast<size_t>(j) * D];
                double acc = 0.0;
                for (int d = 0; d < D; ++d) acc += qn[d] * hj[d];
                const double score = acc * inv_sqrt_d;
                if (score > best_score) {  // strict: the lowest index wins exact ties
                    best_score = score;
                    best = j;
                }
            }
            z[i] = best;
        }
    };
    if (pool)
        pool->parallel_for(Nv, rows);
    else
        rows(0, Nv, 0);
}

const float* weight_or_null(const Tensor& t) { return t.present() ? t.f32() : nullptr; }

}  // namespace

void selector_guide_rows(const float* G, int n, int D, const float* w, double eps, float* out) {
    for (int r = 0; r < n; ++r) {
        const float* gr = G + static_cast<size_t>(r) * D;
        double ss = 0.0;
        for (int i = 0; i < D; ++i) ss += static_cast<double>(gr[i]) * gr[i];
        const double inv = 1.0 / std::sqrt(ss / D + eps);
        for (int i = 0; i < D; ++i) out[static_cast<size_t>(r) * D + i] = static_cast<float>(gr[i] * inv * (w ? w[i] : 1.0));
    }
}

void selector_select(const Model& m, const float* Hv, int Nv, const float* Hl, int L, const float* prop_guide,
                     int n_prop, SelectorResult& out, ThreadPool* pool) {
    const int D = m.config().text_d;
    const SelectorWeights& s = m.selector;
    std::vector<double>& hv = out.hv;
    hv.resize(static_cast<size_t>(Nv) * D);
    for (size_t i = 0; i < hv.size(); ++i) hv[i] = Hv[i];
    rms_rows_double(hv.data(), Nv, D, weight_or_null(s.visual_norm), hv.data());  // row-wise, in place is safe

    out.lang_guide.resize(static_cast<size_t>(L) * D);
    selector_guide_rows(Hl, L, D, weight_or_null(s.lang_guide_norm), kSelectorEps, out.lang_guide.data());
    branch_votes(hv, Nv, D, out.lang_guide.data(), L, weight_or_null(s.lang_query_norm), out.lang_argmax, out.guide,
                 out.rows, pool);
    branch_votes(hv, Nv, D, prop_guide, n_prop, weight_or_null(s.prop_query_norm), out.prop_argmax, out.guide,
                 out.rows, pool);

    std::vector<char>& ml = out.voted_lang;
    std::vector<char>& mp = out.voted_prop;
    ml.assign(Nv, 0);
    mp.assign(Nv, 0);
    for (int i = 0; i < Nv; ++i) {
        ml[out.lang_argmax[i]] = 1;
        mp[out.prop_argmax[i]] = 1;
    }
    out.kept_lang.clear();
    out.kept_prop.clear();
    out.kept.clear();
    out.lang_only = out.prop_only = out.both = 0;
    for (int j = 0; j < Nv; ++j) {
        if (ml[j]) out.kept_lang.push_back(j);
        if (mp[j]) out.kept_prop.push_back(j);
        if (ml[j] || mp[j]) out.kept.push_back(j);
        if (ml[j] && mp[j]) ++out.both;
        else if (ml[j]) ++out.lang_only;
        else if (mp[j]) ++out.prop_only;
    }

    // Global context token over ALL pre-selection visual tokens (spec 9.5).
    std::vector<float>& mean = out.mean;
    mean.resize(D);
    for (int d = 0; d < D; ++d) {
        double acc = 0.0;
        for (int j = 0; j < Nv; ++j) acc += Hv[static_cast<size_t>(j) * D + d];
        mean[d] = static_cast<float>(acc / Nv);
    }
    out.ctx.resize(D);
    linear(mean.data(), 1, s.ctx_proj_w, &s.ctx_proj_b, out.ctx.data(), pool);
}

}  // namespace tp
