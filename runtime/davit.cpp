// DaViT forward pass, top to bottom: patch conv -> (spatial block, channel block) x depth, for each stage.
#include "runtime/davit.h"

#include <algorithm>
#include <cmath>
#include <cstring>

#include "base/error.h"
#include "kernels/vecops.h"

namespace tp {

namespace {

// The row-wise and elementwise work between the products (layer norms, GELU, residual adds, im2col) spread over
// the pool: fn(begin, end) over chunks of rows of about kChunkValues values each. The chunks depend only on the
// shape, and every row's arithmetic is independent of them, so the results do not depend on the thread count.
constexpr int64_t kChunkValues = 1 << 15;

void parallel_rows(ThreadPool* pool, int64_t rows, int64_t width, FunctionRef<void(int64_t, int64_t)> fn) {
    const int64_t grain = std::max<int64_t>(1, kChunkValues / std::max<int64_t>(1, width));
    if (!pool || pool->size() == 1 || rows <= grain) {
        fn(0, rows);
        return;
    }
    pool->parallel_for(rows, grain, [&](int64_t b, int64_t e, int) { fn(b, e); });
}

void layer_norm_parallel(const float* x, float* y, int64_t rows, int64_t dim, const Tensor& w, const Tensor& b,
                         double eps, ThreadPool* pool) {
    const float *wp = w.f32(), *bp = b.f32();
    parallel_rows(pool, rows, dim, [&](int64_t r0, int64_t r1) {
        layer_norm_to(x + r0 * dim, y + r0 * dim, r1 - r0, dim, wp, bp, eps);
    });
}

// x += branch over rows x dim values
void add_parallel(float* x, const float* branch, int64_t rows, int64_t dim, ThreadPool* pool) {
    parallel_rows(pool, rows, dim,
                  [&](int64_t r0, int64_t r1) { add_inplace(x + r0 * dim, branch + r0 * dim, (r1 - r0) * dim); });
}

}  // namespace

void patch_embed(const float* x, int B, bool x_is_chw, int H, int W, int Cin, const Tensor& weight,
                 const Tensor& bias, int k, int stride, int pad, std::vector<float>& col, float* y, ThreadPool* pool) {
    const int Ho = (H + 2 * pad - k) / stride + 1, Wo = (W + 2 * pad - k) / stride + 1;
    const int K = Cin * k * k;
    const size_t in_size = static_cast<size_t>(Cin) * H * W;
    col.resize(static_cast<size_t>(B) * Ho * Wo * K);
    // Column order (ci, ky, kx) matches the PyTorch weight layout [Cout, Cin, k, k] flattened; one product for all
    // B images. Output rows (image, oy) in parallel.
    parallel_rows(pool, static_cast<int64_t>(B) * Ho, static_cast<int64_t>(Wo) * K, [&](int64_t r0, int64_t r1) {
        for (int64_t r = r0; r < r1; ++r) {
            const int img = static_cast<int>(r / Ho), oy = static_cast<int>(r % Ho);
            const float* xi = x + img * in_size;
            for (int ox = 0; ox < Wo; ++ox) {
                float* c = &col[((static_cast<size_t>(img) * Ho + oy) * Wo + ox) * K];
                for (int ci = 0; ci < Cin; ++ci) {
                    for (int ky = 0; ky < k; ++ky) {
                        const int iy = oy * stride - pad + ky;
                        for (int kx = 0; kx < k; ++kx) {
                            const int ix = ox * stride - pad + kx;
                            float v = 0.0f;
                            if (iy >= 0 && iy < H && ix >= 0 && ix < W)
                                v = x_is_chw ? xi[(static_cast<size_t>(ci) * H + iy) * W + ix]
                                             : xi[(static_cast<size_t>(iy) * W + ix) * Cin + ci];
                            c[(ci * k + ky) * k + kx] = v;
                        }
                    }
                }
            }
        }
    });
    linear(col.data(), static_cast<int64_t>(B) * Ho * Wo, weight, &bias, y, pool);
}

void depthwise_conv3x3(const float* x, int H, int W, int C, const float* w, const float* b, float* y) {
    dwconv3x3(x, H, W, C, w, b, y);
}

namespace {

// x += dwconv3x3(x), for each of the B images (one task per image)
void dwconv_residual(float* x, int B, int H, int W, int C, const Tensor& w, const Tensor& b,
                     std::vector<float>& branch, ThreadPool* pool) {
    const size_t n = static_cast<size_t>(H) * W * C;
    branch.resize(n * B);
    auto task = [&](int64_t i0, int64_t i1, int) {
        for (int64_t img = i0; img < i1; ++img) {
            depthwise_conv3x3(x + img * n, H, W, C, w.f32(), b.f32(), branch.data() + img * n);
            add_inplace(x + img * n, branch.data() + img * n, static_cast<int64_t>(n));
        }
    };
    if (pool && B > 1)
        pool->parallel_for(B, task);
    else
        task(0, B, 0);
}

// x += WindowAttention(LN(x)): zero padding to multiples of the window AFTER the norm, no mask (spec 1.2).
void window_attention_residual(float* x, int B, int H, int W, int C, int heads, int ws, const DavitSubBlock& b,
                               DavitScratch& s, ThreadPool* pool, double eps) {
    const int Hp = (H + ws - 1) / ws * ws, Wp = (W + ws - 1) / ws * ws;
    const int nwx = Wp / ws, nw = (Hp / ws) * nwx, N = ws * ws, hd = C / heads;
    const int64_t per_image = static_cast<int64_t>(H) * W, n_tok = per_image * B;
    // qkv of the real tokens only. A padded token is exactly zero after the norm, so its qkv row is the bias: the
    // padding is never materialised (at 224 px it would be 3x the real tokens in stage 2).
    s.normed.resize(static_cast<size_t>(n_tok) * C);
    layer_norm_parallel(x, s.normed.data(), n_tok, C, b.attn_norm_w, b.attn_norm_b, eps, pool);
    s.qkv_or_mlp_hidden.resize(static_cast<size_t>(n_tok) * 3 * C);
    linear(s.normed.data(), n_tok, b.attn_qkv_w, &b.attn_qkv_b, s.qkv_or_mlp_hidden.data(), pool);
    const float* pad_row = b.attn_qkv_b.f32();
    const float scale = 1.0f / std::sqrt(static_cast<float>(hd));
    const int n_tasks = B * nw * heads;
    const int n_workers = pool ? pool->size() : 1;
    // Per task (image, window, head): S = Q K^T over all N window positions as keys (padding included, unmasked, as
    // Florence does), queries only for real tokens; O = P V. The matmul kernel runs without the pool: the tasks
    // are spread over the workers. Per worker: scores N x N, q / k / out N x hd, v^T hd x N, token indices.
    const size_t per_worker = static_cast<size_t>(N) * N + 4 * static_cast<size_t>(N) * hd + N;
    const size_t mm_bytes = std::max(matmul_serial_scratch_bytes(N, WeightRef{GGMLType::F32, nullptr, N, hd}),
                                     matmul_serial_scratch_bytes(N, WeightRef{GGMLType::F32, nullptr, hd, N}));
    const size_t ws_stride = size_workspaces(s.attn_workspace, n_workers, per_worker, mm_bytes);
    auto task = [&](int64_t begin, int64_t end, int worker) {
        float* scores = workspace(s.attn_workspace, ws_stride, worker);
        void* mm = workspace_matmul_scratch(scores, per_worker);
        float* qbuf = scores + static_cast<size_t>(N) * N;
        float* kbuf = qbuf + static_cast<size_t>(N) * hd;
        float* vt = kbuf + static_cast<size_t>(N) * hd;
        float* obuf = vt + static_cast<size_t>(N) * hd;
        int* real = reinterpret_cast<int*>(obuf + static_cast<size_t>(N) * hd);
        for (int64_t t = begin; t < end; ++t) {
            const int img = static_cast<int>(t / (static_cast<int64_t>(nw) * heads));
            const int wi = static_cast<int>((t / heads) % nw), hh = static_cast<int>(t % heads);
            const int y0 = (wi / nwx) * ws, x0 = (wi % nwx) * ws;
            const int64_t first = img * per_image;  // the image's first token row
            int n_real = 0;
            for (int i = 0; i < N; ++i) {  // window positions in row-major order
                const int h = y0 + i / ws, w = x0 + i % ws;
                const bool inside = h < H && w < W;
                const float* row =
                    inside ? &s.qkv_or_mlp_hidden[(first + static_cast<size_t>(h) * W + w) * 3 * C] : pad_row;
                for (int d = 0; d < hd; ++d) {
                    kbuf[i * hd + d] = row[C + hh * hd + d];
                    vt[static_cast<size_t>(d) * N + i] = row[2 * C + hh * hd + d];
                }
                if (inside) {
                    for (int d = 0; d < hd; ++d) qbuf[n_real * hd + d] = row[hh * hd + d] * scale;
                    real[n_real++] = static_cast<int>(first + h * W + w);
                }
            }
            matmul_serial(qbuf, n_real, hd, WeightRef{GGMLType::F32, kbuf, N, hd}, nullptr, scores, N, mm);
            for (int i = 0; i < n_real; ++i) softmax_row(scores + static_cast<size_t>(i) * N, N);
            matmul_serial(scores, n_real, N, WeightRef{GGMLType::F32, vt, hd, N}, nullptr, obuf, hd, mm);
            // s.normed (the normalised tokens) was consumed by qkv: reuse it for the head outputs, in grid order.
            for (int r = 0; r < n_real; ++r)
                std::memcpy(&s.normed[static_cast<size_t>(real[r]) * C + hh * hd], obuf + static_cast<size_t>(r) * hd,
                            sizeof(float) * hd);
        }
    };
    if (pool)
        pool->parallel_for(n_tasks, task);
    else
        task(0, n_tasks, 0);
    s.branch.resize(static_cast<size_t>(n_tok) * C);
    linear(s.normed.data(), n_tok, b.attn_out_w, &b.attn_out_b, s.branch.data(), pool);
    add_parallel(x, s.branch.data(), n_tok, C, pool);
}

// x += ChannelAttention(LN(x)): per group, a (C/G x C/G) attention over channels, q scaled by N^-0.5 (spec 1.2).
void channel_attention_residual(float* x, int B, int n_tok, int C, int groups, const DavitSubBlock& b,
                                DavitScratch& s, ThreadPool* pool, double eps) {
    const int cg = C / groups;
    const int64_t rows = static_cast<int64_t>(B) * n_tok;
    s.normed.resize(static_cast<size_t>(rows) * C);
    layer_norm_parallel(x, s.normed.data(), rows, C, b.attn_norm_w, b.attn_norm_b, eps, pool);
    s.qkv_or_mlp_hidden.resize(static_cast<size_t>(rows) * 3 * C);
    linear(s.normed.data(), rows, b.attn_qkv_w, &b.attn_qkv_b, s.qkv_or_mlp_hidden.data(), pool);
    const float scale = 1.0f / std::sqrt(static_cast<float>(n_tok));
    const int n_workers = pool ? pool->size() : 1;
    // Per group, through the matmul kernel: A = (q^T scale) (k^T)^T [cg x cg], softmax over rows, out = v A^T.
    // Per worker: q^T and k^T (cg x N each) and A.
    const size_t per_worker = 2 * static_cast<size_t>(cg) * n_tok + static_cast<size_t>(cg) * cg;
    const size_t mm_bytes = std::max(matmul_serial_scratch_bytes(cg, WeightRef{GGMLType::F32, nullptr, cg, n_tok}),
                                     matmul_serial_scratch_bytes(n_tok, WeightRef{GGMLType::F32, nullptr, cg, cg}));
    const size_t ws_stride = size_workspaces(s.attn_workspace, n_workers, per_worker, mm_bytes);
    auto task = [&](int64_t begin, int64_t end, int worker) {
        float* qt = workspace(s.attn_workspace, ws_stride, worker);
        void* mm = workspace_matmul_scratch(qt, per_worker);
        float* kt = qt + static_cast<size_t>(cg) * n_tok;
        float* A = kt + static_cast<size_t>(cg) * n_tok;
        for (int64_t task_index = begin; task_index < end; ++task_index) {
            const int64_t img = task_index / groups, g = task_index % groups;
            const float* qkv = &s.qkv_or_mlp_hidden[static_cast<size_t>(img) * n_tok * 3 * C];
            float* out = &s.normed[static_cast<size_t>(img) * n_tok * C];
            for (int n = 0; n < n_tok; ++n) {
                const float* row = qkv + static_cast<size_t>(n) * 3 * C + g * cg;
                for (int a = 0; a < cg; ++a) {
                    qt[static_cast<size_t>(a) * n_tok + n] = row[a] * scale;
                    kt[static_cast<size_t>(a) * n_tok + n] = row[C + a];
                }
            }
            matmul_serial(qt, cg, n_tok, WeightRef{GGMLType::F32, kt, cg, n_tok}, nullptr, A, cg, mm);
            for (int a = 0; a < cg; ++a) softmax_row(A + a * cg, cg);
            // out[n][a] = sum_c v[n][c] A[a][c]: v read in place (row stride 3C), written into s.normed (consumed)
            matmul_serial(qkv + 2 * C + g * cg, n_tok, 3 * C, WeightRef{GGMLType::F32, A, cg, cg}, nullptr, out + g * cg,
                          C, mm);
        }
    };
    if (pool)
        pool->parallel_for(static_cast<int64_t>(B) * groups, task);
    else
        task(0, static_cast<int64_t>(B) * groups, 0);
    s.branch.resize(static_cast<size_t>(rows) * C);
    linear(s.normed.data(), rows, b.attn_out_w, &b.attn_out_b, s.branch.data(), pool);
    add_parallel(x, s.branch.data(), rows, C, pool);
}

// x += fc2(GELU(fc1(LN(x))))
void mlp_residual(float* x, int64_t n_tok, int C, const DavitSubBlock& b, DavitScratch& s, ThreadPool* pool, double eps) {
    const int hidden = static_cast<int>(b.ffn_up_w.shape[0]);
    s.normed.resize(static_cast<size_t>(n_tok) * C);
    layer_norm_parallel(x, s.normed.data(), n_tok, C, b.ffn_norm_w, b.ffn_norm_b, eps, pool);
    std::vector<float>& h = s.qkv_or_mlp_hidden;  // the attention's qkv is consumed: its buffer holds fc1's output
    h.resize(static_cast<size_t>(n_tok) * hidden);
    linear(s.normed.data(), n_tok, b.ffn_up_w, &b.ffn_up_b, h.data(), pool);
    parallel_rows(pool, n_tok, hidden, [&](int64_t r0, int64_t r1) { gelu_erf(h.data() + r0 * hidden, (r1 - r0) * hidden); });
    s.branch.resize(static_cast<size_t>(n_tok) * C);
    linear(h.data(), n_tok, b.ffn_down_w, &b.ffn_down_b, s.branch.data(), pool);
    add_parallel(x, s.branch.data(), n_tok, C, pool);
}

}  // namespace

int davit_grid_size(const ModelConfig& c, int size) {
    int h = size;
    for (int st = 0; st < c.n_stages(); ++st) {
        h = (h + 2 * c.patch_padding[st] - c.patch_size[st]) / c.patch_stride[st] + 1;  // as davit_forward's Ho
        if (h <= 0) return 0;
    }
    return h;
}

void davit_forward(const Model& m, const float* pixels, int B, int H, int W, DavitScratch& s, ThreadPool* pool,
                   std::vector<float>& out, int& out_h, int& out_w) {
    const ModelConfig& c = m.config();
    const double eps = c.eps_ln;
    int h = H, w = W, cin = 3;
    for (int st = 0; st < c.n_stages(); ++st) {
        const DavitStage& S = m.vision.stages[st];
        const int C = c.davit_dims[st];
        const int k = c.patch_size[st], stride = c.patch_stride[st], pad = c.patch_padding[st];
        const float* in = pixels;
        if (st > 0) {
            // tokens (B * h * w, cin); the pre-norm applies before the conv when patch_prenorm
            if (c.patch_prenorm[st])
                layer_norm_parallel(s.tokens.data(), s.tokens.data(), static_cast<int64_t>(B) * h * w, cin, S.norm_w,
                                    S.norm_b, eps, pool);
            s.prev_tokens.swap(s.tokens);
            in = s.prev_tokens.data();
        } else if (c.patch_prenorm[st]) {
            fail(m.path(), ": patch_prenorm on stage 0 (an image input) is not supported");
        }
        const int Ho = (h + 2 * pad - k) / stride + 1, Wo = (w + 2 * pad - k) / stride + 1;
        if (Ho <= 0 || Wo <= 0) fail("image of ", H, "x", W, " px is too small for DaViT stage ", st);
        s.tokens.resize(static_cast<size_t>(B) * Ho * Wo * C);
        patch_embed(in, B, st == 0, h, w, cin, S.conv_w, S.conv_b, k, stride, pad, s.col, s.tokens.data(), pool);
        h = Ho;
        w = Wo;
        const int64_t rows = static_cast<int64_t>(B) * h * w;
        if (!c.patch_prenorm[st])
            layer_norm_parallel(s.tokens.data(), s.tokens.data(), rows, C, S.norm_w, S.norm_b, eps, pool);
        for (int j = 0; j < c.davit_depths[st]; ++j) {
            const DavitSubBlock& sp = S.spatial[j];
            dwconv_residual(s.tokens.data(), B, h, w, C, sp.dw1_w, sp.dw1_b, s.branch, pool);
            window_attention_residual(s.tokens.data(), B, h, w, C, c.davit_heads[st], c.window_size, sp, s, pool, eps);
            dwconv_residual(s.tokens.data(), B, h, w, C, sp.dw2_w, sp.dw2_b, s.branch, pool);
            mlp_residual(s.tokens.data(), rows, C, sp, s, pool, eps);
            const DavitSubBlock& ch = S.channel[j];
            dwconv_residual(s.tokens.data(), B, h, w, C, ch.dw1_w, ch.dw1_b, s.branch, pool);
            channel_attention_residual(s.tokens.data(), B, h * w, C, c.davit_groups[st], ch, s, pool, eps);
            dwconv_residual(s.tokens.data(), B, h, w, C, ch.dw2_w, ch.dw2_b, s.branch, pool);
            mlp_residual(s.tokens.data(), rows, C, ch, s, pool, eps);
        }
        cin = C;
    }
    out.assign(s.tokens.begin(), s.tokens.begin() + static_cast<size_t>(B) * h * w * cin);
    out_h = h;
    out_w = w;
}

}  // namespace tp
