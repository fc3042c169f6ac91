// libthinkproprio as a user gets it: what the shared library exports and needs, and an installed prefix (header,
// both libraries, CLI, CMake package, pkg-config) consumed by examples/ built out of tree with CMake (shared and
// static) and with a plain pkg-config line, whose actions must equal the installed CLI's bitwise.
#include <cstdio>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <regex>
#include <set>
#include <sstream>

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include "tests/test_util.h"

namespace fs = std::filesystem;

namespace {

std::string q(const std::string& s) { return "'" + s + "'"; }

// The function names include/thinkproprio.h declares.
std::set<std::string> declared_functions() {
    const std::string header = tp_test::read_file(tp_test::source_dir() + "/include/thinkproprio.h");
    std::set<std::string> names;
    const std::regex decl(R"(\b(tp_[a-z0-9_]+)\s*\()");
    for (auto it = std::sregex_iterator(header.begin(), header.end(), decl); it != std::sregex_iterator(); ++it)
        names.insert((*it)[1]);
    return names;
}

TEST(SharedLibrary, ExportsExactlyTheFunctionsOfTheHeader) {
    auto r = tp_test::run("nm -D --defined-only " + q(TP_SHARED_LIBRARY));
    ASSERT_EQ(r.exit_code, 0) << r.err;
    std::set<std::string> exported;
    std::istringstream lines(r.out);
    for (std::string line; std::getline(lines, line);) {
        std::istringstream fields(line);
        std::string addr, type, name;
        fields >> addr >> type >> name;
        if (name.empty()) name = type;  // (a line without an address)
        exported.insert(name);
        EXPECT_EQ(name.rfind("tp_", 0), 0u) << "exported symbol outside the C API: " << line;
    }
    const std::set<std::string> declared = declared_functions();
    EXPECT_GE(declared.size(), 15u);
    for (const auto& d : declared) EXPECT_TRUE(exported.count(d)) << d << " is declared but not exported";
    for (const auto& e : exported) EXPECT_TRUE(declared.count(e)) << e << " is exported but not in the header";
}

TEST(SharedLibrary, SonameCarriesTheAbiVersionAndNoImageCodecIsNeeded) {
    auto r = tp_test::run("readelf -d " + q(TP_SHARED_LIBRARY));
    ASSERT_EQ(r.exit_code, 0) << r.err;
    EXPECT_NE(r.out.find("Library soname: [libthinkproprio.so." + std::to_string(TP_ABI_VERSION) + "]"),
              std::string::npos) << r.out;
    EXPECT_EQ(r.out.find("opencv"), std::string::npos) << "the library must not need OpenCV:\n" << r.out;
    EXPECT_EQ(r.out.find("RUNPATH"), std::string::npos) << r.out;
}

TEST(SharedLibrary, HeaderIsCleanC99AndCxx) {
    const std::string header = q(tp_test::source_dir() + "/include/thinkproprio.h");
    auto c = tp_test::run("cc -std=c99 -pedantic-errors -Wall -Wextra -Werror -fsyntax-only -x c " + header);
    EXPECT_EQ(c.exit_code, 0) << c.err;
    auto cxx = tp_test::run("c++ -std=c++11 -pedantic-errors -Wall -Wextra -Werror -fsyntax-only -x c++ " + header);
    EXPECT_EQ(cxx.exit_code, 0) << cxx.err;
}

// ---- the installed prefix

std::vector<uint8_t> pattern_image(int size, int seed) {
    std::vector<uint8_t> img(static_cast<size_t>(size) * size * 3);
    for (size_t i = 0; i < img.size(); ++i)
        img[i] = static_cast<uint8_t>(128 + 100 * std::sin(0.0007 * i * (seed + 2)) * std::cos(0.013 * (i % 672)));
    return img;
}

void write_ppm(const std::string& path, const std::vector<uint8_t>& rgb, int size) {
    tp_test::write_file(path, "P6\n# made by library_test\n" + std::to_string(size) + " " + std::to_string(size) +
                                  "\n255\n" + std::string(rgb.begin(), rgb.end()));
}

struct Inputs {
    std::string model, static_ppm, gripper_ppm, instruction = "push the red block to the left",
                                                proprio = "0.1,-0.2,0.3,0,0,0.5,0,0,0,-1,0,0,0,0,1";
    int seed = 7;
};

Inputs make_inputs(const std::string& dir) {
    Inputs in;
    const std::string ck = dir + "/tiny.safetensors";
    in.model = dir + "/tiny.gguf";
    auto r = tp_test::run(tp_test::cli() + " synth --config tiny --seed 11 --out " + q(ck));
    EXPECT_EQ(r.exit_code, 0) << r.err;
    r = tp_test::run(tp_test::cli() + " convert " + q(ck) + " --out " + q(in.model) + " --quiet --tokenizer " +
                     q(tp_test::source_dir() + "/tests/data/florence2/tokenizer.json"));
    EXPECT_EQ(r.exit_code, 0) << r.err;
    in.static_ppm = dir + "/static.ppm";
    in.gripper_ppm = dir + "/gripper.ppm";
    write_ppm(in.static_ppm, pattern_image(224, 1), 224);
    write_ppm(in.gripper_ppm, pattern_image(224, 2), 224);
    return in;
}

struct Chunk {
    std::vector<float> actions;
    std::vector<int> kept;
};

// The output of examples/predict.c: "actions (T x A):", T rows of A values, "kept N visual tokens: i j ...".
Chunk parse_predict(const std::string& out) {
    Chunk c;
    std::istringstream in(out);
    std::string line;
    while (std::getline(in, line)) {
        if (line.rfind("actions", 0) == 0) continue;
        if (line.rfind("kept", 0) == 0) {
            std::istringstream k(line.substr(line.find(':') + 1));
            for (int i; k >> i;) c.kept.push_back(i);
            continue;
        }
        std::istringstream row(line);
        for (std::string v; row >> v;) c.actions.push_back(std::strtof(v.c_str(), nullptr));
    }
    return c;
}

Chunk cli_chunk(const std::string& cli, const Inputs& in) {
    auto r = tp_test::run(cli + " run " + q(in.model) + " --static " + q(in.static_ppm) + " --gripper " +
                          q(in.gripper_ppm) + " --instruction " + q(in.instruction) + " --proprio=" + in.proprio +
                          " --seed " + std::to_string(in.seed) + " --threads 2 --json");
    EXPECT_EQ(r.exit_code, 0) << r.err;
    Chunk c;
    if (r.exit_code != 0) return c;
    auto j = nlohmann::json::parse(r.out);
    for (const auto& row : j["actions"])
        for (const auto& v : row) c.actions.push_back(v.get<float>());
    c.kept = j["kept"]["union"].get<std::vector<int>>();
    return c;
}

void expect_same_chunk(const Chunk& got, const Chunk& want, const std::string& what) {
    ASSERT_EQ(got.actions.size(), 70u) << what;
    ASSERT_EQ(want.actions.size(), 70u) << what;
    EXPECT_EQ(std::memcmp(got.actions.data(), want.actions.data(), sizeof(float) * 70), 0)
        << what << ": actions differ from the CLI's";
    EXPECT_EQ(got.kept, want.kept) << what;
}

std::string predict_args(const Inputs& in) {
    return " " + q(in.model) + " " + q(in.static_ppm) + " " + q(in.gripper_ppm) + " " + q(in.instruction) + " " +
           in.proprio + " " + std::to_string(in.seed);
}

TEST(InstalledPackage, ExamplesBuiltOutOfTreeMatchTheInstalledCli) {
    const std::string dir = tp_test::temp_dir("install");
    const Inputs in = make_inputs(dir);

    // install, then move the prefix: everything in it must be relative to where it lies
    auto r = tp_test::run(std::string("'") + TP_CMAKE_COMMAND + "' --install " + q(TP_BINARY_DIR) + " --prefix " +
                          q(dir + "/staged"));
    ASSERT_EQ(r.exit_code, 0) << r.err;
    const std::string prefix = dir + "/prefix";
    fs::rename(dir + "/staged", prefix);
    const std::string so = "libthinkproprio.so." + std::to_string(TP_ABI_VERSION);
    for (const std::string& f : std::vector<std::string>{"include/thinkproprio.h", "lib/libthinkproprio.so", "lib/" + so, "lib/libthinkproprio.a",
                                "bin/thinkproprio", "lib/cmake/thinkproprio/thinkproprioConfig.cmake",
                                "lib/cmake/thinkproprio/thinkproprioConfigVersion.cmake", "lib/pkgconfig/thinkproprio.pc",
                                "lib/python3/dist-packages/thinkproprio/__init__.py"})
        EXPECT_TRUE(fs::exists(prefix + "/" + f)) << f;
    // nothing installed points back into the checkout or the build folder (but the CLI: its `bench` defaults to
    // the checkout's demo images and runs the PyTorch reference script from it, development features)
    for (auto& e : fs::recursive_directory_iterator(prefix)) {
        if (!e.is_regular_file()) continue;
        const std::string text = tp_test::read_file(e.path().string());
#if defined(__SANITIZE_ADDRESS__)
        // make test-sanitize builds with -g: the binaries' debug info names their source files and build folder
        if (text.compare(0, 4, "\x7f" "ELF") == 0 || text.compare(0, 7, "!<arch>") == 0) continue;
#endif
        if (e.path().filename() != "thinkproprio") {
            EXPECT_EQ(text.find(TP_SOURCE_DIR), std::string::npos) << e.path() << " names the source tree";
        }
        EXPECT_EQ(text.find(TP_BINARY_DIR), std::string::npos) << e.path() << " names the build folder";
    }

    const Chunk want = cli_chunk(prefix + "/bin/thinkproprio", in);
    const std::string cmake = std::string("'") + TP_CMAKE_COMMAND + "'";
    const std::string project = dir + "/examples";  // a copy, so the build cannot reach into the checkout
    fs::copy(tp_test::source_dir() + "/examples", project, fs::copy_options::recursive);

    struct Variant {
        const char* name;
        const char* flags;
    };
    for (const Variant v : {Variant{"shared", "-DTHINKPROPRIO_STATIC=OFF"}, Variant{"static", "-DTHINKPROPRIO_STATIC=ON"}}) {
        SCOPED_TRACE(v.name);
        const std::string build = dir + "/build-" + v.name;
#if defined(__SANITIZE_ADDRESS__)
        // make test-sanitize: the installed library is instrumented, so its consumers must link the sanitizers too
        const std::string sanitize = " '-DCMAKE_C_FLAGS=-fsanitize=address,undefined'"
                                     " '-DCMAKE_EXE_LINKER_FLAGS=-fsanitize=address,undefined'";
#else
        const std::string sanitize;
#endif
        r = tp_test::run(cmake + " -S " + q(project) + " -B " + q(build) + " -DCMAKE_BUILD_TYPE=Release " + v.flags +
                         " -DCMAKE_PREFIX_PATH=" + q(prefix) + sanitize);
        ASSERT_EQ(r.exit_code, 0) << r.out << r.err;
        r = tp_test::run(cmake + " --build " + q(build));
        ASSERT_EQ(r.exit_code, 0) << r.out << r.err;
        r = tp_test::run(q(build + "/predict") + predict_args(in));
        ASSERT_EQ(r.exit_code, 0) << r.err;
        expect_same_chunk(parse_predict(r.out), want, std::string("CMake consumer, ") + v.name);
        r = tp_test::run(q(build + "/two_threads") + " " + q(in.model));
        EXPECT_EQ(r.exit_code, 0) << r.out << r.err;
        EXPECT_NE(r.out.find("thread 1: same chunk as serial"), std::string::npos) << r.out;
        auto ldd = tp_test::run("ldd " + q(build + "/predict"));
        EXPECT_EQ(ldd.out.find("libthinkproprio") != std::string::npos, std::string(v.name) == "shared") << ldd.out;
    }

#if defined(__SANITIZE_ADDRESS__)
    // make test-sanitize: the plain cc line and the Python consumer below run an uninstrumented program against the
    // instrumented library (ASan refuses to start unless it is linked or preloaded first); the plain build runs them.
    std::printf("[ NOTE     ] pkg-config and Python consumers not run under AddressSanitizer\n");
    return;
#endif
    // a plain cc line with pkg-config; LD_LIBRARY_PATH to run it, as for any library outside the system's paths
    const std::string plain = dir + "/plain";
    fs::create_directories(plain);
    fs::copy(project + "/predict.c", plain + "/predict.c");
    r = tp_test::run("cd " + q(plain) + " && PKG_CONFIG_PATH=" + q(prefix + "/lib/pkgconfig") + " sh " +
                     q(project + "/build-with-pkg-config.sh"));
    ASSERT_EQ(r.exit_code, 0) << r.out << r.err;
    r = tp_test::run("LD_LIBRARY_PATH=" + q(prefix + "/lib") + " " + q(plain + "/predict") + predict_args(in));
    ASSERT_EQ(r.exit_code, 0) << r.err;
    expect_same_chunk(parse_predict(r.out), want, "pkg-config consumer");

    // examples/predict.py through the installed Python module, which finds PREFIX/lib's library by itself
    r = tp_test::run("env -u THINKPROPRIO_LIBRARY PYTHONPATH=" + q(prefix + "/lib/python3/dist-packages") +
                     " /usr/bin/python3 " + q(project + "/predict.py") + predict_args(in));
    ASSERT_EQ(r.exit_code, 0) << r.err;
    expect_same_chunk(parse_predict(r.out), want, "Python consumer");

    // a version the package does not claim to be compatible with is refused
    fs::create_directories(dir + "/v");
    tp_test::write_file(dir + "/v/CMakeLists.txt", "cmake_minimum_required(VERSION 3.20)\nproject(v NONE)\n"
                                                   "find_package(thinkproprio 9.0 CONFIG REQUIRED)\n");
    r = tp_test::run(cmake + " -S " + q(dir + "/v") + " -B " + q(dir + "/v/build") + " -DCMAKE_PREFIX_PATH=" + q(prefix));
    EXPECT_NE(r.exit_code, 0);
    EXPECT_NE((r.out + r.err).find("compatible with requested version \"9.0\""), std::string::npos) << r.out << r.err;
}

TEST(Examples, PredictInTreeMatchesTheCliAndReportsErrors) {
    const std::string dir = tp_test::temp_dir("examples");
    const Inputs in = make_inputs(dir);
    auto r = tp_test::run(std::string(TP_EXAMPLE_PREDICT) + predict_args(in));
    ASSERT_EQ(r.exit_code, 0) << r.err;
    expect_same_chunk(parse_predict(r.out), cli_chunk(tp_test::cli(), in), "in-tree examples/predict.c");
    r = tp_test::run(std::string(TP_EXAMPLE_TWO_THREADS) + " " + q(in.model));
    EXPECT_EQ(r.exit_code, 0) << r.out << r.err;
    // errors come through the log callback, naming the file
    auto bad = tp_test::run(std::string(TP_EXAMPLE_PREDICT) + " /nonexistent.gguf a.ppm b.ppm x");
    EXPECT_EQ(bad.exit_code, 1);
    EXPECT_NE(bad.err.find("/nonexistent.gguf"), std::string::npos) << bad.err;
    bad = tp_test::run(std::string(TP_EXAMPLE_PREDICT) + " " + q(in.model) + " /nonexistent.ppm b.ppm x");
    EXPECT_EQ(bad.exit_code, 1);
    EXPECT_NE(bad.err.find("/nonexistent.ppm"), std::string::npos) << bad.err;
    EXPECT_EQ(tp_test::run(std::string(TP_EXAMPLE_PREDICT)).exit_code, 2);
}

// Every "<!-- snippet: PATH -->" in the README is followed by a fenced block that is a copy of PATH, byte for byte.
TEST(Readme, SnippetsAreCopiesOfTestedFiles) {
    const std::string readme = tp_test::read_file(tp_test::source_dir() + "/README.md");
    const std::regex marker(R"(<!-- snippet: ([^ ]+) -->\n```[a-z]*\n)");
    int n = 0;
    for (auto it = std::sregex_iterator(readme.begin(), readme.end(), marker); it != std::sregex_iterator(); ++it, ++n) {
        const std::string path = (*it)[1];
        const size_t begin = it->position() + it->length();
        const size_t end = readme.find("```\n", begin);
        ASSERT_NE(end, std::string::npos) << path;
        EXPECT_EQ(readme.substr(begin, end - begin), tp_test::read_file(tp_test::source_dir() + "/" + path))
            << "the README's copy of " << path << " is out of date";
    }
    EXPECT_GE(n, 2);
}

}  // namespace
