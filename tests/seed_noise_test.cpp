// The documented `--seed` noise generator (README "run details", runtime/samplers/sampler.h: SplitMix64 words,
// u = (w >> 11) * 2^-53, Box-Muller pairs in double, rounded to float) against known answers computed from that
// definition by an independent implementation (tests/reference/make_noise_golden.py, Python), bit for bit; and the
// CLI's `run --seed N` uses exactly this noise.
#include <cstring>
#include <string>
#include <vector>

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include "formats/npy.h"
#include "runtime/samplers/sampler.h"
#include "tests/test_util.h"

namespace {

using json = nlohmann::json;

json golden() { return json::parse(tp_test::read_file(tp_test::source_dir() + "/tests/data/seed_noise_golden.json")); }

std::vector<uint32_t> bits(const std::vector<float>& v) {
    std::vector<uint32_t> b(v.size());
    std::memcpy(b.data(), v.data(), v.size() * sizeof(float));
    return b;
}

std::vector<uint32_t> golden_bits(const json& c) {
    std::vector<uint32_t> b;
    for (const auto& h : c["f32_bits"]) b.push_back(static_cast<uint32_t>(std::stoul(h.get<std::string>(), nullptr, 16)));
    return b;
}

TEST(SeedNoise, MatchesTheDocumentedGeneratorBitForBit) {
    const json g = golden();
    ASSERT_GE(g["cases"].size(), 5u);
    for (const auto& c : g["cases"]) {
        const uint64_t seed = std::stoull(c["seed"].get<std::string>());
        const int n = c["n"];
        std::vector<float> z(n);
        tp::gaussian_noise(seed, z.data(), n);
        EXPECT_EQ(bits(z), golden_bits(c)) << "seed " << seed << ", n " << n;
    }
}

TEST(SeedNoise, RunSeedUsesTheDocumentedGenerator) {
    const std::string dir = tp_test::temp_dir("seed-noise");
    const std::string ck = dir + "/tiny.safetensors", gguf = dir + "/tiny.gguf";
    auto r = tp_test::run(tp_test::cli() + " synth --config tiny --seed 5 --out '" + ck + "'");
    ASSERT_EQ(r.exit_code, 0) << r.err;
    r = tp_test::run(tp_test::cli() + " convert '" + ck + "' --out '" + gguf + "' --quiet --tokenizer '" +
                     tp_test::source_dir() + "/tests/data/florence2/tokenizer.json'");
    ASSERT_EQ(r.exit_code, 0) << r.err;
    const std::string img = tp_test::source_dir() + "/tests/data/demo/static.png";
    r = tp_test::run(tp_test::cli() + " run '" + gguf + "' --static '" + img + "' --gripper '" + img +
                     "' --instruction x --proprio 0,0,0,0,0,0,0,0,0,0,0,0,0,0,0 --seed 1234 --dump '" + dir + "/dump'");
    ASSERT_EQ(r.exit_code, 0) << r.err;
    std::vector<int64_t> shape;
    const std::vector<float> noise = tp::read_npy_f32(dir + "/dump/noise.npy", &shape);
    EXPECT_EQ(shape, (std::vector<int64_t>{10, 7}));
    int found = 0;
    const json g = golden();  // not `golden()["cases"]` in the loop: that would iterate a destroyed temporary
    for (const auto& c : g["cases"]) {
        if (c["seed"].get<std::string>() != "1234" || c["n"].get<int>() != 70) continue;
        EXPECT_EQ(bits(noise), golden_bits(c));
        ++found;
    }
    EXPECT_EQ(found, 1) << "seed_noise_golden.json has one case with seed 1234, n 70";
}

}  // namespace
