// Independent reader check: a GGUF written by our writer (every value type, every tensor type) is opened by the npm
// package @huggingface/gguf (pinned in tests/node/package-lock.json) through tests/node/read_gguf.mjs, and what that
// library sees must match our own reader: every key, value type, element type and value, and the tensor table
// (names, types, dims, offsets, data offset, parameter count).
//
// Needs node and npm on PATH (scripts/install-deps.sh installs nodejs npm) and, the first time, the npm registry
// (`npm ci` into <build>/node-gguf). Without them the test FAILS, saying what is missing.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <limits>
#include <set>
#include <string>
#include <vector>

#include <fcntl.h>
#include <sys/file.h>
#include <unistd.h>

#include <nlohmann/json.hpp>

#include "base/error.h"
#include "formats/ggml_types.h"
#include "formats/gguf.h"
#include "tests/test_util.h"

using namespace tp;
namespace fs = std::filesystem;
using nlohmann::json;

namespace {

bool on_path(const std::string& tool) {
    return tp_test::run("command -v " + tool).exit_code == 0;
}

// Holds an flock on a file while alive (ctest may run this test's cases in parallel processes).
struct FileLock {
    int fd = -1;
    explicit FileLock(const std::string& path) {
        fd = ::open(path.c_str(), O_RDWR | O_CREAT | O_CLOEXEC, 0644);
        if (fd >= 0) ::flock(fd, LOCK_EX);
    }
    ~FileLock() {
        if (fd >= 0) {
            ::flock(fd, LOCK_UN);
            ::close(fd);
        }
    }
};

void copy_if_changed(const std::string& from, const std::string& to) {
    const std::string content = tp_test::read_file(from);
    if (!tp_test::file_exists(to) || tp_test::read_file(to) != content) tp_test::write_file(to, content);
}

// Sets up <build>/node-gguf with the pinned package installed; returns its path, or "" after reporting a failure.
std::string node_env() {
    if (!on_path("node") || !on_path("npm")) {
        ADD_FAILURE() << "node and npm must be on PATH for the independent GGUF reader check "
                         "(run scripts/install-deps.sh, which installs the Debian packages nodejs and npm)";
        return "";
    }
    const std::string src = tp_test::source_dir() + "/tests/node";
    const std::string dir = std::string(TP_BINARY_DIR) + "/node-gguf";
    fs::create_directories(dir);
    FileLock lock(dir + "/.lock");
    copy_if_changed(src + "/package.json", dir + "/package.json");
    copy_if_changed(src + "/package-lock.json", dir + "/package-lock.json");
    copy_if_changed(src + "/read_gguf.mjs", dir + "/read_gguf.mjs");
    // Installed already for exactly this lock file?
    const std::string lock_content = tp_test::read_file(dir + "/package-lock.json");
    const std::string stamp = dir + "/.installed-lock";
    if (!tp_test::file_exists(dir + "/node_modules/@huggingface/gguf/package.json") ||
        !tp_test::file_exists(stamp) || tp_test::read_file(stamp) != lock_content) {
        tp_test::RunResult r =
            tp_test::run("cd '" + dir + "' && npm ci --no-audit --no-fund --loglevel=error");
        if (r.exit_code != 0) {
            ADD_FAILURE() << "npm ci in " << dir << " failed (exit " << r.exit_code
                          << "); the npm registry must be reachable the first time:\n"
                          << r.out << r.err;
            return "";
        }
        tp_test::write_file(stamp, lock_content);
    }
    return dir;
}

bool is_float_tag(const json& j, const char* tag) { return j.is_object() && j.value("float", "") == tag; }

// Does the library's JSON rendering of a value equal ours? Explains the mismatch in *why otherwise.
bool same_value(const GGUFValue& v, const json& j, std::string* why) {
    auto bad = [&](const std::string& w) {
        *why = w + " (node: " + j.dump() + ")";
        return false;
    };
    switch (v.type) {
        case GGUFType::UINT8: case GGUFType::UINT16: case GGUFType::UINT32:
            return j.is_number_unsigned() && j.get<uint64_t>() == v.u ? true : bad("expected " + std::to_string(v.u));
        case GGUFType::INT8: case GGUFType::INT16: case GGUFType::INT32:
            return j.is_number_integer() && j.get<int64_t>() == v.i ? true : bad("expected " + std::to_string(v.i));
        case GGUFType::UINT64:
            return j.is_object() && j.value("bigint", "") == std::to_string(v.u) ? true
                                                                                   : bad("expected " + std::to_string(v.u));
        case GGUFType::INT64:
            return j.is_object() && j.value("bigint", "") == std::to_string(v.i) ? true
                                                                                   : bad("expected " + std::to_string(v.i));
        case GGUFType::FLOAT32: case GGUFType::FLOAT64: {
            const double f = v.type == GGUFType::FLOAT32 ? static_cast<double>(static_cast<float>(v.f)) : v.f;
            if (std::isnan(f)) return is_float_tag(j, "nan") ? true : bad("expected nan");
            if (std::isinf(f)) return is_float_tag(j, f > 0 ? "inf" : "-inf") ? true : bad("expected inf");
            if (f == 0 && std::signbit(f)) return is_float_tag(j, "-0") ? true : bad("expected -0");
            return j.is_number() && j.get<double>() == f ? true : bad("expected " + std::to_string(f));
        }
        case GGUFType::BOOL: return j.is_boolean() && j.get<bool>() == (v.u != 0) ? true : bad("bool");
        case GGUFType::STRING: return j.is_string() && j.get<std::string>() == v.s ? true : bad("string");
        case GGUFType::ARRAY: {
            if (!j.is_array() || j.size() != v.array.size())
                return bad("array of " + std::to_string(v.array.size()) + " items");
            for (size_t k = 0; k < v.array.size(); k++) {
                std::string w;
                if (!same_value(v.array[k], j[k], &w)) {
                    *why = "item " + std::to_string(k) + ": " + w;
                    return false;
                }
            }
            return true;
        }
    }
    return bad("unknown type");
}

std::string big(const json& j) { return j.is_object() ? j.value("bigint", "?") : "not a bigint: " + j.dump(); }

void write_everything(const std::string& path) {
    GGUFWriter w;
    w.set("general.architecture", GGUFValue::str("thinkproprio"));
    w.set("general.name", GGUFValue::str("node check"));
    w.set("u8", GGUFValue::u8(255));
    w.set("i8", GGUFValue::i8(-128));
    w.set("u16", GGUFValue::u16(65535));
    w.set("i16", GGUFValue::i16(-32768));
    w.set("u32", GGUFValue::u32(4294967295u));
    w.set("i32", GGUFValue::i32(std::numeric_limits<int32_t>::min()));
    w.set("u64", GGUFValue::u64(std::numeric_limits<uint64_t>::max()));
    w.set("i64", GGUFValue::i64(std::numeric_limits<int64_t>::min()));
    w.set("f32", GGUFValue::f32(0.1f));
    w.set("f32.nan", GGUFValue::f32(std::numeric_limits<float>::quiet_NaN()));
    w.set("f32.negzero", GGUFValue::f32(-0.0f));
    w.set("f64", GGUFValue::f64(-1.0e-300));
    w.set("f64.inf", GGUFValue::f64(std::numeric_limits<double>::infinity()));
    w.set("bool", GGUFValue::boolean(true));
    w.set("str.empty", GGUFValue::str(""));
    w.set("str.utf8", GGUFValue::str("Grüße, 世界 🤖 <Flow>"));
    w.set("arr.u8", GGUFValue::arr(GGUFType::UINT8, {GGUFValue::u8(0), GGUFValue::u8(255)}));
    w.set("arr.i8", GGUFValue::arr(GGUFType::INT8, {GGUFValue::i8(-128), GGUFValue::i8(127)}));
    w.set("arr.u16", GGUFValue::arr(GGUFType::UINT16, {GGUFValue::u16(1), GGUFValue::u16(65535)}));
    w.set("arr.i16", GGUFValue::arr(GGUFType::INT16, {GGUFValue::i16(-32768), GGUFValue::i16(32767)}));
    w.set("arr.u32", GGUFValue::arr(GGUFType::UINT32, {GGUFValue::u32(51289)}));
    w.set("arr.i32", GGUFValue::arr_i32({1, 3, 4, std::numeric_limits<int32_t>::min()}));
    w.set("arr.u64", GGUFValue::arr(GGUFType::UINT64, {GGUFValue::u64(UINT64_MAX), GGUFValue::u64(0)}));
    w.set("arr.i64", GGUFValue::arr(GGUFType::INT64, {GGUFValue::i64(INT64_MIN), GGUFValue::i64(INT64_MAX)}));
    w.set("arr.f32", GGUFValue::arr_f32({1.0f, 0.75f, 0.5f, 0.25f, std::numeric_limits<float>::denorm_min()}));
    w.set("arr.f64", GGUFValue::arr(GGUFType::FLOAT64, {GGUFValue::f64(1e308), GGUFValue::f64(5e-324)}));
    w.set("arr.bool", GGUFValue::arr(GGUFType::BOOL, {GGUFValue::boolean(false), GGUFValue::boolean(true)}));
    w.set("arr.empty", GGUFValue::arr(GGUFType::FLOAT32, {}));
    // A tokenizer-sized string array (the real one has 51290 tokens): exercises the library's chunked reading.
    std::vector<std::string> toks;
    for (int k = 0; k < 60000; k++) toks.push_back(k % 1000 == 0 ? "Ġ" + std::to_string(k) : "tok" + std::to_string(k));
    toks[5] = "";
    w.set("tokenizer.ggml.tokens", GGUFValue::arr_str(toks));

    struct T {
        const char* name;
        GGMLType type;
        std::vector<int64_t> dims;
    };
    const T tensors[] = {{"t.f32", GGMLType::F32, {3, 5}},       {"t.f16", GGMLType::F16, {7, 2, 3}},
                         {"t.bf16", GGMLType::BF16, {5}},         {"t.q8_0", GGMLType::Q8_0, {64, 3}},
                         {"t.q4_0", GGMLType::Q4_0, {32, 2, 2, 2}}, {"t.q4_k", GGMLType::Q4_K, {256, 2}},
                         {"t.q6_k", GGMLType::Q6_K, {256}}};
    for (const T& t : tensors)
        w.add_tensor(t.name, t.type, t.dims, [](uint8_t* dst, size_t n) {
            for (size_t k = 0; k < n; k++) dst[k] = static_cast<uint8_t>(k * 13);
        });
    w.write(path);
}

}  // namespace

// What @huggingface/gguf sees in `path` equals what our reader sees: every key, type and value, the tensor table.
static void expect_node_sees_what_we_see(const std::string& dir, const std::string& path) {
    GGUFReader ours(path);

    tp_test::RunResult r = tp_test::run("node '" + dir + "/read_gguf.mjs' '" + path + "'");
    ASSERT_EQ(r.exit_code, 0) << r.err;
    const json j = json::parse(r.out);
    EXPECT_EQ(j["library"], "@huggingface/gguf@0.4.6");
    EXPECT_EQ(j["version"], 3);
    EXPECT_EQ(j["little_endian"], true);
    EXPECT_EQ(big(j["tensor_count"]), std::to_string(ours.tensors().size()));
    EXPECT_EQ(big(j["kv_count"]), std::to_string(ours.metadata().size()));
    EXPECT_EQ(big(j["tensor_data_offset"]), std::to_string(ours.data_offset()));

    // Metadata: the library adds three pseudo keys of its own first; every other entry must be one of ours.
    size_t matched = 0;
    for (const json& e : j["metadata"]) {
        const std::string key = e["key"];
        if (key == "version" || key == "tensor_count" || key == "kv_count") continue;
        const GGUFValue* v = ours.find(key);
        if (!v) {
            ADD_FAILURE() << "node reports a key we did not write: " << key;
            continue;
        }
        matched++;
        EXPECT_EQ(e["type"], static_cast<uint32_t>(v->type)) << key;
        if (v->type == GGUFType::ARRAY) {
            EXPECT_EQ(e["sub_type"], static_cast<uint32_t>(v->array_type)) << key;
        }
        std::string why;
        EXPECT_TRUE(same_value(*v, e["value"], &why)) << key << ": " << why;
    }
    EXPECT_EQ(matched, ours.metadata().size());

    // Tensor table, in file order.
    ASSERT_EQ(j["tensors"].size(), ours.tensors().size());
    int64_t params = 0;
    for (size_t k = 0; k < ours.tensors().size(); k++) {
        const GGUFTensorInfo& t = ours.tensors()[k];
        const json& n = j["tensors"][k];
        EXPECT_EQ(n["name"], t.name);
        EXPECT_EQ(n["dtype"], static_cast<uint32_t>(t.type)) << t.name;
        EXPECT_EQ(n["n_dims"], t.dims.size()) << t.name;
        ASSERT_EQ(n["shape"].size(), t.dims.size()) << t.name;
        for (size_t d = 0; d < t.dims.size(); d++) EXPECT_EQ(big(n["shape"][d]), std::to_string(t.dims[d])) << t.name;
        EXPECT_EQ(big(n["offset"]), std::to_string(t.offset)) << t.name;
        params += t.n_elements();
    }
    EXPECT_EQ(j["parameter_count"], params);
}

TEST(GGUFNode, HuggingFaceReaderSeesTheSameFile) {
    const std::string dir = node_env();
    if (dir.empty()) return;  // failure already reported
    const std::string path = tp_test::temp_dir("gguf-node") + "/everything.gguf";
    write_everything(path);
    expect_node_sees_what_we_see(dir, path);
}

// A real converted model (synth tiny ThinkProprio -> convert --type q4_0, so f32, f16, q8_0 embeddings and q4_0
// matrices, the tokenizer's 51290 tokens and 50000 merges, the precomputed tables) reads the same in the library.
TEST(GGUFNode, HuggingFaceReaderReadsAConvertedModel) {
    const std::string dir = node_env();
    if (dir.empty()) return;
    const std::string tmp = tp_test::temp_dir("gguf-node-model");
    auto r = tp_test::run(tp_test::cli() + " synth --config tiny --seed 4 --out '" + tmp + "/tiny.safetensors'");
    ASSERT_EQ(r.exit_code, 0) << r.err;
    r = tp_test::run(tp_test::cli() + " convert '" + tmp + "/tiny.safetensors' --out '" + tmp + "/tiny.gguf' --type q4_0" +
                     " --quiet --tokenizer '" + tp_test::source_dir() + "/tests/data/florence2/tokenizer.json'");
    ASSERT_EQ(r.exit_code, 0) << r.err;
    GGUFReader ours(tmp + "/tiny.gguf");
    std::set<GGMLType> types;
    for (const auto& t : ours.tensors()) types.insert(t.type);
    for (GGMLType t : {GGMLType::F32, GGMLType::F16, GGMLType::Q8_0, GGMLType::Q4_0})
        EXPECT_TRUE(types.count(t)) << "the converted model has no " << ggml_type_name(t) << " tensor";
    ASSERT_NE(ours.find("tokenizer.ggml.tokens"), nullptr);
    expect_node_sees_what_we_see(dir, tmp + "/tiny.gguf");
}

// The library rejects what we reject for the same reason (a sanity check that the script reports failures).
TEST(GGUFNode, HuggingFaceReaderRejectsWrongMagic) {
    const std::string dir = node_env();
    if (dir.empty()) return;
    const std::string path = tp_test::temp_dir("gguf-node") + "/bad.gguf";
    tp_test::write_file(path, std::string("GGML\3\0\0\0", 8) + std::string(16, '\0'));
    tp_test::RunResult r = tp_test::run("node '" + dir + "/read_gguf.mjs' '" + path + "'");
    EXPECT_EQ(r.exit_code, 1) << r.out;
    EXPECT_NE(r.err.find("magic"), std::string::npos) << r.err;
    EXPECT_THROW(GGUFReader{path}, tp::Error);
}
