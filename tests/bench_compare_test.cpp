// The benchmark tools: `thinkproprio peaks` measures every kernel the CPU has; `make bench-compare`
// (scripts/bench_compare.py) runs on the tiny model with every peer missing (forced: no torch python, no npm
// install), prints a line per skipped peer, and reports our four formats with their work, peaks, RSS and accuracy;
// the stage work counts weight bytes in the file's storage types. The peers themselves (PyTorch, ONNX Runtime) run in
// `make bench-compare`; tests/policy_test.cpp's BenchCli test times the PyTorch reference when torch is present.
#include <cmath>
#include <cstdint>
#include <vector>
#include <string>

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include "kernels/kernels.h"
#include "kernels/peak.h"
#include "tests/test_util.h"

namespace {

TEST(Peaks, MeasuresEveryKernelTheCpuHas) {
    auto r = tp_test::run(tp_test::cli() + " peaks --threads 1,2 --seconds 0.01 --repeats 1 --read-mib 16 --json");
    ASSERT_EQ(r.exit_code, 0) << r.err;
    const auto j = nlohmann::json::parse(r.out);
    ASSERT_EQ(j["results"].size(), 2u);
    const tp::CpuFeatures& f = tp::cpu_features();
    const bool z = tp::isa_supported(tp::Isa::AVX512), y = tp::isa_supported(tp::Isa::AVX2);
    for (const auto& row : j["results"]) {
        EXPECT_EQ(row["f32_fma_gflops"].get<double>() > 0, y || z) << row.dump();
        EXPECT_EQ(row["bf16_dot_gflops"].get<double>() > 0, z && f.avx512bf16) << row.dump();
        EXPECT_EQ(row["int8_dot_gops"].get<double>() > 0, y || z) << row.dump();
        EXPECT_EQ(row["read_gbps"].get<double>() > 0, y || z) << row.dump();
    }
    auto bad = tp_test::run(tp_test::cli() + " peaks --threads 0");
    EXPECT_EQ(bad.exit_code, 2);
    EXPECT_NE(bad.err.find("--threads"), std::string::npos) << bad.err;
}

// Each peak loop against a scalar model of the same recurrence: a loop that skipped iterations, or ran fewer chains or
// lanes than kernels/peak.h's operation counts assume, fails. Integer loops exactly; f32 within rounding.
TEST(Peaks, LoopsComputeTheirStatedRecurrence) {
    const int64_t n = 1000;
    const tp::CpuFeatures& f = tp::cpu_features();
    bool ran = false;
    if (tp::isa_supported(tp::Isa::AVX512) && f.avx512vnni) {  // per lane and iteration: += 4 x (3 x -2)
        int64_t want = 0;
        for (int i = 0; i < 12; ++i) want += 16 * (i - 24 * n);
        EXPECT_EQ(tp::kern::peak_loop_int8_avx512vnni(n), static_cast<int32_t>(want));
        ran = true;
    }
    if (tp::isa_supported(tp::Isa::AVX512) && f.avx512bf16) {  // per lane and iteration: += 2 x 2^-10 x 2^-10, exact
        float want = 0;
        for (int i = 0; i < 12; ++i) want += 16 * (1.0f + 0.01f * i + static_cast<float>(n) * 0x1p-19f);
        EXPECT_NEAR(tp::kern::peak_loop_bf16_avx512bf16(n), want, 1e-4 * want);
        ran = true;
    }
    auto fma_chain = [&](int lanes) {  // x = fma(x, 0.999999, 1e-6), 12 chains
        double want = 0;
        for (int i = 0; i < 12; ++i) {
            float x = 1.0f + 0.01f * i;
            for (int64_t it = 0; it < n; ++it) x = std::fma(x, 0.999999f, 1e-6f);
            want += lanes * static_cast<double>(x);
        }
        return want;
    };
    if (tp::isa_supported(tp::Isa::AVX512)) {
        const double want = fma_chain(16);
        EXPECT_NEAR(tp::kern::peak_loop_f32_avx512(n), want, 1e-5 * want);
        ran = true;
    }
    if (tp::isa_supported(tp::Isa::AVX2)) {
        const double want = fma_chain(8);
        EXPECT_NEAR(tp::kern::peak_loop_f32_avx2(n), want, 1e-5 * want);
        // int8 idiom: per 32-bit lane holding v (bytes b0..b3, unsigned), += sum_j b_j x -2
        int64_t want8 = 0;
        for (int i = 0; i < 12; ++i) {
            uint32_t v = static_cast<uint32_t>(i);
            for (int64_t it = 0; it < n; ++it) {
                int32_t add = 0;
                for (int j = 0; j < 4; ++j) add += static_cast<int32_t>((v >> (8 * j)) & 0xff) * -2;
                v = static_cast<uint32_t>(static_cast<int32_t>(v) + add);
            }
            want8 += 8 * static_cast<int64_t>(static_cast<int32_t>(v));
        }
        EXPECT_EQ(tp::kern::peak_loop_int8_avx2(n), static_cast<int32_t>(want8));
        ran = true;
    }
    // Read loops: the sum of the buffer's 64-bit words (mod 2^64), every byte read once.
    std::vector<uint64_t> buf(4096 / 8);
    uint64_t want = 0;
    for (size_t i = 0; i < buf.size(); ++i) want += buf[i] = 0x9E3779B97F4A7C15ull * (i + 1);
    const auto* bytes = reinterpret_cast<const uint8_t*>(buf.data());
    if (tp::isa_supported(tp::Isa::AVX512)) {
        EXPECT_EQ(tp::kern::peak_read_avx512(bytes, 4096), want);
    }
    if (tp::isa_supported(tp::Isa::AVX2)) {
        EXPECT_EQ(tp::kern::peak_read_avx2(bytes, 4096), want);
    }
    // A CPU feature, not a package install-deps.sh could add: a skip (one line) even under CI.
    if (!ran)
        GTEST_SKIP() << tp_test::skip_line("the AVX2 / AVX-512 peak loops",
                                           "this CPU has neither AVX2 nor AVX-512 (peaks reports 0)");
}

TEST(BenchCompare, RunsOnTheTinyModelAndSkipsMissingPeers) {
    if (tp_test::run("python3 -c 'import json'").exit_code != 0)
        TP_SKIP_TEST("scripts/bench_compare.py (make bench-compare)", "python3 not found (install-deps.sh installs it)");
    const std::string dir = tp_test::temp_dir("bench-compare");
    const std::string cmd = "python3 '" + tp_test::source_dir() + "/scripts/bench_compare.py' --build '" + TP_BINARY_DIR +
                            "' --config tiny --model-dir '" + dir + "' --steps 1 --warmup 0 --accuracy 3 --quick " +
                            "--torch-python /nonexistent/python3 --no-npm-install --json '" + dir + "/out.json'";
    auto r = tp_test::run(cmd);
    ASSERT_EQ(r.exit_code, 0) << r.out << r.err;
    for (const char* peer : {"skipped PyTorch fp32", "skipped PyTorch bf16", "skipped ONNX Runtime fp32"})
        EXPECT_NE(r.out.find(peer), std::string::npos) << peer << "\n" << r.out;
    EXPECT_NE(r.out.find("| thinkproprio q4_0 |"), std::string::npos) << r.out;
    const auto j = nlohmann::json::parse(tp_test::read_file(dir + "/out.json"));
    EXPECT_TRUE(j["results"]["peers"].empty());
    EXPECT_EQ(j["results"]["skipped"].size(), 3u);
    for (const char* f : {"f32", "bf16", "q8_0", "q4_0"}) {
        const auto& o = j["results"]["ours"][f];
        for (const char* s : {"vision", "selector", "encoder", "action", "total"})
            EXPECT_GT(o["median_ms"][s].get<double>(), 0.0) << f << " " << s;
        EXPECT_GT(o["kept"].get<int>(), 0) << f;
        EXPECT_GT(o["peak_rss_mib"].get<double>(), 10.0) << f;
    }
    EXPECT_GT(j["work"]["vision"]["flop"].get<double>(), 1e8);
    EXPECT_GT(j["peaks"]["results"][0]["read_gbps"].get<double>(), 0.0);
    if (j["accuracy"].is_null()) {
        EXPECT_NE(r.out.find("skipped the accuracy table"), std::string::npos) << r.out;
    } else {
        EXPECT_EQ(j["accuracy"]["f32"]["max_abs"].get<double>(), 0.0);  // f32 against itself
        EXPECT_EQ(j["accuracy"]["f32"]["kept_changed"].get<int>(), 0);
        EXPECT_EQ(j["accuracy"]["q4_0"]["observations"].get<int>(), 3);
        EXPECT_GT(j["accuracy"]["q4_0"]["max_abs"].get<double>(), 0.0);  // a 4-bit model differs
    }

    // Stage work: weight bytes in the storage type (f32: 4 bytes a value; q8_0: 34 bytes per 32 values).
    auto bench = [&](const std::string& fmt) {
        auto b = tp_test::run(tp_test::cli() + " bench '" + dir + "/tiny-" + fmt + ".gguf' --threads 1 --steps 1 --warmup 0 --json");
        EXPECT_EQ(b.exit_code, 0) << b.err;
        return nlohmann::json::parse(b.out)["work"];
    };
    const auto wf = bench("f32"), wq = bench("q8_0");
    for (const char* s : {"vision", "encoder", "action"})
        EXPECT_EQ(wf[s]["weight_bytes"].get<double>(), wf[s]["weight_bytes_f32"].get<double>()) << s;
    EXPECT_EQ(wf["vision"]["flop"].get<double>(), wq["vision"]["flop"].get<double>());  // (kept tokens may differ)
    EXPECT_NEAR(wq["action_per_step_bytes"].get<double>() / wq["action_per_step_bytes_f32"].get<double>(), 34.0 / 128, 0.01);
    EXPECT_EQ(wq["action_streamed_bytes"].get<double>(),
              wq["action_once_bytes"].get<double>() + 4 * wq["action_per_step_bytes"].get<double>());
}

}  // namespace
