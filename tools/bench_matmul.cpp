// `thinkproprio bench-matmul`: one matrix product shape, timed through the runtime's kernels (kernels/kernels.h
// matmul, weights pre-packed as at model load), for kernel A/B comparisons and the roofline paragraph. The action
// head multiplies 10 rows by weights that come from DRAM once per use, so by default the weights cycle through
// distinct copies filling --working-set-mib (larger than the caches); --hot reuses one matrix (cache-resident).
// Reports the median over --repeat products: microseconds, GB/s of weight bytes and GFLOP/s.
#include <algorithm>
#include <chrono>
#include <cstdio>
#include <memory>
#include <stdexcept>
#include <random>
#include <string>
#include <vector>

#include "formats/ggml_types.h"
#include "kernels/kernels.h"
#include "tools/command.h"

namespace {

using Clock = std::chrono::steady_clock;

int bench_matmul_main(int argc, char** argv) {
    CLI::App app("Time one matrix product shape through the runtime's kernels (pre-packed weights): GB/s and GFLOP/s.",
                 "thinkproprio bench-matmul");
    std::string type_name = "q8_0";
    int64_t M = 10, N = 2816, K = 1024;
    int threads = 2, repeat = 200, working_set_mib = 512;
    bool hot = false;
    app.add_option("--type", type_name, "weight type: f32, f16, bf16, q8_0, q4_0 (default q8_0)");
    app.add_option("--m", M, "rows of x (default 10: the action head)")->check(CLI::Range(int64_t(1), int64_t(1) << 20));
    app.add_option("--n", N, "output columns = weight rows (default 2816)")->check(CLI::Range(int64_t(1), int64_t(1) << 20));
    app.add_option("--k", K, "depth (default 1024)")->check(CLI::Range(int64_t(1), int64_t(1) << 20));
    app.add_option("--threads", threads, "threads (default 2)")->check(CLI::Range(1, 256));
    app.add_option("--repeat", repeat, "timed products (default 200)")->check(CLI::Range(1, 10000000));
    app.add_option("--working-set-mib", working_set_mib,
                   "weights cycle through distinct copies filling this many MiB (default 512)")
        ->check(CLI::Range(1, 65536));
    app.add_flag("--hot", hot, "reuse one weight matrix (cache-resident) instead");
    tp_cli::parse_or_exit(app, argc, argv);

    tp::GGMLType type = tp::GGMLType::F32;
    try {
        type = tp::ggml_type_from_name(type_name);
    } catch (const std::exception&) {
    }
    if (tp::ggml_type_name(type) != type_name ||
        (type != tp::GGMLType::F32 && type != tp::GGMLType::F16 && type != tp::GGMLType::BF16 &&
         type != tp::GGMLType::Q8_0 && type != tp::GGMLType::Q4_0)) {
        std::fprintf(stderr, "%s: --type %s: expected f32, f16, bf16, q8_0 or q4_0\n", app.get_name().c_str(),
                     type_name.c_str());
        return 2;
    }
    const int64_t block = (type == tp::GGMLType::Q8_0 || type == tp::GGMLType::Q4_0) ? 32 : 1;
    if (K % block != 0) {
        std::fprintf(stderr, "%s: --k %lld: %s needs a multiple of %lld\n", app.get_name().c_str(),
                     static_cast<long long>(K), type_name.c_str(), static_cast<long long>(block));
        return 2;
    }
    const size_t row_bytes = tp::ggml_row_size(type, K), bytes = row_bytes * size_t(N);
    const int copies = hot ? 1 : int(std::max<size_t>(1, (size_t(working_set_mib) << 20) / bytes));

    std::mt19937 rng(1);
    std::normal_distribution<float> dist(0.0f, 0.05f);
    std::vector<float> x(size_t(M * K)), wf(size_t(N * K)), y(size_t(M * N));
    for (float& v : x) v = dist(rng) * 20.0f;
    std::vector<uint8_t> raw(bytes);
    std::vector<std::unique_ptr<tp::PackedWeights>> packed;
    tp::ThreadPool pool(threads);
    for (int c = 0; c < copies; ++c) {
        for (float& v : wf) v = dist(rng);
        for (int64_t n = 0; n < N; ++n) tp::quantize_row_ref(type, wf.data() + n * K, raw.data() + size_t(n) * row_bytes, K);
        packed.push_back(tp::pack_weights(tp::WeightRef{type, raw.data(), N, K}, &pool));
    }
    std::vector<std::vector<uint8_t>> f16_rows;  // f16 is not pre-packed: keep each copy's rows
    if (!packed[0]) {
        f16_rows.resize(size_t(copies), raw);
    }
    auto weight = [&](int i) {
        const int c = i % copies;
        tp::WeightRef w{type, f16_rows.empty() ? raw.data() : f16_rows[size_t(c)].data(), N, K};
        w.packed = packed[size_t(c)].get();
        return w;
    };
    for (int i = 0; i < std::min(copies, 20); ++i) tp::matmul(x.data(), M, K, weight(i), nullptr, y.data(), N, &pool);
    std::vector<double> us;
    us.reserve(size_t(repeat));
    for (int i = 0; i < repeat; ++i) {
        const tp::WeightRef w = weight(i);
        const auto t0 = Clock::now();
        tp::matmul(x.data(), M, K, w, nullptr, y.data(), N, &pool);
        us.push_back(std::chrono::duration<double, std::micro>(Clock::now() - t0).count());
    }
    std::sort(us.begin(), us.end());
    const double med = us[us.size() / 2];
    std::printf("matmul %s M=%lld N=%lld K=%lld, %s, kernels %s, threads %d: %.1f MB of weights per product, %s\n",
                type_name.c_str(), static_cast<long long>(M), static_cast<long long>(N), static_cast<long long>(K),
                packed[0] ? "pre-packed" : "rows (not pre-packed)", tp::isa_name(tp::active_isa()), threads,
                double(bytes) * 1e-6,
                hot ? "one matrix (hot)" : (std::to_string(copies) + " copies cycled (cold)").c_str());
    std::printf("median %.1f us (min %.1f) over %d products: %.1f GB/s of weights, %.1f GFLOP/s\n", med, us.front(),
                repeat, double(bytes) / med * 1e-3, 2.0 * double(M) * double(N) * double(K) / med * 1e-3);
    return 0;
}

const tp_cli::Command kCommand("bench-matmul", "time one matmul shape through the kernels (microbenchmark, GB/s)",
                               bench_matmul_main);

}  // namespace
