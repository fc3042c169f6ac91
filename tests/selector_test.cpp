// The fused, certified selector (runtime/selector.cpp, kernels/selector_*.cpp, docs/selector-bound.md):
//  - each ISA's selector kernels against plain long-double sums, within the gamma bound of the depth they declare;
//  - the f32 score error bound holds: |s_f32 - s_exact| <= bound for every row and column, s_exact in long double;
//  - the votes equal the scalar double reference on random, rescaled, exact-tie and near-tie inputs, on every ISA,
//    and 1 vs 2 threads give bitwise-identical scores and votes;
//  - near-tie rows take the fallback, and there the f32 votes alone would have been wrong.
//  - the double reference's votes against an independent double computation of spec 9.4 with Eigen (so the reference
//    the f32 path is certified against is itself checked by code that is not ours).
// The golden cases' exact kept sets are checked end to end by policy_golden_test.cpp.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <cstring>
#include <random>
#include <string>
#include <vector>

#include <Eigen/Dense>

#include "kernels/kernels.h"
#include "kernels/selector_kernels.h"
#include "runtime/selector.h"

namespace {

using tp::Isa;
using ld = long double;

std::vector<Isa> supported_isas() {
    std::vector<Isa> v;
    for (int i = 0; i < tp::kIsaCount; ++i) {
        if (tp::isa_supported(Isa(i))) v.push_back(Isa(i));
        else std::printf("ISA %s: not supported by this CPU, its kernels not run\n", tp::isa_name(Isa(i)));
    }
    return v;
}

double gamma_n(double n, double u) { return n * u / (1 - n * u); }

std::vector<float> normal(size_t n, std::mt19937& rng, float scale = 1.0f, float mean = 0.0f) {
    std::normal_distribution<float> nd(mean, scale);
    std::vector<float> v(n);
    for (auto& x : v) x = nd(rng);
    return v;
}

// The selector's inputs: visual tokens, two branches of normalised guide rows, the three norm weights.
struct Case {
    int Nv = 0, D = 0, n[2] = {0, 0};
    std::vector<float> hv, guide[2], w_visual, w_query[2];
    tp::SelectorBranch branches[2];
    const float* visual_norm() const { return w_visual.empty() ? nullptr : w_visual.data(); }
    void bind() {
        for (int b = 0; b < 2; ++b)
            branches[b] = {guide[b].data(), n[b], w_query[b].empty() ? nullptr : w_query[b].data()};
    }
};

Case random_case(int Nv, int D, int n_lang, int n_prop, unsigned seed, float hv_scale = 1.0f, bool weights = true) {
    std::mt19937 rng(seed);
    Case c;
    c.Nv = Nv;
    c.D = D;
    c.n[0] = n_lang;
    c.n[1] = n_prop;
    c.hv = normal(size_t(Nv) * D, rng, hv_scale, 0.1f * hv_scale);
    for (int b = 0; b < 2; ++b) {
        std::vector<float> raw = normal(size_t(c.n[b]) * D, rng);
        c.guide[b].resize(raw.size());
        std::vector<float> gw;
        if (weights) gw = normal(D, rng, 0.3f, 1.0f);
        tp::selector_guide_rows(raw.data(), c.n[b], D, gw.empty() ? nullptr : gw.data(), 1e-6, c.guide[b].data());
        if (weights) c.w_query[b] = normal(D, rng, 0.3f, 1.0f);
    }
    if (weights) c.w_visual = normal(D, rng, 0.3f, 1.0f);
    c.bind();
    return c;
}

// Exact (long double) unscaled scores of one branch: s[i, j] = sum_k exp((l_ik - max_k l_ik) / sqrt D) (g_k * w) . h_j
// with h = rms(Hv) * w_visual and l_ik = h_i . g_k: the quantity the f32 path computes and bounds.
std::vector<ld> exact_scores(const Case& c, int b) {
    const int Nv = c.Nv, D = c.D, Ng = c.n[b];
    std::vector<ld> h(size_t(Nv) * D), gw(size_t(Ng) * D), s(size_t(Nv) * Nv);
    for (int j = 0; j < Nv; ++j) {
        ld ss = 0;
        for (int d = 0; d < D; ++d) ss += ld(c.hv[size_t(j) * D + d]) * c.hv[size_t(j) * D + d];
        const ld inv = 1.0L / std::sqrt(ss / D + 1e-6L);
        for (int d = 0; d < D; ++d)
            h[size_t(j) * D + d] = c.hv[size_t(j) * D + d] * inv * (c.w_visual.empty() ? 1.0L : ld(c.w_visual[d]));
    }
    for (int k = 0; k < Ng; ++k)
        for (int d = 0; d < D; ++d)
            gw[size_t(k) * D + d] = ld(c.guide[b][size_t(k) * D + d]) * (c.w_query[b].empty() ? 1.0L : ld(c.w_query[b][d]));
    std::vector<ld> l(Ng), q(D);
    for (int i = 0; i < Nv; ++i) {
        ld mx = -INFINITY;
        for (int k = 0; k < Ng; ++k) {
            ld acc = 0;
            for (int d = 0; d < D; ++d) acc += h[size_t(i) * D + d] * c.guide[b][size_t(k) * D + d];
            l[k] = acc;
            mx = std::max(mx, acc);
        }
        std::fill(q.begin(), q.end(), 0.0L);
        for (int k = 0; k < Ng; ++k) {
            const ld e = std::exp((l[k] - mx) / std::sqrt(ld(D)));
            for (int d = 0; d < D; ++d) q[d] += e * gw[size_t(k) * D + d];
        }
        for (int j = 0; j < Nv; ++j) {
            ld acc = 0;
            for (int d = 0; d < D; ++d) acc += q[d] * h[size_t(j) * D + d];
            s[size_t(i) * Nv + j] = acc;
        }
    }
    return s;
}

// Runs the fused selector with diagnostics and checks the bound against the exact scores (exact[b] from
// exact_scores, computed once per case); returns the largest error / bound.
double check_bound(const Case& c, const std::vector<ld> exact[2], Isa isa, const std::string& what) {
    tp::SelectorVotes v;
    tp::SelectorVoteOptions opt;
    opt.keep_diagnostics = true;
    opt.kernels = &tp::selector_kernels(isa);
    tp::selector_votes(c.hv.data(), c.Nv, c.D, c.visual_norm(), c.branches, v, nullptr, opt);
    double worst = 0;
    for (int b = 0; b < 2; ++b) {
        if (c.n[b] == 0) continue;
        const std::vector<ld>& s = exact[b];
        for (int i = 0; i < c.Nv; ++i) {
            const double bound = v.diag[b].bound[i];
            EXPECT_TRUE(std::isfinite(bound) && bound > 0) << what << " branch " << b << " row " << i;
            for (int j = 0; j < c.Nv; ++j) {
                const double err = double(std::fabs(ld(v.diag[b].scores[size_t(i) * c.Nv + j]) - s[size_t(i) * c.Nv + j]));
                worst = std::max(worst, err / bound);
                if (!(err <= bound)) {
                    ADD_FAILURE() << what << " (" << tp::isa_name(isa) << ") branch " << b << " row " << i
                                  << " column " << j << ": |error| " << err << " > bound " << bound;
                    return worst;
                }
            }
        }
    }
    return worst;
}

void expect_votes_equal_reference(const Case& c, tp::ThreadPool* pool, const std::string& what,
                                  tp::SelectorVotes* keep = nullptr) {
    std::vector<int> ref[2];
    tp::selector_votes_ref(c.hv.data(), c.Nv, c.D, c.visual_norm(), c.branches, ref);
    for (Isa isa : supported_isas()) {
        tp::SelectorVotes v;
        tp::SelectorVoteOptions opt;
        opt.kernels = &tp::selector_kernels(isa);
        tp::selector_votes(c.hv.data(), c.Nv, c.D, c.visual_norm(), c.branches, v, pool, opt);
        for (int b = 0; b < 2; ++b) EXPECT_EQ(v.argmax[b], ref[b]) << what << " (" << tp::isa_name(isa) << ") branch " << b;
        if (keep && isa == tp::active_isa()) *keep = v;
    }
}

// ---------------------------------------------------------------------------------------------------------------
// Kernels: results within gamma_depth * sum |terms| of the exact sums (a depth that understates its kernel's
// rounding chain fails here on adversarial data: a large term followed by many small ones).

TEST(SelectorKernels, MatchExactSumsWithinTheirDeclaredDepth) {
    std::mt19937 rng(5);
    for (Isa isa : supported_isas()) {
        const tp::SelectorKernels& K = tp::selector_kernels(isa);
        for (int D : {1, 7, 16, 33, 100, 1024}) {
            for (int n : {1, 3, 4, 9, 31}) {
                // adversarial magnitudes: the first element / row dominates, the rest are small
                std::vector<float> a = normal(size_t(n) * D, rng), h = normal(size_t(n) * D, rng);
                for (int r = 0; r < n; ++r) a[size_t(r) * D] *= 4096.0f, h[size_t(r) * D] *= 4096.0f;
                std::vector<float> e = normal(n, rng);
                e[0] = 1e4f;
                // scores
                std::vector<float> s(size_t(n) * n);
                K.scores_f32(a.data(), n, h.data(), n, D, s.data(), n);
                const double gs = gamma_n(double(K.scores_depth(D)), 0x1p-24);
                for (int r = 0; r < n; ++r)
                    for (int j = 0; j < n; ++j) {
                        ld exact = 0, absum = 0;
                        for (int d = 0; d < D; ++d) {
                            exact += ld(a[size_t(r) * D + d]) * h[size_t(j) * D + d];
                            absum += std::fabs(ld(a[size_t(r) * D + d]) * h[size_t(j) * D + d]);
                        }
                        ASSERT_LE(double(std::fabs(s[size_t(r) * n + j] - exact)), gs * double(absum))
                            << tp::isa_name(isa) << " scores D=" << D << " n=" << n;
                    }
                // weighted sums: 5 weight rows (a full tile of 4 and a single one on AVX-512), each row alone too
                const int ne = 5;
                std::vector<float> ew(size_t(ne) * n);
                for (int r = 0; r < ne; ++r)
                    for (int k = 0; k < n; ++k) ew[size_t(r) * n + k] = e[k] * float(r + 1) * (k % 2 ? -1.0f : 1.0f);
                std::vector<float> q(size_t(ne) * D), q1(D);
                K.weighted_sum_f32(ew.data(), ne, h.data(), n, D, q.data());
                const double gw = gamma_n(double(K.weighted_sum_depth(n)), 0x1p-24);
                for (int r = 0; r < ne; ++r) {
                    K.weighted_sum_f32(&ew[size_t(r) * n], 1, h.data(), n, D, q1.data());
                    ASSERT_EQ(std::memcmp(q1.data(), &q[size_t(r) * D], size_t(D) * 4), 0) << tp::isa_name(isa);
                    for (int d = 0; d < D; ++d) {
                        ld exact = 0, absum = 0;
                        for (int k = 0; k < n; ++k) {
                            exact += ld(ew[size_t(r) * n + k]) * h[size_t(k) * D + d];
                            absum += std::fabs(ld(ew[size_t(r) * n + k]) * h[size_t(k) * D + d]);
                        }
                        ASSERT_LE(double(std::fabs(q[size_t(r) * D + d] - exact)), gw * double(absum))
                            << tp::isa_name(isa) << " weighted_sum D=" << D << " n=" << n;
                    }
                }
                // double dot products: within gamma_{D+3} (the bound's assumption for any summation order)
                std::vector<double> ad(a.begin(), a.end()), hd(h.begin(), h.end()), out(size_t(n) * n);
                K.dot_f64(ad.data(), n, hd.data(), n, D, out.data(), n);
                for (int r = 0; r < n; ++r)
                    for (int k = 0; k < n; ++k) {
                        ld exact = 0, absum = 0;
                        for (int d = 0; d < D; ++d) {
                            exact += ld(ad[size_t(r) * D + d]) * hd[size_t(k) * D + d];
                            absum += std::fabs(ld(ad[size_t(r) * D + d]) * hd[size_t(k) * D + d]);
                        }
                        ASSERT_LE(double(std::fabs(out[size_t(r) * n + k] - exact)), gamma_n(D + 3, 0x1p-53) * double(absum))
                            << tp::isa_name(isa) << " dot_f64 D=" << D;
                    }
            }
        }
    }
}

TEST(SelectorKernels, ScoresDependOnlyOnTheirTwoRows) {
    // The same (query, visual row) pair gives the same bits wherever it sits in a tile.
    std::mt19937 rng(9);
    const int D = 100, n = 11;
    std::vector<float> q = normal(size_t(n) * D, rng), h = normal(size_t(n) * D, rng);
    for (Isa isa : supported_isas()) {
        const tp::SelectorKernels& K = tp::selector_kernels(isa);
        std::vector<float> all(size_t(n) * n), one(1);
        K.scores_f32(q.data(), n, h.data(), n, D, all.data(), n);
        for (int r = 0; r < n; ++r)
            for (int j = 0; j < n; ++j) {
                K.scores_f32(q.data() + size_t(r) * D, 1, h.data() + size_t(j) * D, 1, D, one.data(), 1);
                ASSERT_EQ(std::memcmp(&one[0], &all[size_t(r) * n + j], sizeof(float)), 0) << tp::isa_name(isa);
            }
    }
}

// ---------------------------------------------------------------------------------------------------------------
// The bound

TEST(SelectorBound, HoldsOnRandomAndRescaledInputs) {
    struct Shape {
        int Nv, D, nl, np;
    };
    const Shape shapes[] = {{1, 64, 3, 2}, {7, 33, 1, 5}, {34, 64, 37, 15}, {100, 100, 25, 15}, {50, 1024, 31, 15}};
    unsigned seed = 100;
    for (const Shape& sh : shapes)
        for (float scale : {1.0f, 1e-3f, 3e4f}) {
            for (bool weights : {true, false}) {
                const Case c = random_case(sh.Nv, sh.D, sh.nl, sh.np, seed++, scale, weights);
                const std::vector<ld> exact[2] = {exact_scores(c, 0), exact_scores(c, 1)};
                for (Isa isa : supported_isas()) {
                    const double worst = check_bound(c, exact, isa, "Nv=" + std::to_string(sh.Nv) + " D=" + std::to_string(sh.D));
                    if (sh.D == 1024 && scale == 1.0f && weights)
                        std::printf("  D=1024 %s: largest |error| / bound = %.3g\n", tp::isa_name(isa), worst);
                }
            }
        }
}

TEST(SelectorBound, HoldsWhenTheSoftmaxIsNearlyOneHot) {
    // Guide rows parallel to some visual rows: logits up to sqrt(D), softmax weights spanning many decades.
    Case c = random_case(40, 256, 12, 6, 7);
    for (int b = 0; b < 2; ++b)
        for (int k = 0; k < c.n[b]; ++k)
            for (int d = 0; d < c.D; ++d) c.guide[b][size_t(k) * c.D + d] = 3.0f * c.hv[size_t(3 * k) * c.D + d];
    c.bind();
    const std::vector<ld> exact[2] = {exact_scores(c, 0), exact_scores(c, 1)};
    for (Isa isa : supported_isas()) check_bound(c, exact, isa, "one-hot softmax");
    expect_votes_equal_reference(c, nullptr, "one-hot softmax");
}

// ---------------------------------------------------------------------------------------------------------------
// Votes: equal to the double reference; thread counts bitwise equal

TEST(SelectorVotes, EqualTheDoubleReference) {
    unsigned seed = 300;
    for (int Nv : {1, 2, 5, 34, 100})
        for (int D : {16, 64, 130})
            for (int nl : {0, 1, 20}) {
                const Case c = random_case(Nv, D, nl, Nv % 2 ? 15 : 0, seed++);
                expect_votes_equal_reference(c, nullptr, "Nv=" + std::to_string(Nv) + " D=" + std::to_string(D));
            }
}

// Spec 9.4 in double with Eigen's matrix products and row-wise operations: h = rms(Hv) * w_v, p = softmax(h g^T / sqrt D),
// q = rms(p g) * w_q, S = q h^T / sqrt D, z_i = argmax_j S_ij. Rows whose Eigen top-two margin is within a generous
// double error (1e-9 of the row's largest |score|) are near ties, where two double computations may disagree; they are
// counted, not compared.
std::vector<int> eigen_votes(const Case& c, int b, int* near_ties) {
    using MatD = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
    using MapF = Eigen::Map<const Eigen::Matrix<float, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>>;
    const int Nv = c.Nv, D = c.D, Ng = c.n[b];
    auto rms = [D](const MatD& x, const std::vector<float>& w) {
        const Eigen::ArrayXd inv = (x.rowwise().squaredNorm().array() / D + 1e-6).rsqrt();
        MatD y = x.array().colwise() * inv;
        if (!w.empty()) y = y.array().rowwise() * Eigen::Map<const Eigen::RowVectorXf>(w.data(), D).cast<double>().array();
        return y;
    };
    const MatD h = rms(MapF(c.hv.data(), Nv, D).cast<double>(), c.w_visual);
    const MatD g = MapF(c.guide[b].data(), Ng, D).cast<double>();
    MatD logits = h * g.transpose() / std::sqrt(double(D));
    const Eigen::VectorXd mx = logits.rowwise().maxCoeff();
    const MatD e = (logits.colwise() - mx).array().exp();
    const MatD p = e.array().colwise() / e.rowwise().sum().array();
    const MatD q = rms(p * g, c.w_query[b]);
    const MatD S = q * h.transpose() / std::sqrt(double(D));
    std::vector<int> z(Nv);
    *near_ties = 0;
    for (int i = 0; i < Nv; ++i) {
        int best = 0;
        for (int j = 1; j < Nv; ++j)
            if (S(i, j) > S(i, best)) best = j;
        double second = -INFINITY;
        for (int j = 0; j < Nv; ++j)
            if (j != best) second = std::max(second, S(i, j));
        const bool near_tie = Nv > 1 && S(i, best) - second <= 1e-9 * S.row(i).cwiseAbs().maxCoeff();
        *near_ties += near_tie;
        z[i] = near_tie ? -1 : best;  // -1: not compared
    }
    return z;
}

TEST(SelectorVotes, DoubleReferenceMatchesEigen) {
    unsigned seed = 700;
    int compared = 0, skipped = 0;
    for (int Nv : {7, 34, 100})
        for (int D : {33, 256, 1024})
            for (bool weights : {true, false}) {
                const Case c = random_case(Nv, D, 31, 15, seed++, 1.0f, weights);
                std::vector<int> ref[2];
                tp::selector_votes_ref(c.hv.data(), c.Nv, c.D, c.visual_norm(), c.branches, ref);
                tp::SelectorVotes fused;
                tp::selector_votes(c.hv.data(), c.Nv, c.D, c.visual_norm(), c.branches, fused, nullptr);
                for (int b = 0; b < 2; ++b) {
                    int near = 0;
                    const std::vector<int> z = eigen_votes(c, b, &near);
                    skipped += near;
                    for (int i = 0; i < Nv; ++i) {
                        if (z[i] < 0) continue;
                        ++compared;
                        EXPECT_EQ(ref[b][i], z[i]) << "Nv=" << Nv << " D=" << D << " branch " << b << " row " << i;
                        EXPECT_EQ(fused.argmax[b][i], z[i]) << "fused, Nv=" << Nv << " D=" << D << " branch " << b;
                    }
                }
            }
    std::printf("  %d votes equal to Eigen's double computation, %d near ties not compared\n", compared, skipped);
    EXPECT_GT(compared, 20 * skipped);
}

TEST(SelectorVotes, OneAndTwoThreadsBitwiseEqual) {
    const Case c = random_case(100, 256, 30, 15, 41);
    tp::ThreadPool one(1), two(2);
    tp::SelectorVotes a, b;
    tp::SelectorVoteOptions opt;
    opt.keep_diagnostics = true;
    tp::selector_votes(c.hv.data(), c.Nv, c.D, c.visual_norm(), c.branches, a, &one, opt);
    tp::selector_votes(c.hv.data(), c.Nv, c.D, c.visual_norm(), c.branches, b, &two, opt);
    for (int br = 0; br < 2; ++br) {
        EXPECT_EQ(a.argmax[br], b.argmax[br]);
        EXPECT_EQ(a.fallback[br], b.fallback[br]);
        ASSERT_EQ(a.diag[br].scores.size(), b.diag[br].scores.size());
        EXPECT_EQ(std::memcmp(a.diag[br].scores.data(), b.diag[br].scores.data(), a.diag[br].scores.size() * 4), 0);
        EXPECT_EQ(std::memcmp(a.diag[br].bound.data(), b.diag[br].bound.data(), a.diag[br].bound.size() * 8), 0);
    }
}

TEST(SelectorVotes, ExactTiesTakeTheFallbackAndTheLowestIndex) {
    // Visual rows 10..19 are copies of row 3 (bitwise): every row voting for that token has an f32 margin of 0.
    Case c = random_case(30, 64, 8, 15, 77);
    for (int j = 10; j < 20; ++j) std::copy_n(&c.hv[3 * 64], 64, &c.hv[size_t(j) * 64]);
    // Make the copies the best candidate of every row: guide rows along row 3.
    for (int b = 0; b < 2; ++b)
        for (int k = 0; k < c.n[b]; ++k)
            for (int d = 0; d < 64; ++d) c.guide[b][size_t(k) * 64 + d] = c.hv[3 * 64 + d];
    c.w_visual.clear();
    c.w_query[0].clear();
    c.w_query[1].clear();
    c.bind();
    tp::SelectorVotes v;
    expect_votes_equal_reference(c, nullptr, "exact ties", &v);
    for (int b = 0; b < 2; ++b)
        for (int i = 0; i < c.Nv; ++i) {
            EXPECT_EQ(v.argmax[b][i], 3) << "branch " << b << " row " << i;
            EXPECT_EQ(v.fallback[b][i], 1) << "branch " << b << " row " << i;
        }
}

TEST(SelectorVotes, NearTiesTakeTheFallbackWhereF32AloneIsWrong) {
    // Every visual token is one prototype plus noise far below f32's score resolution (relative 1e-7 per element):
    // all top-two margins are near ties. The fused votes must still equal the reference, every such row must be
    // recomputed, and keeping the raw f32 votes must be wrong on some rows (else this case would prove nothing).
    const int Nv = 100, D = 1024;
    Case c = random_case(Nv, D, 30, 15, 2024);
    std::mt19937 rng(11);
    const std::vector<float> proto = normal(D, rng);
    std::normal_distribution<float> tiny(0.0f, 1e-7f);
    for (int j = 0; j < Nv; ++j)
        for (int d = 0; d < D; ++d) c.hv[size_t(j) * D + d] = proto[d] * (1.0f + tiny(rng));
    c.bind();
    tp::ThreadPool pool(2);
    tp::SelectorVotes v;
    expect_votes_equal_reference(c, &pool, "near ties", &v);
    std::vector<int> ref[2];
    tp::selector_votes_ref(c.hv.data(), c.Nv, c.D, c.visual_norm(), c.branches, ref);
    int wrong_without_fallback = 0;
    for (Isa isa : supported_isas()) {
        tp::SelectorVotes raw;
        tp::SelectorVoteOptions opt;
        opt.fallback = false;
        opt.kernels = &tp::selector_kernels(isa);
        tp::selector_votes(c.hv.data(), c.Nv, c.D, c.visual_norm(), c.branches, raw, &pool, opt);
        int wrong = 0, uncertified = 0;
        for (int b = 0; b < 2; ++b)
            for (int i = 0; i < Nv; ++i) {
                wrong += raw.argmax[b][i] != ref[b][i];
                uncertified += raw.fallback[b][i];
                // a certified f32 vote is the reference's (the theorem this whole scheme rests on)
                if (!raw.fallback[b][i]) {
                    EXPECT_EQ(raw.argmax[b][i], ref[b][i]) << tp::isa_name(isa);
                }
            }
        std::printf("  %s: %d of %d rows not certified, %d raw f32 votes differ from the reference\n",
                    tp::isa_name(isa), uncertified, 2 * Nv, wrong);
        EXPECT_GT(uncertified, Nv);
        wrong_without_fallback += wrong;
    }
    EXPECT_GT(wrong_without_fallback, 0);
    EXPECT_GT(v.fallback_rows[0] + v.fallback_rows[1], Nv);
}

TEST(SelectorVotes, WellSeparatedRowsAreMostlyCertified) {
    // The bound is useful, not just valid: on random full-width inputs few rows need the double fallback.
    const Case c = random_case(100, 1024, 31, 15, 99);
    for (Isa isa : supported_isas()) {
        tp::SelectorVotes v;
        tp::SelectorVoteOptions opt;
        opt.kernels = &tp::selector_kernels(isa);
        tp::selector_votes(c.hv.data(), c.Nv, c.D, c.visual_norm(), c.branches, v, nullptr, opt);
        const int fb = v.fallback_rows[0] + v.fallback_rows[1];
        std::printf("  %s: %d of 200 rows recomputed in double\n", tp::isa_name(isa), fb);
        EXPECT_LE(fb, 20) << tp::isa_name(isa);
    }
}

}  // namespace
