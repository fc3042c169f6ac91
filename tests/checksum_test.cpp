// Corruption detection end to end (issue 14): convert stores every tensor's CRC-32C; `inspect --verify`, `run
// --verify` and tp_model_params.verify_checksums find a flipped byte in a tensor of each type the converted file
// holds and name that tensor. (Every tensor type at the format level: tests/gguf_test.cpp.)
#include <map>
#include <string>
#include <vector>

#include <gtest/gtest.h>

#include "formats/gguf.h"
#include "tests/test_util.h"
#include "thinkproprio.h"

namespace {

struct Fixture {
    std::string dir, gguf;
};

// The synthetic tiny model with q4_0 matrices and a q8_0 word embedding (f32 vectors, f16 odd-sized rows).
const Fixture& fixture() {
    static Fixture f = [] {
        Fixture x;
        x.dir = tp_test::temp_dir("checksum");
        const std::string ck = x.dir + "/tiny.safetensors";
        x.gguf = x.dir + "/tiny.gguf";
        auto r = tp_test::run(tp_test::cli() + " synth --config tiny --seed 4 --out '" + ck + "'");
        if (r.exit_code != 0) throw std::runtime_error("synth failed: " + r.err);
        r = tp_test::run(tp_test::cli() + " convert '" + ck + "' --out '" + x.gguf + "' --type q4_0 --embed-type q8_0 " +
                         "--quiet --tokenizer '" + tp_test::source_dir() + "/tests/data/florence2/tokenizer.json'");
        if (r.exit_code != 0) throw std::runtime_error("convert failed: " + r.err);
        return x;
    }();
    return f;
}

// One tensor of each type in the file (the first in file order), and where its data starts in the file.
std::map<tp::GGMLType, std::pair<std::string, size_t>> one_tensor_per_type(const std::string& path) {
    tp::GGUFReader r(path);
    std::map<tp::GGMLType, std::pair<std::string, size_t>> out;
    for (const tp::GGUFTensorInfo& t : r.tensors())
        if (!out.count(t.type)) out[t.type] = {t.name, r.data_offset() + t.offset + t.nbytes / 2};
    return out;
}

std::string obs_args() {
    const std::string demo = tp_test::source_dir() + "/tests/data/demo/";
    return " --static '" + demo + "static.png' --gripper '" + demo + "gripper.png' --instruction 'push' --proprio " +
           "0,0,0,0,0,0,0,0,0,0,0,0,0,0,0 --seed 1";
}

TEST(Checksum, ConvertStoresThemAndAnIntactFileVerifies) {
    tp::GGUFReader r(fixture().gguf);
    ASSERT_TRUE(r.has_tensor_checksums());
    EXPECT_EQ(r.get(tp::kTensorChecksumKey).array.size(), r.tensors().size());
    EXPECT_TRUE(r.verify_tensor_checksums().empty());
    auto v = tp_test::run(tp_test::cli() + " inspect '" + fixture().gguf + "' --verify");
    EXPECT_EQ(v.exit_code, 0) << v.err;
    EXPECT_NE(v.out.find("all " + std::to_string(r.tensors().size()) + " tensors match their CRC-32C"),
              std::string::npos)
        << v.out;
    v = tp_test::run(tp_test::cli() + " run '" + fixture().gguf + "' --verify" + obs_args());
    EXPECT_EQ(v.exit_code, 0) << v.err;
}

TEST(Checksum, AFlippedByteInATensorOfEachTypeIsNamedByInspectRunAndTheCApi) {
    const auto targets = one_tensor_per_type(fixture().gguf);
    ASSERT_GE(targets.size(), 3u) << "f32, q4_0, q8_0 at least";
    const std::string good = tp_test::read_file(fixture().gguf);
    for (const auto& [type, target] : targets) {
        const auto& [name, at] = target;
        std::string f = good;
        f[at] = static_cast<char>(f[at] ^ 0x10);
        const std::string bad = fixture().dir + "/flipped-" + tp::ggml_type_name(type) + ".gguf";
        tp_test::write_file(bad, f);

        auto v = tp_test::run(tp_test::cli() + " inspect '" + bad + "' --verify");
        EXPECT_EQ(v.exit_code, 1) << name;
        EXPECT_NE(v.err.find("tensor '" + name + "' (" + tp::ggml_type_name(type)), std::string::npos) << v.err;
        EXPECT_NE(v.err.find("1 of "), std::string::npos) << v.err;
        v = tp_test::run(tp_test::cli() + " inspect '" + bad + "' --verify --json");
        EXPECT_EQ(v.exit_code, 1);
        EXPECT_NE(v.out.find("\"tensor\": \"" + name + "\""), std::string::npos) << v.out;

        v = tp_test::run(tp_test::cli() + " run '" + bad + "' --verify" + obs_args());
        EXPECT_EQ(v.exit_code, 1) << name;
        EXPECT_NE(v.err.find("tensor '" + name + "'"), std::string::npos) << v.err;
        EXPECT_EQ(v.out, "");

        tp_model_params p = tp_model_default_params();
        EXPECT_EQ(p.verify_checksums, 0);
        tp_model* m = nullptr;
        ASSERT_EQ(tp_model_load(bad.c_str(), p, &m), TP_OK) << "without verify the load does not read the data";
        tp_model_free(m);
        p.verify_checksums = 1;
        EXPECT_EQ(tp_model_load(bad.c_str(), p, &m), TP_ERR_CORRUPT);
        EXPECT_EQ(m, nullptr);
        EXPECT_NE(std::string(tp_last_error(nullptr)).find("tensor '" + name + "'"), std::string::npos)
            << tp_last_error(nullptr);
    }
}

TEST(Checksum, AFileWithoutChecksumsCannotBeVerified) {
    // the same model written without the key (as files converted before checksums existed)
    tp::GGUFReader r(fixture().gguf);
    tp::GGUFWriter w;
    for (const auto& [key, value] : r.metadata())
        if (key != tp::kTensorChecksumKey) w.set(key, value);
    for (const tp::GGUFTensorInfo& t : r.tensors()) w.add_tensor_copy(t.name, t.type, t.dims, t.data);
    const std::string old = fixture().dir + "/no-checksums.gguf";
    w.write(old);
    auto v = tp_test::run(tp_test::cli() + " inspect '" + old + "' --verify");
    EXPECT_EQ(v.exit_code, 1);
    EXPECT_NE(v.err.find("no per-tensor checksums"), std::string::npos) << v.err;
    v = tp_test::run(tp_test::cli() + " run '" + old + "'" + obs_args());
    EXPECT_EQ(v.exit_code, 0) << "verify is opt-in: " << v.err;
    tp_model_params p = tp_model_default_params();
    p.verify_checksums = 1;
    tp_model* m = nullptr;
    EXPECT_EQ(tp_model_load(old.c_str(), p, &m), TP_ERR_MODEL);
    EXPECT_NE(std::string(tp_last_error(nullptr)).find("no per-tensor checksums"), std::string::npos);
}

}  // namespace
