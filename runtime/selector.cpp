#include "runtime/selector.h"

#include <algorithm>
#include <cmath>

namespace tp {
namespace {

constexpr double kSelectorEps = 1e-6;  // spec 9.4: rms(x) = x / sqrt(mean(x^2) + 1e-6) * w
constexpr double kU32 = 0x1p-24;       // unit roundoff of f32 (round to nearest)
constexpr double kU64 = 0x1p-53;       // ... of double
constexpr int kRowBlock = 4;           // visual rows per fused block (x 2 branches = 8 queries per score pass)
constexpr double kMinExponent = -600;  // softmax exponents below this: no certification (see the bound's notes)

// gamma_n = n u / (1 - n u): the classical bound on the relative error of n roundings.
double gamma_n(double n, double u) { return n * u / (1 - n * u); }

// Sum of squares with eight partial sums (d mod 8): the same order everywhere, no long dependency chain, and
// the compiler can keep the partial sums in vector registers.
template <class T>
double sum_squares(const T* x, int64_t D) {
    double p[8] = {0, 0, 0, 0, 0, 0, 0, 0};
    int64_t d = 0;
    for (; d + 8 <= D; d += 8)
        for (int l = 0; l < 8; ++l) p[l] += static_cast<double>(x[d + l]) * x[d + l];
    for (int l = 0; d < D; ++d, ++l) p[l] += static_cast<double>(x[d]) * x[d];
    return ((p[0] + p[4]) + (p[2] + p[6])) + ((p[1] + p[5]) + (p[3] + p[7]));
}

double dot4(const double* x, const double* y, int64_t D) {  // four partial sums (d mod 4), like sum_squares
    double p[4] = {0, 0, 0, 0};
    int64_t d = 0;
    for (; d + 4 <= D; d += 4)
        for (int l = 0; l < 4; ++l) p[l] += x[d + l] * y[d + l];
    for (int l = 0; d < D; ++d, ++l) p[l] += x[d] * y[d];
    return (p[0] + p[1]) + (p[2] + p[3]);
}

void rms_rows_double(const double* x, int n, int D, const float* w, double* y) {
    for (int r = 0; r < n; ++r) {
        const double* xr = x + static_cast<size_t>(r) * D;
        const double ss = sum_squares(xr, D);
        const double inv = 1.0 / std::sqrt(ss / D + kSelectorEps);
        for (int i = 0; i < D; ++i) y[static_cast<size_t>(r) * D + i] = xr[i] * inv * (w ? w[i] : 1.0);
    }
}

// ||x||_2 computed in double and rounded up so that it is never below the exact norm.
template <class T>
double norm_up(const T* x, int64_t D) {
    return std::sqrt(sum_squares(x, D)) * (1 + static_cast<double>(D + 4) * 0x1p-52);
}

// The scalar double reference for one row of one branch (spec 9.4): z = argmax_j rms(softmax(hv_i g^T / sqrt D) g)
// . hv_j / sqrt D, lowest j on exact ties. hd: [Nv, D] normalised visual rows; g: [Ng, D] guide rows; scratch: at
// least Ng + 2 D doubles.
int reference_row_vote(const double* hd, int Nv, int D, const double* g, int Ng, const float* query_norm, int i,
                       double* scratch) {
    if (Ng == 0) return 0;  // no guidance tokens: every query is zero, all scores tie -> column 0
    const double inv_sqrt_d = 1.0 / std::sqrt(static_cast<double>(D));
    double* a = scratch;
    double* q = a + Ng;
    double* qn = q + D;
    const double* hi = hd + static_cast<size_t>(i) * D;
    double mx = -INFINITY;
    for (int k = 0; k < Ng; ++k) {
        a[k] = dot4(hi, g + static_cast<size_t>(k) * D, D) * inv_sqrt_d;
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
        const double* gk = g + static_cast<size_t>(k) * D;
        for (int d = 0; d < D; ++d) q[d] += p * gk[d];
    }
    rms_rows_double(q, 1, D, query_norm, qn);
    int best = 0;
    double best_score = -INFINITY;
    for (int j = 0; j < Nv; ++j) {
        const double score = dot4(qn, hd + static_cast<size_t>(j) * D, D) * inv_sqrt_d;
        if (score > best_score) {  // strict: the lowest index wins exact ties
            best_score = score;
            best = j;
        }
    }
    return best;
}

const float* weight_or_null(const Tensor& t) { return t.present() ? t.f32() : nullptr; }

// hd = rms(Hv) * w in double, rows [j0, j1) (shared by the fused path and the reference, so a fallback row is the
// reference's).
void normalised_visual_rows(const float* Hv, int j0, int j1, int D, const float* visual_norm, double* hd) {
    for (size_t i = static_cast<size_t>(j0) * D; i < static_cast<size_t>(j1) * D; ++i) hd[i] = Hv[i];
    double* rows = hd + static_cast<size_t>(j0) * D;
    rms_rows_double(rows, j1 - j0, D, visual_norm, rows);  // row-wise, in place is safe
}

}  // namespace

double selector_score_error_bound(const SelectorBoundTerms& t) {
    // docs/selector-bound.md derives each term; the names follow it.
    const double D = static_cast<double>(t.D), n = static_cast<double>(t.n_guide), u = kU32;
    const double u1 = u + gamma_n(D + 8, kU64) * (1 + u);        // H = fl32(hd), hd = h (1 + gamma_{D+8})
    const double hmax = t.hmax / (1 - u1) * (1 + 0x1p-50);       // >= max_j ||h_j|| (exact rows), >= max_j ||H_j||
    const double e2d = std::exp(2 * t.delta) * (1 + 0x1p-50);    // >= e^{2 Delta}
    const double beta = e2d * (1 + 0x1p-40) * (1 + u) * (1 + u) - 1;
    const double rz = e2d * (1 + 0x1p-40) * t.r * (1 + 0x1p-50); // >= sum_k Z p_k ||g_k * w_q||  >= ||Q*||
    const double gs = gamma_n(static_cast<double>(t.scores_depth), u);        // P = G' H^T
    const double gw = gamma_n(static_cast<double>(t.weighted_sum_depth), u);  // s = E P
    const double e32 = hmax * ((1 + u) * (1 + u) * t.r * (gw * (1 + gs) + gs) + (beta + u1) * rz);
    // The double reference's own error in the same units (so a certified vote is also the reference's vote).
    const double beta64 = e2d * (1 + 0x1p-40) * (1 + kU64) * (1 + kU64) - 1;
    const double rho64 = e2d * (beta64 + gamma_n(n + 1, kU64) * (1 + beta64));
    const double e64 = hmax * (rho64 * t.r + (gamma_n(2 * D + 16, kU64) + 3 * kU64) * (1 + rho64) * rz);
    // Gradual underflow: at most 2^-150 absolute per f32 rounding, 2^-1074 per double one.
    const double sd = std::sqrt(D);
    const double t32 = 0x1p-148 * (n + 2) * (D + 2) * (1 + sd) * (1 + hmax) * (1 + t.g_norm_sum);
    const double t64 = 0x1p-1000 * (D + n + 8) * (D + n + 8) * (1 + hmax) * (1 + t.g_abs_max) * (1 + n) * (1 + sd);
    return (e32 + e64 + t32 + t64) * (1 + 0x1p-20);
}

void selector_votes_ref(const float* Hv, int Nv, int D, const float* visual_norm, const SelectorBranch branch[2],
                        std::vector<int> argmax[2]) {
    std::vector<double> hd(static_cast<size_t>(Nv) * D);
    normalised_visual_rows(Hv, 0, Nv, D, visual_norm, hd.data());
    for (int b = 0; b < 2; ++b) {
        const int Ng = branch[b].n;
        std::vector<double> g(branch[b].guide, branch[b].guide + static_cast<size_t>(Ng) * D);
        std::vector<double> scratch(static_cast<size_t>(Ng) + 2 * static_cast<size_t>(D));
        argmax[b].assign(Nv, 0);
        for (int i = 0; i < Nv; ++i)
            argmax[b][i] = reference_row_vote(hd.data(), Nv, D, g.data(), Ng, branch[b].query_norm, i, scratch.data());
    }
}

void selector_votes(const float* Hv, int Nv, int D, const float* visual_norm, const SelectorBranch branch[2],
                    SelectorVotes& out, ThreadPool* pool, const SelectorVoteOptions& opt) {
    const SelectorKernels& K = opt.kernels ? *opt.kernels : selector_kernels();
    const size_t ND = static_cast<size_t>(Nv) * D;
    auto run = [pool](int64_t n, int64_t grain, auto&& fn) {  // grain: indices per claimed chunk
        if (pool)
            pool->parallel_for(n, grain, fn);
        else
            fn(0, n, 0);
    };

    int max_ng = 0;
    for (int b = 0; b < 2; ++b) {
        const int Ng = branch[b].n;
        max_ng = std::max(max_ng, Ng);
        out.gd[b].resize(static_cast<size_t>(Ng) * D);
        out.gq[b].resize(static_cast<size_t>(Ng) * D);
        out.gnorm[b].resize(Ng);
        out.gwnorm[b].resize(Ng);
        out.gqnorm[b].resize(Ng);
        out.gabs[b].resize(Ng);
        out.gh[b].resize(static_cast<size_t>(Ng) * Nv);
        out.argmax[b].assign(Nv, 0);  // rows of a branch without guide rows all vote for column 0 (all scores tie)
        out.fallback[b].assign(Nv, 0);
        out.fallback_rows[b] = 0;
        if (opt.keep_diagnostics) {
            auto& dg = out.diag[b];
            dg.scores.assign(Ng ? ND : 0, 0.f);
            dg.bound.assign(Ng ? Nv : 0, 0.0);
            dg.margin.assign(Ng ? Nv : 0, 0.0);
            dg.scale.assign(Ng ? Nv : 0, 0.0);
        }
    }
    if (Nv == 0 || (branch[0].n == 0 && branch[1].n == 0)) return;

    // 1. One parallel pass over the visual rows [0, Nv) and then both branches' guide rows. Visual rows: hd
    // (double, the reference's), H = fl32(hd) for the scores, and their norms. Guide rows: g in double (logits),
    // G' = fl32(g * w_q) (the product is exact in double, so each element is rounded once), and the norms the
    // bound needs.
    out.hd.resize(ND);
    out.hf.resize(ND);
    out.hnorm.resize(2 * static_cast<size_t>(Nv));
    const int n0 = branch[0].n;
    auto rows = [&](int64_t i0, int64_t i1, int) {
        const int64_t v1 = std::min<int64_t>(i1, Nv);
        if (i0 < v1) normalised_visual_rows(Hv, static_cast<int>(i0), static_cast<int>(v1), D, visual_norm, out.hd.data());
        for (int64_t j = i0; j < v1; ++j) {
            const size_t o = static_cast<size_t>(j) * D;
            for (int d = 0; d < D; ++d) out.hf[o + d] = static_cast<float>(out.hd[o + d]);
            out.hnorm[j] = norm_up(&out.hd[o], D);
            out.hnorm[Nv + j] = norm_up(&out.hf[o], D);
        }
        for (int64_t i = std::max<int64_t>(i0, Nv); i < i1; ++i) {
            const int b = i - Nv < n0 ? 0 : 1;
            const int k = static_cast<int>(i - Nv) - (b ? n0 : 0);
            const size_t o = static_cast<size_t>(k) * D;
            const float* g = branch[b].guide + o;
            const float* w = branch[b].query_norm;
            double* gd = &out.gd[b][o];
            float* gq = &out.gq[b][o];
            double ss = 0, amax = 0;
            for (int d = 0; d < D; ++d) {
                const double gw = static_cast<double>(g[d]) * (w ? w[d] : 1.0f);
                gd[d] = g[d];
                gq[d] = static_cast<float>(gw);
                ss += gw * gw;
                amax = std::max(amax, std::fabs(gd[d]));
            }
            out.gwnorm[b][k] = std::sqrt(ss) * (1 + static_cast<double>(D + 4) * 0x1p-52);
            out.gnorm[b][k] = norm_up(g, D);
            out.gqnorm[b][k] = norm_up(gq, D);
            out.gabs[b][k] = amax;
        }
    };
    run(Nv + branch[0].n + branch[1].n, 8, rows);  // 8 rows a chunk: one row is too little work per claim
    double hmax = 0;
    for (int j = 0; j < Nv; ++j) hmax = std::max(hmax, out.hnorm[Nv + j]);
    double g_norm_max[2] = {0, 0}, g_norm_sum[2] = {0, 0}, g_abs_max[2] = {0, 0};
    for (int b = 0; b < 2; ++b)
        for (int k = 0; k < branch[b].n; ++k) {  // in k order: the sum is the same for every split
            g_norm_max[b] = std::max(g_norm_max[b], out.gnorm[b][k]);
            g_norm_sum[b] += out.gqnorm[b][k];
            g_abs_max[b] = std::max(g_abs_max[b], out.gabs[b][k]);
        }

    // 2. The guide-visual products P_b = G'_b H^T [Ng, Nv] (f32), tiles of 4 guide rows over both branches. A vote
    // score is a softmax-weighted sum of one row of P's columns: s_ij = sum_k e_ik P_kj = (sum_k e_ik G'_k) . H_j,
    // so the guided queries are never formed and the scores cost Ng instead of D products each.
    constexpr int kGuideTile = 4;
    const int tiles0 = (branch[0].n + kGuideTile - 1) / kGuideTile;
    const int tiles = tiles0 + (branch[1].n + kGuideTile - 1) / kGuideTile;
    auto products = [&](int64_t t0, int64_t t1, int) {
        for (int64_t t = t0; t < t1; ++t) {
            const int b = t < tiles0 ? 0 : 1;
            const int k0 = static_cast<int>(t - (b ? tiles0 : 0)) * kGuideTile;
            const int nk = std::min(kGuideTile, branch[b].n - k0);
            K.scores_f32(&out.gq[b][static_cast<size_t>(k0) * D], nk, out.hf.data(), Nv, D,
                         &out.gh[b][static_cast<size_t>(k0) * Nv], Nv);
        }
    };
    run(tiles, 1, products);

    // 3. Fused pass over blocks of rows: logits (double), softmax weights and both branches' scores (s = E P),
    // top-two margins, certification or the double fallback.
    const int n_slots = pool ? pool->size() : 1;
    const size_t dwork = static_cast<size_t>(kRowBlock) * max_ng + max_ng + 2 * static_cast<size_t>(D);
    const size_t fwork = static_cast<size_t>(kRowBlock) * max_ng + 2 * static_cast<size_t>(kRowBlock) * Nv;
    out.work.resize(dwork * n_slots);
    out.fwork.resize(fwork * n_slots);
    const int n_blocks = (Nv + kRowBlock - 1) / kRowBlock;
    const double inv_sqrt_d = 1.0 / std::sqrt(static_cast<double>(D));
    const double logit_gamma = gamma_n(2.0 * D + 16, kU64) * (1 + 0x1p-40);

    auto blocks = [&](int64_t blk0, int64_t blk1, int slot) {
        double* logits = &out.work[dwork * slot];
        double* ref_scratch = logits + static_cast<size_t>(kRowBlock) * max_ng;
        float* weights = &out.fwork[fwork * slot];
        float* S = weights + static_cast<size_t>(kRowBlock) * max_ng;
        struct Query {
            int branch, row;
            double bound, scale;
            bool ok;
        } queries[2 * kRowBlock];
        for (int64_t blk = blk0; blk < blk1; ++blk) {
            const int i0 = static_cast<int>(blk) * kRowBlock, nr = std::min(kRowBlock, Nv - i0);
            int nq = 0;
            for (int b = 0; b < 2; ++b) {
                const int Ng = branch[b].n;
                if (Ng == 0) continue;
                K.dot_f64(&out.hd[static_cast<size_t>(i0) * D], nr, out.gd[b].data(), Ng, D, logits, Ng);
                for (int r = 0; r < nr; ++r) {
                    const double* l = logits + static_cast<size_t>(r) * Ng;
                    float* w = weights + static_cast<size_t>(r) * Ng;
                    double mx = -INFINITY;
                    for (int k = 0; k < Ng; ++k) mx = std::max(mx, l[k]);
                    double R = 0, a_abs_max = 0, z = 0;
                    bool ok = std::isfinite(mx);
                    for (int k = 0; k < Ng; ++k) {
                        const double a = (l[k] - mx) * inv_sqrt_d;
                        const double e = std::exp(a);
                        ok = ok && a >= kMinExponent;
                        a_abs_max = std::max(a_abs_max, std::fabs(a));
                        w[k] = static_cast<float>(e);
                        R += e * out.gwnorm[b][k];
                        z += e;
                    }
                    SelectorBoundTerms t;
                    t.D = D;
                    t.n_guide = Ng;
                    t.scores_depth = K.scores_depth(D);
                    t.weighted_sum_depth = K.weighted_sum_depth(Ng);
                    t.hmax = hmax;
                    t.r = R * (1 + 0x1p-39) * (1 + static_cast<double>(Ng + 2) * 0x1p-52);
                    t.g_norm_sum = g_norm_sum[b];
                    t.g_abs_max = g_abs_max[b];
                    t.delta = inv_sqrt_d * (1 + 0x1p-50) * logit_gamma * out.hnorm[i0 + r] * g_norm_max[b] +
                              0x1p-50 * a_abs_max;
                    queries[nq + r] = {b, i0 + r, selector_score_error_bound(t), z, ok};
                }
                K.weighted_sum_f32(weights, nr, out.gh[b].data(), Ng, Nv, S + static_cast<size_t>(nq) * Nv);
                nq += nr;
            }
            for (int qi = 0; qi < nq; ++qi) {
                const Query& qr = queries[qi];
                const float* s = S + static_cast<size_t>(qi) * Nv;
                int best = 0;
                double best_s = s[0], second = -INFINITY;
                bool finite = std::isfinite(s[0]);
                for (int j = 1; j < Nv; ++j) {
                    finite = finite && std::isfinite(s[j]);
                    if (s[j] > best_s) {  // strict: the lowest index wins f32 ties (a tie is never certified)
                        second = best_s;
                        best_s = s[j];
                        best = j;
                    } else if (s[j] > second) {
                        second = s[j];
                    }
                }
                const double margin = Nv > 1 ? best_s - second : INFINITY;
                const bool certified = Nv == 1 || (qr.ok && finite && std::isfinite(qr.bound) && margin > 2 * qr.bound);
                int vote = best;
                if (!certified) {
                    out.fallback[qr.branch][qr.row] = 1;
                    if (opt.fallback)
                        vote = reference_row_vote(out.hd.data(), Nv, D, out.gd[qr.branch].data(), branch[qr.branch].n,
                                                  branch[qr.branch].query_norm, qr.row, ref_scratch);
                }
                out.argmax[qr.branch][qr.row] = vote;
                if (opt.keep_diagnostics) {
                    auto& dg = out.diag[qr.branch];
                    std::copy(s, s + Nv, dg.scores.begin() + static_cast<size_t>(qr.row) * Nv);
                    dg.bound[qr.row] = qr.bound;
                    dg.margin[qr.row] = margin;
                    dg.scale[qr.row] = qr.scale;
                }
            }
        }
    };
    run(n_blocks, 1, blocks);
    for (int b = 0; b < 2; ++b)
        out.fallback_rows[b] = static_cast<int>(std::count(out.fallback[b].begin(), out.fallback[b].end(), 1));
}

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
    out.lang_guide.resize(static_cast<size_t>(L) * D);
    selector_guide_rows(Hl, L, D, weight_or_null(s.lang_guide_norm), kSelectorEps, out.lang_guide.data());
    SelectorBranch branches[2];
    branches[0] = {out.lang_guide.data(), L, weight_or_null(s.lang_query_norm)};
    branches[1] = {prop_guide, n_prop, weight_or_null(s.prop_query_norm)};
    selector_votes(Hv, Nv, D, weight_or_null(s.visual_norm), branches, out.votes, pool);
    out.lang_argmax = out.votes.argmax[0];
    out.prop_argmax = out.votes.argmax[1];
    out.fallback_rows = out.votes.fallback_rows[0] + out.votes.fallback_rows[1];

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
    std::vector<double>& acc = out.mean_acc;  // per column, summed over j in order; rows read contiguously
    acc.assign(D, 0.0);
    for (int j = 0; j < Nv; ++j) {
        const float* row = Hv + static_cast<size_t>(j) * D;
        for (int d = 0; d < D; ++d) acc[d] += row[d];
    }
    for (int d = 0; d < D; ++d) mean[d] = static_cast<float>(acc[d] / Nv);
    out.ctx.resize(D);
    linear(mean.data(), 1, s.ctx_proj_w, &s.ctx_proj_b, out.ctx.data(), pool);
}

}  // namespace tp
