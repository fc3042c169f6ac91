// The layer check (cmake/check_layers.cmake over the table in cmake/layers.cmake) that the build runs before it
// compiles anything: the checkout passes, and small trees with one kind of wrong include each fail, naming the file,
// the line and the rule.
#include <gtest/gtest.h>

#include <filesystem>

#include "tests/test_util.h"

namespace fs = std::filesystem;
using tp_test::RunResult;

namespace {

RunResult check_layers(const std::string& root) {
    return tp_test::run(std::string("'") + TP_CMAKE_COMMAND + "' -DTP_ROOT='" + root + "' -P '" +
                        tp_test::source_dir() + "/cmake/check_layers.cmake'");
}

// A tree whose files hold the given contents (paths relative to its root).
std::string make_tree(const std::vector<std::pair<std::string, std::string>>& files) {
    std::string root = tp_test::temp_dir("layers");
    for (const auto& [path, text] : files) {
        fs::create_directories(fs::path(root + "/" + path).parent_path());
        tp_test::write_file(root + "/" + path, text);
    }
    return root;
}

// The headers the trees below include.
const std::vector<std::pair<std::string, std::string>> kHeaders = {
    {"base/error.h", ""},      {"formats/gguf.h", ""},  {"kernels/kernels.h", ""}, {"runtime/model.h", ""},
    {"converter/convert.h", ""}, {"include/thinkproprio.h", ""}, {"planner/check.h", ""}};

std::string tree_with(const std::string& path, const std::string& text) {
    auto files = kHeaders;
    files.push_back({path, text});
    return make_tree(files);
}

}  // namespace

TEST(Layers, TheCheckoutFollowsTheTable) {
    RunResult r = check_layers(tp_test::source_dir());
    EXPECT_EQ(r.exit_code, 0) << r.out << r.err;
}

TEST(Layers, AllowedIncludesPass) {
    std::string root = tree_with("runtime/policy.cpp",
                                 "#include \"runtime/model.h\"\n"   // its own folder
                                 "#include \"kernels/kernels.h\"\n" // lower layers
                                 "#include \"formats/gguf.h\"\n"
                                 "  #  include \"base/error.h\"\n"
                                 "#include \"thinkproprio.h\"\n"    // include/, which the runtime may use
                                 "#include <vector>\n"              // system and third-party headers
                                 "#include <opencv2/core.hpp>\n");
    tp_test::write_file(root + "/tools/run.cpp", "#include \"converter/convert.h\"\n");
    RunResult r = check_layers(root);
    EXPECT_EQ(r.exit_code, 0) << r.out << r.err;
}

TEST(Layers, AnUpwardIncludeFailsNamingFileLineAndRule) {
    std::string root = tree_with("kernels/matmul.cpp", "// a kernel\n#include <vector>\n#include \"runtime/model.h\"\n");
    RunResult r = check_layers(root);
    EXPECT_NE(r.exit_code, 0);
    EXPECT_NE(r.err.find("kernels/matmul.cpp:3: error: includes \"runtime/model.h\": kernels/ may use base, formats"),
              std::string::npos)
        << r.err;
}

// CMake reads a file's lines as a list: an unbalanced "[" (as in a comment's "[0, n)") would join the lines up to
// the next "]" into one element and hide the includes among them; a "\" or ";" would join or split lines. Such
// lines before a wrong include change neither the verdict nor its line number.
TEST(Layers, BracketsBackslashesAndSemicolonsHideNoInclude) {
    std::string root = tree_with("kernels/threadpool.cpp",
                                 "// splits [0, n) into chunks; one per worker\\\n"
                                 "#define X(a) \\\n"
                                 "    a;\n"
                                 "#include \"kernels/kernels.h\"\n"
                                 "#include \"runtime/model.h\"\n"
                                 "int v[2] = {1, 2}; // ]\n");
    RunResult r = check_layers(root);
    EXPECT_NE(r.exit_code, 0);
    EXPECT_NE(r.err.find("kernels/threadpool.cpp:5: error: includes \"runtime/model.h\""), std::string::npos) << r.err;
}

TEST(Layers, EveryLayerIsChecked) {
    // One wrong include per folder with a row, each a folder its row does not list.
    const std::vector<std::pair<std::string, std::string>> wrong = {
        {"base/util.h", "formats/gguf.h"},         {"formats/gguf.cpp", "kernels/kernels.h"},
        {"kernels/kernels.h", "runtime/model.h"},  {"runtime/model.cpp", "converter/convert.h"},
        {"converter/convert.cpp", "thinkproprio.h"}, {"examples/predict.c", "runtime/model.h"},
        {"include/thinkproprio.h", "base/error.h"}};
    for (const auto& [file, include] : wrong) {
        std::string root = tree_with(file, "#include \"" + include + "\"\n");
        RunResult r = check_layers(root);
        EXPECT_NE(r.exit_code, 0) << file << " including " << include;
        EXPECT_NE(r.err.find(file + ":1: error: includes \"" + include + "\""), std::string::npos) << r.err;
    }
}

TEST(Layers, AngleBracketsAndDotDotDoNotGetAround) {
    std::string root = tree_with("formats/npy.cpp", "#include <runtime/model.h>\n#include \"../runtime/model.h\"\n");
    RunResult r = check_layers(root);
    EXPECT_NE(r.exit_code, 0);
    EXPECT_NE(r.err.find("formats/npy.cpp:1: error: includes \"runtime/model.h\""), std::string::npos) << r.err;
    EXPECT_NE(r.err.find("formats/npy.cpp:2: error: includes \"../runtime/model.h\": write project includes from the "
                         "repository root"),
              std::string::npos)
        << r.err;
}

TEST(Layers, AFolderWithoutARowIsNamed) {
    std::string root = tree_with("runtime/policy.cpp", "#include \"planner/check.h\"\n");
    RunResult r = check_layers(root);
    EXPECT_NE(r.exit_code, 0);
    EXPECT_NE(r.err.find("runtime/policy.cpp:1: error: includes \"planner/check.h\", but planner/ has no row in "
                         "cmake/layers.cmake"),
              std::string::npos)
        << r.err;
}
