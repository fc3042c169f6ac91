// `thinkproprio bench-shield`: microseconds per 10-step chunk check against generated scenes of N obstacles.
// Two layouts: "near" (every obstacle placed just clear of the path, within a step's bounding box, so each one
// reaches MPR) and "random" (obstacles anywhere in a 1 m workspace, most culled by the bounding boxes).
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <random>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "shield/shield.h"
#include "tools/command.h"

namespace {

namespace sh = tp::shield;
using nlohmann::json;

constexpr int kSteps = 10, kDim = 7;

// The chunk every scene is checked with: a diagonal move with a slow turn, about 0.2 m in 10 steps.
std::vector<float> bench_chunk() {
    std::vector<float> a;
    for (int t = 0; t < kSteps; ++t) a.insert(a.end(), {1.0f, 0.3f, -0.2f, 0.2f, 0.0f, 0.1f, 1.0f});
    return a;
}
const std::vector<double> kProprio = {0, 0, 0.5, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 1};

json random_obstacle(std::mt19937_64& rng, int i, sh::Vec3 at) {
    std::uniform_real_distribution<double> size(0.01, 0.04), angle(-1.5, 1.5);
    const char* types[] = {"box", "sphere", "cylinder", "capsule", "convex_hull"};
    const std::string type = types[i % 5];
    json o = {{"name", "o" + std::to_string(i)}, {"type", type}, {"position", {at.x, at.y, at.z}},
              {"rotation", {angle(rng), angle(rng), angle(rng)}}};
    if (type == "box") o["size"] = {size(rng), size(rng), size(rng)};
    if (type == "sphere") o["radius"] = size(rng);
    if (type == "cylinder" || type == "capsule") o["radius"] = size(rng) / 2;
    if (type == "cylinder") o["height"] = 2 * size(rng);
    if (type == "capsule") o["length"] = 2 * size(rng);
    if (type == "convex_hull") {
        json pts = json::array();
        std::uniform_real_distribution<double> c(-0.02, 0.02);
        for (int k = 0; k < 8; ++k) pts.push_back({c(rng), c(rng), c(rng)});
        o["points"] = pts;
    }
    return o;
}

sh::Scene make_scene(const std::string& layout, int n, const sh::ShieldParams& p, uint64_t seed) {
    std::mt19937_64 rng(seed);
    std::uniform_real_distribution<double> U(-1, 1);
    const std::vector<float> a = bench_chunk();
    const sh::ChunkVerdict path = sh::check_chunk(sh::Scene{}, p, kProprio.data(), 15, a.data(), kSteps, kDim);
    json obstacles = json::array();
    for (int i = 0; static_cast<int>(obstacles.size()) < n; ++i) {
        sh::Vec3 at;
        if (layout == "random") {
            at = {0.5 * U(rng), 0.5 * U(rng), 0.5 + 0.5 * U(rng)};
        } else {
            // Beside a random pose of the path, 5-10 cm from its centre along a random direction.
            const sh::Vec3 c = path.steps[std::uniform_int_distribution<int>(0, kSteps - 1)(rng)].pose.position;
            sh::Vec3 d{U(rng), U(rng), U(rng)};
            at = c + (0.05 + 0.05 * (U(rng) + 1) / 2) * ((1.0 / sh::norm(d)) * d);
        }
        json one = random_obstacle(rng, static_cast<int>(obstacles.size()), at);
        // Keep only obstacles the chunk does not hit (a safe chunk checks every step in full); "near" ones must
        // also reach the narrow phase.
        const sh::Scene s = sh::parse_scene(json{{"obstacles", {one}}}.dump(), "bench");
        const sh::ChunkVerdict v = sh::check_chunk(s, p, kProprio.data(), 15, a.data(), kSteps, kDim);
        if (!v.safe() || (layout == "near" && v.n_narrow_phase == 0)) continue;
        obstacles.push_back(one);
    }
    return sh::parse_scene(json{{"workspace", {{"min", {-1, -1, -0.5}}, {"max", {1, 1, 1.5}}}}, {"obstacles", obstacles}}.dump(),
                           layout + " scene");
}

int bench_shield_main(int argc, char** argv) {
    CLI::App app("Time the safety shield: one 10-step chunk (sphere tool r = 0.05 m, swept checks on) against "
                 "generated scenes of N obstacles (box, sphere, cylinder, capsule, hull in turn).",
                 "thinkproprio bench-shield");
    std::vector<int> counts = {1, 10, 100};
    std::vector<std::string> layouts = {"near", "random"};
    int repeat = 2000, rounds = 5;
    uint64_t seed = 1;
    bool json_out = false;
    app.add_option("--obstacles", counts, "obstacle counts")->delimiter(',')->check(CLI::Range(1, 100000));
    app.add_option("--layout", layouts, "near: every obstacle just clear of the path, within a step's bounding box "
                   "(each reaches MPR); random: anywhere in a 1 m workspace")
        ->delimiter(',')
        ->check(CLI::IsMember({"near", "random"}));
    app.add_option("--repeat", repeat, "chunk checks per timed round")->check(CLI::Range(1, 10000000));
    app.add_option("--rounds", rounds, "timed rounds (the median and the fastest are reported)")->check(CLI::Range(1, 1000));
    app.add_option("--seed", seed, "scene generator seed");
    app.add_flag("--json", json_out, "print one JSON object");
    tp_cli::parse_or_exit(app, argc, argv);

    sh::ShieldParams p;
    const std::vector<float> a = bench_chunk();
    json rows = json::array();
    if (!json_out)
        std::printf("obstacles  layout  narrow-phase tests  us/chunk median  us/chunk min  (%d rounds x %d checks)\n",
                    rounds, repeat);
    for (int n : counts)
        for (const std::string& layout : layouts) {
            const sh::Scene scene = make_scene(layout, n, p, seed);
            sh::ChunkVerdict v;
            for (int i = 0; i < std::max(1, repeat / 10); ++i)  // warm-up
                v = sh::check_chunk(scene, p, kProprio.data(), 15, a.data(), kSteps, kDim);
            std::vector<double> us;
            for (int r = 0; r < rounds; ++r) {
                const auto t0 = std::chrono::steady_clock::now();
                int unsafe = 0;
                for (int i = 0; i < repeat; ++i) {
                    v = sh::check_chunk(scene, p, kProprio.data(), 15, a.data(), kSteps, kDim);
                    unsafe += !v.safe();  // keeps the loop from being optimised away
                }
                const double s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
                if (unsafe) std::fprintf(stderr, "bench-shield: unexpected unsafe verdict\n");
                us.push_back(1e6 * s / repeat);
            }
            std::sort(us.begin(), us.end());
            const double median = us[us.size() / 2], best = us.front();
            rows.push_back({{"obstacles", n}, {"layout", layout}, {"narrow_phase_tests", v.n_narrow_phase},
                            {"us_per_chunk_median", median}, {"us_per_chunk_min", best}});
            if (!json_out)
                std::printf("%9d  %-6s  %18d  %15.2f  %12.2f\n", n, layout.c_str(), v.n_narrow_phase, median, best);
        }
    if (json_out) std::printf("%s\n", json{{"steps", kSteps}, {"rounds", rounds}, {"repeat", repeat}, {"results", rows}}.dump().c_str());
    return 0;
}

tp_cli::Command cmd("bench-shield", "time the safety shield's chunk check against 1 / 10 / 100 obstacles",
                    &bench_shield_main);

}  // namespace
