// Writing files safely (issue 14): a convert killed during its final write leaves no temporary behind when the
// signal can be caught, and the next write of the same target removes the temporaries of killed writers; convert
// never overwrites one of its inputs (also through links) nor, without --force, a file that is not a GGUF.
#include <signal.h>
#include <sys/inotify.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <filesystem>
#include <thread>

#include <gtest/gtest.h>

#include "base/error.h"
#include "formats/atomic_file.h"
#include "tests/test_util.h"

namespace fs = std::filesystem;

namespace {

std::string tokenizer() { return tp_test::source_dir() + "/tests/data/florence2/tokenizer.json"; }

// A tiny synthetic checkpoint (and its .config.json sidecar) in its own folder.
const std::string& checkpoint() {
    static const std::string path = [] {
        const std::string dir = tp_test::temp_dir("file-safety");
        const std::string p = dir + "/tiny.safetensors";
        auto r = tp_test::run(tp_test::cli() + " synth --config tiny --seed 3 --out '" + p + "'");
        if (r.exit_code != 0) throw std::runtime_error("synth failed: " + r.err);
        return p;
    }();
    return path;
}

std::string convert_command(const std::string& out, const std::string& extra = "") {
    return tp_test::cli() + " convert '" + checkpoint() + "' --out '" + out + "' --quiet --tokenizer '" + tokenizer() +
           "'" + extra;
}

std::vector<std::string> temporaries_in(const std::string& dir) {
    std::vector<std::string> out;
    for (const std::string& n : tp_test::list_dir(dir))
        if (n.find(".tmp.") != std::string::npos) out.push_back(n);
    return out;
}

// Starts `convert --out DIR/out.gguf` and sends `sig` as soon as its temporary file appears (inotify), i.e. while it
// writes the output. Returns true when the signal landed inside that window (the output was not renamed yet); the
// convert's wait status goes to *status.
bool kill_convert_during_write(const std::string& dir, int sig, int* status) {
    const int ino = inotify_init1(IN_CLOEXEC);
    if (ino < 0) throw std::runtime_error("inotify_init1 failed");
    if (inotify_add_watch(ino, dir.c_str(), IN_CREATE) < 0) throw std::runtime_error("inotify_add_watch failed");
    const std::string cmd = convert_command(dir + "/out.gguf");
    const pid_t pid = fork();
    if (pid == 0) {
        execl("/bin/sh", "sh", "-c", ("exec " + cmd + " >/dev/null 2>&1").c_str(), static_cast<char*>(nullptr));
        _exit(127);
    }
    alignas(inotify_event) char buf[4096];
    bool sent = false;
    while (!sent) {
        const ssize_t n = read(ino, buf, sizeof(buf));
        if (n <= 0) break;
        for (char* p = buf; p < buf + n;) {
            const auto* ev = reinterpret_cast<const inotify_event*>(p);
            if (ev->len > 0 && std::string(ev->name).rfind("out.gguf.tmp.", 0) == 0) {
                kill(pid, sig);
                sent = true;
                break;
            }
            p += sizeof(inotify_event) + ev->len;
        }
    }
    close(ino);
    waitpid(pid, status, 0);
    const bool in_window = sent && !tp_test::file_exists(dir + "/out.gguf");
    if (!in_window) fs::remove(dir + "/out.gguf");
    return in_window;
}

TEST(AtomicFile, StaleTemporariesAreThoseOfDeadWritersOfTheSameTarget) {
    const std::string dir = tp_test::temp_dir("atomic-stale");
    // the pid of a process that has exited (and been reaped)
    const pid_t dead = fork();
    if (dead == 0) _exit(0);
    waitpid(dead, nullptr, 0);
    const std::string d = std::to_string(dead), live = std::to_string(getppid());
    for (const std::string& n : std::vector<std::string>{"x.gguf.tmp." + d + ".AbC123", "x.gguf.tmp." + live + ".AbC123",
                                 "x.gguf.tmp.Ab12Cd", "y.gguf.tmp." + d + ".AbC123", "x.gguf.tmp." + d + ".short",
                                 "x.gguf.tmp." + d + ".AbC123.more", "x.gguf"})
        tp_test::write_file(dir + "/" + n, "partial");
    EXPECT_EQ(tp::stale_temporaries(dir + "/x.gguf"), std::vector<std::string>{dir + "/x.gguf.tmp." + d + ".AbC123"});
    {
        tp::AtomicFile f(dir + "/x.gguf");  // removes the stale one, touches nothing else
        EXPECT_EQ(f.temporary().rfind(dir + "/x.gguf.tmp." + std::to_string(getpid()) + ".", 0), 0u) << f.temporary();
        f.write("new", 3);
        f.commit();
    }
    EXPECT_FALSE(tp_test::file_exists(dir + "/x.gguf.tmp." + d + ".AbC123"));
    for (const std::string& n : std::vector<std::string>{"x.gguf.tmp." + live + ".AbC123", "x.gguf.tmp.Ab12Cd", "y.gguf.tmp." + d + ".AbC123",
                                 "x.gguf.tmp." + d + ".short", "x.gguf.tmp." + d + ".AbC123.more"})
        EXPECT_TRUE(tp_test::file_exists(dir + "/" + n)) << n;
    EXPECT_EQ(tp_test::read_file(dir + "/x.gguf"), "new");
}

TEST(AtomicFile, WriteAtPatchesWrittenBytesOnly) {
    const std::string dir = tp_test::temp_dir("atomic-at");
    tp::AtomicFile f(dir + "/f.bin");
    f.write("abcdef", 6);
    f.write_at(2, "XY", 2);
    EXPECT_THROW(f.write_at(5, "XY", 2), tp::Error);
    f.write("gh", 2);
    f.commit();
    EXPECT_EQ(tp_test::read_file(dir + "/f.bin"), "abXYefgh");
}

// Regression: a convert killed in its final write left OUT.tmp.XXXXXX beside the target, and later runs kept it.
TEST(AtomicFile, KilledConvertLeavesNoTemporaryAfterTheNextRun) {
    const std::string dir = tp_test::temp_dir("atomic-kill");
    int status = 0, tries = 0;
    // SIGTERM (and SIGINT, SIGHUP, SIGQUIT): the CLI's handler removes the temporary and dies of the signal
    while (!kill_convert_during_write(dir, SIGTERM, &status) && ++tries < 20) {}
    ASSERT_LT(tries, 20) << "the convert never got the signal while writing";
    EXPECT_TRUE(WIFSIGNALED(status) && WTERMSIG(status) == SIGTERM) << status;
    EXPECT_EQ(temporaries_in(dir), std::vector<std::string>{});

    // SIGKILL cannot be caught: the temporary stays, named with the dead writer's pid ...
    tries = 0;
    while (!kill_convert_during_write(dir, SIGKILL, &status) && ++tries < 20) {}
    ASSERT_LT(tries, 20) << "the convert never got SIGKILL while writing";
    const std::vector<std::string> left = temporaries_in(dir);
    ASSERT_EQ(left.size(), 1u);
    EXPECT_EQ(tp::stale_temporaries(dir + "/out.gguf"), std::vector<std::string>{dir + "/" + left[0]});
    // ... and the next convert to the same target removes it
    auto r = tp_test::run(convert_command(dir + "/out.gguf"));
    ASSERT_EQ(r.exit_code, 0) << r.err;
    EXPECT_EQ(temporaries_in(dir), std::vector<std::string>{});
    EXPECT_TRUE(tp_test::file_exists(dir + "/out.gguf"));
}

// Regression: `convert X --out X` replaced the checkpoint with the GGUF and exited 0.
TEST(ConvertOutput, NeverOverwritesAnInput) {
    const std::string dir = tp_test::temp_dir("convert-out");
    const std::string ck = dir + "/in.safetensors";
    fs::copy_file(checkpoint(), ck);
    fs::copy_file(checkpoint() + ".config.json", ck + ".config.json");
    fs::copy_file(tokenizer(), dir + "/tokenizer.json");
    const std::string original = tp_test::read_file(ck);
    fs::create_symlink(ck, dir + "/link.safetensors");
    fs::create_hard_link(ck, dir + "/hard.safetensors");
    auto convert = [&](const std::string& in, const std::string& out, const std::string& extra = "") {
        return tp_test::run(tp_test::cli() + " convert '" + in + "' --out '" + out + "' --quiet" + extra);
    };
    struct Case {
        std::string in, out, extra, needle;
    };
    const std::vector<Case> cases = {
        {ck, ck, "", "is the same file as the checkpoint"},
        {ck, ck, " --force", "is the same file as the checkpoint"},
        {ck, dir + "/link.safetensors", " --force", "is the same file as the checkpoint"},
        {dir + "/link.safetensors", ck, " --force", "is the same file as the checkpoint"},
        {ck, dir + "/hard.safetensors", " --force", "is the same file as the checkpoint"},
        {ck, dir + "/./in.safetensors", " --force", "is the same file as the checkpoint"},
        {ck, ck + ".config.json", " --force", "config sidecar"},
        {ck, dir + "/tokenizer.json", " --force", "--tokenizer"},
    };
    for (const Case& c : cases) {
        auto r = convert(c.in, c.out, c.extra);
        EXPECT_EQ(r.exit_code, 1) << c.out << c.extra;
        EXPECT_NE(r.err.find(c.needle), std::string::npos) << r.err;
        EXPECT_NE(r.err.find(c.out), std::string::npos) << r.err;
        EXPECT_EQ(tp_test::read_file(ck), original);
        EXPECT_EQ(temporaries_in(dir), std::vector<std::string>{});
    }
    EXPECT_EQ(tp_test::read_file(dir + "/tokenizer.json"), tp_test::read_file(tokenizer()));
}

TEST(ConvertOutput, ExistingNonGgufNeedsForce) {
    const std::string dir = tp_test::temp_dir("convert-force");
    const std::string tok = " --tokenizer '" + tokenizer() + "'";
    const std::string notes = dir + "/notes.txt";
    tp_test::write_file(notes, "my notes");
    auto r = tp_test::run(tp_test::cli() + " convert '" + checkpoint() + "' --out '" + notes + "' --quiet" + tok);
    EXPECT_EQ(r.exit_code, 1);
    EXPECT_NE(r.err.find(notes + " exists and is not a GGUF file"), std::string::npos) << r.err;
    EXPECT_NE(r.err.find("--force"), std::string::npos) << r.err;
    EXPECT_EQ(tp_test::read_file(notes), "my notes");
    r = tp_test::run(tp_test::cli() + " convert '" + checkpoint() + "' --out '" + notes + "' --quiet --force" + tok);
    EXPECT_EQ(r.exit_code, 0) << r.err;
    EXPECT_EQ(tp_test::read_file(notes).substr(0, 4), "GGUF");
    // an existing GGUF (a previous conversion) is replaced without --force; a folder never is
    r = tp_test::run(tp_test::cli() + " convert '" + checkpoint() + "' --out '" + notes + "' --quiet" + tok);
    EXPECT_EQ(r.exit_code, 0) << r.err;
    fs::create_directory(dir + "/folder.gguf");
    r = tp_test::run(tp_test::cli() + " convert '" + checkpoint() + "' --out '" + dir + "/folder.gguf' --force" + tok);
    EXPECT_EQ(r.exit_code, 1);
    EXPECT_NE(r.err.find("is a folder"), std::string::npos) << r.err;
}

}  // namespace
