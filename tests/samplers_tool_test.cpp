// `thinkproprio samplers`: the table, the CSV (parses, one row per sweep spec plus the reference), the JSON, the
// PNG plot (decodes at 1200 x 800), episodes, and argument errors.
#include <cmath>
#include <filesystem>
#include <sstream>

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>

#include "tests/test_util.h"
#include "tests/tiny_fixture.h"

namespace {

struct ToolInputs {
    std::string dir, base;  // base: the command up to the sweep options
};

const ToolInputs& inputs() {
    static ToolInputs t = [] {
        ToolInputs x;
        x.dir = tp_test::temp_dir("samplers-tool");
        const auto a = tp_test::pattern_image(224, 41), b = tp_test::pattern_image(224, 42);
        cv::Mat sa(224, 224, CV_8UC3, const_cast<uint8_t*>(a.data())), sb(224, 224, CV_8UC3, const_cast<uint8_t*>(b.data()));
        cv::imwrite(x.dir + "/static.png", sa);
        cv::imwrite(x.dir + "/gripper.png", sb);
        x.base = tp_test::cli() + " samplers '" + tp_test::tiny_models().gguf + "' --static '" + x.dir +
                 "/static.png' --gripper '" + x.dir + "/gripper.png' --instruction 'open the drawer' " +
                 "--proprio=0.1,0,0,0,0,0,0,0,0,0,0,0,0,0,-0.2 --seed 9 ";
        return x;
    }();
    return t;
}

const char* kSweep = "euler:1,euler:4,heun:2,midpoint:2,rk4:4,cvode-adams:1e-3,arkode-fixed:ZONNEVELD_5_3_4:2";

std::vector<std::string> split(const std::string& s, char sep) {
    std::vector<std::string> out;
    std::stringstream ss(s);
    std::string item;
    while (std::getline(ss, item, sep)) out.push_back(item);
    return out;
}

TEST(SamplersTool, TableCsvJsonAndPlot) {
    const ToolInputs& in = inputs();
    const std::string csv = in.dir + "/sweep.csv", png = in.dir + "/sweep.png";
    const std::string args = "--reference rk4:64 --sweep " + std::string(kSweep) + " --csv '" + csv + "' --plot '" + png + "'";
    auto r = tp_test::run(in.base + args + " --json");
    ASSERT_EQ(r.exit_code, 0) << r.err;
    auto j = nlohmann::json::parse(r.out);
    EXPECT_EQ(j["observations"], 1);
    EXPECT_EQ(j["reference"]["sampler"], "rk4:64");
    EXPECT_EQ(j["reference"]["nfe"].get<double>(), 256.0);
    EXPECT_EQ(j["reference"]["max_abs_preclamp"].get<double>(), 0.0);
    const std::vector<std::string> specs = split(kSweep, ',');
    ASSERT_EQ(j["rows"].size(), specs.size());
    for (size_t i = 0; i < specs.size(); ++i) {
        const auto& row = j["rows"][i];
        EXPECT_EQ(row["sampler"], specs[i] == "cvode-adams:1e-3" ? "cvode-adams:0.001:1e-5" : specs[i]);
        for (const char* k : {"nfe", "ms", "ms_per_nfe", "steps", "failed_steps", "max_abs_preclamp",
                              "mean_abs_preclamp", "max_abs_clamped", "mean_abs_clamped", "differs_1e-3"})
            EXPECT_TRUE(row.contains(k)) << k;
        EXPECT_GT(row["max_abs_preclamp"].get<double>(), 0.0) << specs[i];
        EXPECT_LE(row["mean_abs_preclamp"].get<double>(), row["max_abs_preclamp"].get<double>());
        EXPECT_LE(row["max_abs_clamped"].get<double>(), row["max_abs_preclamp"].get<double>() + 1e-12)
            << "clamping can only bring two chunks closer";
    }
    EXPECT_EQ(j["rows"][0]["nfe"].get<double>(), 1.0);
    EXPECT_EQ(j["rows"][1]["nfe"].get<double>(), 4.0);
    EXPECT_EQ(j["rows"][4]["nfe"].get<double>(), 16.0);
    EXPECT_EQ(j["rows"][6]["nfe"].get<double>(), 11.0);  // 5 stages x 2 steps + ARKStep's initial evaluation
    EXPECT_LT(j["rows"][4]["max_abs_preclamp"].get<double>(), j["rows"][0]["max_abs_preclamp"].get<double>())
        << "rk4:4 closer to the reference than euler:1";

    // CSV: a header and one parseable row per sampler (reference first), the same numbers as the JSON
    const std::vector<std::string> lines = split(tp_test::read_file(csv), '\n');
    ASSERT_EQ(lines.size(), specs.size() + 2);
    const std::vector<std::string> header = split(lines[0], ',');
    ASSERT_EQ(header.size(), 12u);
    EXPECT_EQ(header[0], "sampler");
    EXPECT_EQ(split(lines[1], ',')[0], "rk4:64");
    for (size_t i = 2; i < lines.size(); ++i) {
        const std::vector<std::string> f = split(lines[i], ',');
        ASSERT_EQ(f.size(), header.size()) << lines[i];
        EXPECT_EQ(f[0], j["rows"][i - 2]["sampler"].get<std::string>());
        for (size_t k = 1; k < f.size(); ++k) {
            char* end = nullptr;
            const double v = std::strtod(f[k].c_str(), &end);
            EXPECT_TRUE(*end == '\0' && std::isfinite(v)) << header[k] << " = '" << f[k] << "'";
        }
        EXPECT_NEAR(std::strtod(f[6].c_str(), nullptr), j["rows"][i - 2]["max_abs_preclamp"].get<double>(),
                    1e-6 * j["rows"][i - 2]["max_abs_preclamp"].get<double>());
    }

    // the plot decodes at the stated size and is not blank
    cv::Mat img = cv::imread(png, cv::IMREAD_COLOR);
    ASSERT_FALSE(img.empty()) << png;
    EXPECT_EQ(img.cols, 1200);
    EXPECT_EQ(img.rows, 800);
    cv::Scalar mean = cv::mean(img);
    EXPECT_LT(mean[0], 254.0) << "something is drawn";

    // the table form names every sampler
    auto t = tp_test::run(in.base + "--reference rk4:64 --sweep " + std::string(kSweep));
    ASSERT_EQ(t.exit_code, 0) << t.err;
    for (const auto& s : specs) EXPECT_NE(t.out.find(s.substr(0, s.find(':'))), std::string::npos) << s;
    EXPECT_NE(t.out.find("max pre"), std::string::npos) << t.out;
}

TEST(SamplersTool, EpisodeGivesOneObservationPerStep) {
    // a 3-step episode folder in the documented layout (docs/episodes.md)
    const std::string ep = tp_test::temp_dir("samplers-episode") + "/toy";
    std::filesystem::create_directories(ep + "/static");
    std::filesystem::create_directories(ep + "/gripper");
    tp_test::write_file(ep + "/instruction.txt", "push the red block to the left\n");
    std::string proprio;
    for (int s = 0; s < 3; ++s) {
        for (int k = 0; k < 15; ++k) proprio += (k ? "," : "") + std::to_string(0.05 * s - 0.01 * k);
        proprio += "\n";
        const auto a = tp_test::pattern_image(224, 50 + s), b = tp_test::pattern_image(224, 60 + s);
        char name[32];
        std::snprintf(name, sizeof name, "/%06d.png", s);
        cv::imwrite(ep + "/static" + name, cv::Mat(224, 224, CV_8UC3, const_cast<uint8_t*>(a.data())));
        cv::imwrite(ep + "/gripper" + name, cv::Mat(224, 224, CV_8UC3, const_cast<uint8_t*>(b.data())));
    }
    tp_test::write_file(ep + "/proprio.txt", proprio);
    auto r = tp_test::run(tp_test::cli() + " samplers '" + tp_test::tiny_models().gguf + "' --episode '" + ep +
                          "' --seed 4 --reference rk4:32 --sweep euler:4,rk4:2 --json");
    ASSERT_EQ(r.exit_code, 0) << r.err;
    auto j = nlohmann::json::parse(r.out);
    EXPECT_EQ(j["observations"], 3);
    EXPECT_EQ(j["rows"][0]["nfe"].get<double>(), 4.0);
    EXPECT_LE(j["rows"][0]["differs_1e-3"].get<int>(), 3);
    // images or proprio on top of --episode are an argument error
    auto both = tp_test::run(tp_test::cli() + " samplers '" + tp_test::tiny_models().gguf + "' --episode '" + ep +
                             "' --static '" + inputs().dir + "/static.png'");
    EXPECT_EQ(both.exit_code, 2);
    EXPECT_NE(both.err.find("--episode"), std::string::npos) << both.err;
}

TEST(SamplersTool, BadSpecsAndMissingInputsAreArgumentErrors) {
    const ToolInputs& in = inputs();
    auto bad = tp_test::run(in.base + "--sweep euler:4,rk5:2");
    EXPECT_EQ(bad.exit_code, 2);
    EXPECT_NE(bad.err.find("--sweep"), std::string::npos) << bad.err;
    EXPECT_NE(bad.err.find("'rk5:2'"), std::string::npos) << bad.err;
    auto badref = tp_test::run(in.base + "--reference cvode-bdf:-1");
    EXPECT_EQ(badref.exit_code, 2);
    EXPECT_NE(badref.err.find("--reference"), std::string::npos) << badref.err;
    auto none = tp_test::run(tp_test::cli() + " samplers '" + tp_test::tiny_models().gguf + "'");
    EXPECT_EQ(none.exit_code, 2);
    EXPECT_NE(none.err.find("--episode"), std::string::npos) << none.err;
}

}  // namespace
