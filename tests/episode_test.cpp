// The episode-folder reader (analysis/episode.h, docs/episodes.md): the shipped episodes read, and every documented
// error names the file and the line.
#include <filesystem>

#include <gtest/gtest.h>
#include <opencv2/imgcodecs.hpp>

#include "analysis/episode.h"
#include "base/error.h"
#include "tests/test_util.h"

namespace fs = std::filesystem;

namespace {

std::string shipped_episodes() { return tp_test::source_dir() + "/tests/data/episodes"; }  // committed

void write_png(const std::string& path, int width, int height, int seed) {
    cv::Mat m(height, width, CV_8UC3);
    for (int y = 0; y < height; ++y)
        for (int x = 0; x < width; ++x) m.at<cv::Vec3b>(y, x) = cv::Vec3b((x * 7 + seed) & 255, (y * 5) & 255, seed * 40 & 255);
    ASSERT_TRUE(cv::imwrite(path, m)) << path;
}

// A valid 3-step episode with 4-value states and 16 px frames.
std::string make_episode(const std::string& tag, int n_steps = 3) {
    const std::string dir = tp_test::temp_dir(tag);
    fs::create_directories(dir + "/static");
    fs::create_directories(dir + "/gripper");
    tp_test::write_file(dir + "/instruction.txt", "push the red block to the left\n");
    std::string proprio;
    for (int s = 0; s < n_steps; ++s) {
        proprio += std::to_string(0.1 * s) + ",-0.5,+2,3e-2\n";
        char name[32];
        std::snprintf(name, sizeof name, "/%06d.png", s);
        write_png(dir + "/static" + name, 16, 16, s);
        write_png(dir + "/gripper" + name, 16, 16, s + 3);
    }
    tp_test::write_file(dir + "/proprio.txt", proprio);
    return dir;
}

// read_episode(dir) must throw a tp::Error whose text contains every one of `parts`.
void expect_episode_error(const std::string& dir, const std::vector<std::string>& parts) {
    try {
        tp::read_episode(dir);
        ADD_FAILURE() << "read_episode(" << dir << ") did not fail";
    } catch (const tp::Error& e) {
        for (const auto& p : parts) EXPECT_NE(std::string(e.what()).find(p), std::string::npos) << e.what() << "\n  lacks: " << p;
    }
}

TEST(Episode, ReadsAValidFolder) {
    const std::string dir = make_episode("ep-valid");
    tp_test::write_file(dir + "/static/.DS_Store", "x");  // hidden files are ignored
    tp::Episode ep = tp::read_episode(dir);
    EXPECT_EQ(ep.n_steps(), 3);
    EXPECT_EQ(ep.proprio_dim(), 4);
    EXPECT_FALSE(ep.instruction_per_step);
    ASSERT_EQ(ep.instructions.size(), 3u);
    for (const auto& i : ep.instructions) EXPECT_EQ(i, "push the red block to the left");
    EXPECT_EQ(ep.proprio[2], (std::vector<double>{0.2, -0.5, 2.0, 0.03}));
    EXPECT_EQ(ep.static_frames[1], dir + "/static/000001.png");
    EXPECT_EQ(ep.image_size_static, 16);
    EXPECT_EQ(ep.image_size_gripper, 16);
    EXPECT_EQ(ep.name, fs::path(dir).filename().string());
    tp::EpisodeFrame f = tp::load_episode_frame(ep, 2);
    EXPECT_EQ(f.static_view.width, 16);
    EXPECT_EQ(f.gripper_view.height, 16);
    EXPECT_EQ(tp::episode_step_seed(0, 7), 7u);
    EXPECT_EQ(tp::episode_step_seed(1000, 7), 1007u);
}

TEST(Episode, InstructionPerStepAndCrlf) {
    const std::string dir = make_episode("ep-per-step");
    tp_test::write_file(dir + "/instruction.txt", "go left\r\ngo right\r\n\r\n");  // the third instruction is empty
    tp_test::write_file(dir + "/proprio.txt", "1,2,3,4\r\n5,6,7,8\r\n9,10,11,12");  // no final newline
    tp::Episode ep = tp::read_episode(dir);
    EXPECT_TRUE(ep.instruction_per_step);
    EXPECT_EQ(ep.instructions, (std::vector<std::string>{"go left", "go right", ""}));
    EXPECT_EQ(ep.proprio[2], (std::vector<double>{9, 10, 11, 12}));
}

TEST(Episode, EmptyInstructionFileIsTheEmptyInstruction) {
    const std::string dir = make_episode("ep-empty-instr");
    tp_test::write_file(dir + "/instruction.txt", "");
    tp::Episode ep = tp::read_episode(dir);
    EXPECT_EQ(ep.instructions, (std::vector<std::string>{"", "", ""}));
}

TEST(Episode, MissingFrameNamesFileAndStep) {
    const std::string dir = make_episode("ep-missing");
    fs::remove(dir + "/gripper/000001.png");
    expect_episode_error(dir, {dir + "/gripper/000001.png", "missing frame for step 1", "proprio.txt line 2"});
}

TEST(Episode, ExtraFrameNamesFile) {
    const std::string dir = make_episode("ep-extra");
    write_png(dir + "/static/000003.png", 16, 16, 0);
    expect_episode_error(dir, {dir + "/static/000003.png", "extra frame for step 3", "has 3 lines"});
}

TEST(Episode, DuplicateFrameAndNonFrameFile) {
    std::string dir = make_episode("ep-dup");
    write_png(dir + "/static/1.png", 16, 16, 0);
    expect_episode_error(dir, {"a second frame for step 1"});
    dir = make_episode("ep-notframe");
    tp_test::write_file(dir + "/gripper/notes.txt", "x");
    expect_episode_error(dir, {dir + "/gripper/notes.txt", "not a frame"});
}

TEST(Episode, BadProprioLinesNameFileAndLine) {
    const std::string dir = make_episode("ep-bad-line");
    const std::string p = dir + "/proprio.txt";
    tp_test::write_file(p, "1,2,3,4\n1,2,x,4\n1,2,3,4\n");
    expect_episode_error(dir, {p + ":2:", "index 2", "'x'"});
    tp_test::write_file(p, "1,2,3,4\n1,2,3\n1,2,3,4\n");
    expect_episode_error(dir, {p + ":2:", "3 values, but line 1 has 4"});
    tp_test::write_file(p, "1,2,3,4\n1,2,3,4\n1,nan,3,4\n");
    expect_episode_error(dir, {p + ":3:", "not finite"});
    tp_test::write_file(p, "1,2,3,4\n\n1,2,3,4\n");
    expect_episode_error(dir, {p + ":2:", "empty line"});
    tp_test::write_file(p, "1,2,,4\n1,2,3,4\n1,2,3,4\n");
    expect_episode_error(dir, {p + ":1:", "index 2"});
    tp_test::write_file(p, "");
    expect_episode_error(dir, {p, "empty"});
    fs::remove(p);
    expect_episode_error(dir, {p, "cannot open"});
}

TEST(Episode, InstructionLineCountMismatch) {
    const std::string dir = make_episode("ep-instr-count");
    tp_test::write_file(dir + "/instruction.txt", "a\nb\n");
    expect_episode_error(dir, {dir + "/instruction.txt", "2 lines; expected 1", "or 3"});
}

TEST(Episode, NonSquareOrUnreadableImageNamesFile) {
    std::string dir = make_episode("ep-nonsquare");
    write_png(dir + "/gripper/000002.png", 16, 12, 0);
    expect_episode_error(dir, {dir + "/gripper/000002.png", "16 x 12", "step 2", "not square"});
    // Without the up-front check the frame is still refused when it is loaded.
    tp::EpisodeReadOptions opt;
    opt.check_images = false;
    tp::Episode ep = tp::read_episode(dir, opt);
    EXPECT_THROW(tp::load_episode_frame(ep, 2), tp::Error);
    dir = make_episode("ep-corrupt");
    tp_test::write_file(dir + "/static/000000.png", "not a png");
    expect_episode_error(dir, {dir + "/static/000000.png", "cannot read image"});
}

TEST(Episode, MissingFolderOrViewFolder) {
    expect_episode_error(tp_test::source_dir() + "/no-such-episode", {"no-such-episode", "not an episode folder"});
    const std::string dir = make_episode("ep-noview");
    fs::remove_all(dir + "/gripper");
    expect_episode_error(dir, {dir + "/gripper", "missing folder"});
}

TEST(Episode, ShippedEpisodes) {
    const std::string root = shipped_episodes();
    struct Expect {
        const char* name;
        const char* instruction;
        int steps;
    };
    for (const Expect& e : {Expect{"toy-5001", "push the red block to the left", 34},
                            Expect{"toy-5002", "push the blue block to the right", 34},
                            Expect{"toy-5003", "move to the pink block", 28}}) {
        tp::Episode ep = tp::read_episode(root + "/" + e.name);
        EXPECT_EQ(ep.name, e.name);
        EXPECT_EQ(ep.n_steps(), e.steps) << e.name;
        EXPECT_EQ(ep.proprio_dim(), 15) << e.name;
        EXPECT_EQ(ep.instructions[0], e.instruction);
        EXPECT_EQ(ep.image_size_static, 224);
        EXPECT_EQ(ep.image_size_gripper, 224);
    }
}

}  // namespace
