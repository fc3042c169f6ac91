// PyTorch zip checkpoints: the fixtures in tests/data/torch/ were written by the real torch.save (torch 1.13) by
// tests/reference/make_torch_fixtures.py; values below are the ones that script puts in.
#include <gtest/gtest.h>

#include <cmath>
#include <cstring>
#include <fstream>
#include <limits>

#include "base/error.h"
#include "formats/checkpoint.h"
#include "formats/pickle.h"
#include "tests/test_util.h"

namespace {

std::string fixture(const std::string& name) { return tp_test::source_dir() + "/tests/data/torch/" + name; }

std::vector<float> f32(const tp::SourceTensor& t) {
    std::vector<float> v(static_cast<size_t>(t.numel()));
    t.to_f32(v.data());
    return v;
}

template <typename T>
std::vector<T> raw(const tp::SourceTensor& t) {
    EXPECT_TRUE(t.is_contiguous());
    std::vector<T> v(static_cast<size_t>(t.numel()));
    if (!v.empty()) std::memcpy(v.data(), t.data, v.size() * sizeof(T));
    return v;
}

// Runs f, expects a tp::Error whose message contains every needle.
template <typename F>
void expect_error(F f, const std::vector<std::string>& needles) {
    try {
        f();
        ADD_FAILURE() << "no tp::Error thrown; expected one mentioning " << needles[0];
    } catch (const tp::Error& e) {
        std::string msg = e.what();
        for (const auto& n : needles) EXPECT_NE(msg.find(n), std::string::npos) << "message: " << msg << "\nmissing: " << n;
    }
}

bool python_has_torch() {
    static int cached = -1;
    if (cached < 0) cached = tp_test::run("/usr/bin/python3 -c 'import torch'").exit_code == 0 ? 1 : 0;
    return cached == 1;
}

TEST(PyTorch, PlainStateDictFromTorchSave) {
    auto ck = tp::open_checkpoint(fixture("plain.pt"));
    EXPECT_EQ(ck->format, "pytorch");
    std::vector<std::string> names;
    for (const auto& t : ck->tensors) names.push_back(t.name);
    const std::vector<std::string> want = {"f32",  "f16", "bf16", "transposed", "view", "view2d", "tied_a",
                                           "tied_b", "f64", "i64", "i32", "i16", "i8", "u8", "bool", "scalar",
                                           "empty", "r5"};
    EXPECT_EQ(names, want);
    EXPECT_TRUE(ck->ema_weights.empty());
    EXPECT_FALSE(ck->config.has_value());

    const auto* t = ck->find("f32");
    ASSERT_TRUE(t);
    EXPECT_EQ(t->dtype, tp::DType::F32);
    EXPECT_EQ(t->shape, (std::vector<int64_t>{2, 3}));
    EXPECT_EQ(f32(*t), (std::vector<float>{-1.0f, -0.5f, 0.0f, 0.5f, 1.0f, 1.5f}));

    t = ck->find("f16");
    EXPECT_EQ(t->dtype, tp::DType::F16);
    EXPECT_EQ(f32(*t), (std::vector<float>{1.0f, -2.5f, 65504.0f, std::ldexp(1.0f, -24), std::ldexp(1.0f, -14),
                                           std::numeric_limits<float>::infinity()}));
    t = ck->find("bf16");
    EXPECT_EQ(t->dtype, tp::DType::BF16);
    EXPECT_EQ(f32(*t), (std::vector<float>{1.0f, -3.0f, 0.15625f, std::ldexp(1.0f, 100), 3.140625f}));

    t = ck->find("transposed");  // base(3,4).t()
    EXPECT_EQ(t->shape, (std::vector<int64_t>{4, 3}));
    EXPECT_EQ(t->strides, (std::vector<int64_t>{1, 4}));
    EXPECT_FALSE(t->is_contiguous());
    std::vector<float> v = f32(*t);
    for (int i = 0; i < 4; ++i)
        for (int j = 0; j < 3; ++j) EXPECT_EQ(v[i * 3 + j], float(4 * j + i)) << i << "," << j;

    t = ck->find("view");  // (arange(10) + 100)[3:7]
    EXPECT_TRUE(t->is_contiguous());
    EXPECT_EQ(t->storage_bytes, 7u * 4);
    EXPECT_EQ(f32(*t), (std::vector<float>{103, 104, 105, 106}));

    t = ck->find("view2d");  // arange(24).reshape(4,6)[1:3, 2:5]
    EXPECT_EQ(t->shape, (std::vector<int64_t>{2, 3}));
    EXPECT_EQ(t->strides, (std::vector<int64_t>{6, 1}));
    EXPECT_FALSE(t->is_contiguous());
    EXPECT_EQ(f32(*t), (std::vector<float>{8, 9, 10, 14, 15, 16}));

    EXPECT_EQ(ck->find("tied_a")->data, ck->find("tied_b")->data);
    EXPECT_EQ(f32(*ck->find("tied_b")), (std::vector<float>{0.25f, -0.75f}));

    t = ck->find("f64");
    EXPECT_EQ(t->dtype, tp::DType::F64);
    EXPECT_EQ(raw<double>(*t), (std::vector<double>{1.0 / 3.0, -2.0}));
    EXPECT_EQ(f32(*t), (std::vector<float>{static_cast<float>(1.0 / 3.0), -2.0f}));

    t = ck->find("i64");
    EXPECT_EQ(t->dtype, tp::DType::I64);
    EXPECT_EQ(raw<int64_t>(*t), (std::vector<int64_t>{-1, int64_t(1) << 40}));
    expect_error([&] { f32(*t); }, {"i64", "I64"});
    EXPECT_EQ(raw<int32_t>(*ck->find("i32")), (std::vector<int32_t>{-7, 123456}));
    EXPECT_EQ(raw<int16_t>(*ck->find("i16")), (std::vector<int16_t>{-300, 300}));
    EXPECT_EQ(raw<int8_t>(*ck->find("i8")), (std::vector<int8_t>{-128, 127}));
    EXPECT_EQ(raw<uint8_t>(*ck->find("u8")), (std::vector<uint8_t>{0, 255}));
    EXPECT_EQ(ck->find("bool")->dtype, tp::DType::BOOL);
    EXPECT_EQ(raw<uint8_t>(*ck->find("bool")), (std::vector<uint8_t>{1, 0, 1}));

    t = ck->find("scalar");
    EXPECT_TRUE(t->shape.empty());
    EXPECT_EQ(t->numel(), 1);
    EXPECT_EQ(f32(*t), (std::vector<float>{7.25f}));
    t = ck->find("empty");
    EXPECT_EQ(t->shape, (std::vector<int64_t>{0, 3}));
    EXPECT_EQ(t->numel(), 0);
    t = ck->find("r5");
    EXPECT_EQ(t->shape, (std::vector<int64_t>{2, 2, 2, 2, 2}));
    v = f32(*t);
    for (int i = 0; i < 32; ++i) EXPECT_EQ(v[i], float(i));
    EXPECT_EQ(ck->find("nope"), nullptr);
}

TEST(PyTorch, LightningCheckpointStateDictEmaAndHyperParameters) {
    auto ck = tp::open_checkpoint(fixture("lightning.ckpt"));
    // nn.Module.state_dict() order: the module's own buffer first, then the child's parameters.
    ASSERT_EQ(ck->tensors.size(), 3u);
    EXPECT_EQ(ck->tensors[0].name, "pos");
    EXPECT_EQ(ck->tensors[1].name, "dit.0.weight");
    EXPECT_EQ(ck->tensors[2].name, "dit.0.bias");
    const std::vector<float> w = {1 / 8.f, 2 / 8.f, 3 / 8.f, 4 / 8.f, 5 / 8.f, 6 / 8.f};
    EXPECT_EQ(f32(ck->tensors[0]), (std::vector<float>{0, 1, 2, 3}));
    EXPECT_EQ(f32(ck->tensors[1]), w);
    EXPECT_EQ(ck->tensors[1].shape, (std::vector<int64_t>{2, 3}));
    EXPECT_EQ(f32(ck->tensors[2]), (std::vector<float>{0.5f, -0.5f}));

    ASSERT_EQ(ck->ema_weights.size(), 3u);  // [pos*2, Parameter(w*2), b*2]
    EXPECT_EQ(ck->ema_weights[1].name, "ema_weights[1]");
    EXPECT_EQ(f32(ck->ema_weights[0]), (std::vector<float>{0, 2, 4, 6}));
    std::vector<float> w2 = w;
    for (auto& x : w2) x *= 2;
    EXPECT_EQ(f32(ck->ema_weights[1]), w2);
    EXPECT_EQ(ck->ema_weights[1].shape, (std::vector<int64_t>{2, 3}));
    EXPECT_EQ(f32(ck->ema_weights[2]), (std::vector<float>{1.0f, -1.0f}));

    ASSERT_TRUE(ck->config.has_value());
    const nlohmann::json want = nlohmann::json::parse(R"({
        "dit_dim": 64, "rope_theta": 32.0, "name": "tiny", "flower_mode": false, "patch_prenorm": [false, true],
        "nested": {"a": null, "b": [1, 2.5]}, "pair": [3, 4], "big": 1099511627776, "neg": -70000,
        "tags": ["x"], "unicode": "h\u00e9llo \u2713"})");
    EXPECT_EQ(*ck->config, want) << ck->config->dump();
    EXPECT_TRUE((*ck->config)["rope_theta"].is_number_float());
    std::string warnings;
    for (const auto& s : ck->warnings) warnings += s + "\n";
    for (const char* key : {"hyper_parameters.huge", "hyper_parameters.a_tensor", "hyper_parameters.raw"})
        EXPECT_NE(warnings.find(key), std::string::npos) << warnings;
}

TEST(PyTorch, ForbiddenGlobalIsRefusedByName) {
    const std::string p = fixture("forbidden.pt");
    expect_error([&] { tp::open_checkpoint(p); }, {p, "forbidden global 'posix.system'"});
}

// hyper_parameters with (stand-ins for) OmegaConf / Lightning objects and a function in the scheduler state:
// refused by default, readable on request with those objects dropped.
TEST(PyTorch, UnknownGlobalsAreErrorsUnlessExplicitlyAllowed) {
    const std::string p = fixture("unknown_globals.ckpt");
    expect_error([&] { tp::open_checkpoint(p); }, {p, "forbidden global 'omegaconf.dictconfig.DictConfig'"});
    tp::OpenOptions opt;
    opt.allow_unknown_pickle_globals = true;
    auto ck = tp::open_checkpoint(p, opt);
    ASSERT_EQ(ck->tensors.size(), 1u);
    EXPECT_EQ(f32(ck->tensors[0]), (std::vector<float>{1.0f, 2.0f}));
    ASSERT_EQ(ck->ema_weights.size(), 1u);
    EXPECT_EQ(f32(ck->ema_weights[0]), (std::vector<float>{3.0f, 6.0f}));
    ASSERT_TRUE(ck->config.has_value());
    EXPECT_EQ(*ck->config, nlohmann::json({{"dit_dim", 64}}));
    std::string warnings;
    for (const auto& s : ck->warnings) warnings += s + "\n";
    for (const char* w : {"'omegaconf.dictconfig.DictConfig'", "'lightning.fabric.utilities.data.AttributeDict'",
                          "'__builtin__.getattr'", "hyper_parameters.optimizer", "hyper_parameters.misc"})
        EXPECT_NE(warnings.find(w), std::string::npos) << w << "\n" << warnings;
    // Storage types stay strict even then: their tensors could not be read.
    using namespace std::string_literals;
    const std::string pk = "\x80\x02" "ctorch\nFloat8_e4m3fnStorage\n."s;
    tp::pickle::UnpickleOptions po;
    po.allow_unknown_globals = true;
    expect_error([&] { tp::pickle::unpickle(reinterpret_cast<const uint8_t*>(pk.data()), pk.size(), "mem", po); },
                 {"unsupported tensor storage type 'torch.Float8_e4m3fnStorage'"});
}

TEST(PyTorch, CompressedEntryIsRefused) {
    const std::string p = fixture("deflated.pt");
    expect_error([&] { tp::open_pytorch(p); }, {p, "'plain/data.pkl' is compressed"});
}

TEST(PyTorch, CraftedBadTensorsAreRejectedNamingTheTensor) {
    expect_error([&] { tp::open_checkpoint(fixture("bad_bounds.pt")); }, {"bad_bounds.pt", "tensor w", "storage of 4"});
    expect_error([&] { tp::open_checkpoint(fixture("bad_offset.pt")); }, {"bad_offset.pt", "tensor w", "storage of 4"});
    expect_error([&] { tp::open_checkpoint(fixture("bad_storage_size.pt")); },
                 {"bad_storage_size.pt", "tensor w", "holds 16 bytes", "100 elements"});
    expect_error([&] { tp::open_checkpoint(fixture("bad_missing_storage.pt")); },
                 {"bad_missing_storage.pt", "tensor w", "'archive/data/7' is missing"});
    // The same hand-made archive with a valid view reads fine: offset 1, 3 elements of [1, 2, 3, 4].
    auto ck = tp::open_checkpoint(fixture("good_crafted.pt"));
    ASSERT_EQ(ck->tensors.size(), 1u);
    EXPECT_EQ(f32(ck->tensors[0]), (std::vector<float>{2, 3, 4}));
}

TEST(PyTorch, TruncatedAndCorruptedFilesGiveErrorsNotCrashes) {
    const std::string src = tp_test::read_file(fixture("plain.pt"));
    const std::string dir = tp_test::temp_dir("pt-trunc");
    const std::string p = dir + "/cut.pt";
    for (size_t cut : {size_t(4), size_t(30), size_t(200), src.size() / 2, src.size() - 23, src.size() - 1}) {
        tp_test::write_file(p, src.substr(0, cut));
        expect_error([&] { tp::open_checkpoint(p); }, {p});
    }
    // A flipped byte inside data.pkl fails the CRC check.
    std::string bad = src;
    bad[0x40 + 40] ^= 0x5a;  // plain/data.pkl's data starts at offset 64
    tp_test::write_file(p, bad);
    expect_error([&] { tp::open_checkpoint(p); }, {p, "CRC-32"});
    // Random corruption anywhere: either it still reads, or it is a tp::Error.
    uint32_t seed = 12345;
    for (int iter = 0; iter < 300; ++iter) {
        std::string c = src;
        for (int k = 0; k < 3; ++k) {
            seed = seed * 1664525u + 1013904223u;
            c[(seed >> 8) % c.size()] = static_cast<char>(seed >> 24);
        }
        tp_test::write_file(p, c);
        try {
            auto ck = tp::open_checkpoint(p);
            for (const auto& t : ck->tensors) {
                if (t.dtype == tp::DType::F32 || t.dtype == tp::DType::F16) {
                    std::vector<float> v(static_cast<size_t>(t.numel()));
                    t.to_f32(v.data());
                }
            }
        } catch (const tp::Error&) {
        }
    }
}

TEST(Pickle, OpcodesAndErrors) {
    // Protocol 4 style: FRAME, SHORT_BINUNICODE, MEMOIZE, LONG1 (negative), BINFLOAT, EMPTY_SET + ADDITEMS, DICT.
    using namespace std::string_literals;
    const std::string pk = "\x80\x04\x95\x00\x00\x00\x00\x00\x00\x00\x00"s +  // PROTO 4, FRAME
                           "(" "\x8c\x01" "k" "\x94" "\x8a\x02\x00\x80"s +             // 'k': LONG1 -32768
                           "\x8c\x01" "f" "G\x3f\xf8\x00\x00\x00\x00\x00\x00"s +     // 'f': 1.5
                           "\x8c\x01" "s" "\x8f" "(K\x01K\x02\x90"s +                 // 's': {1, 2}
                           "\x8c\x01" "n" "N" "d."s;                                    // 'n': None
    auto doc = tp::pickle::unpickle(reinterpret_cast<const uint8_t*>(pk.data()), pk.size(), "mem");
    ASSERT_EQ(doc->root->kind, tp::pickle::Value::Kind::Dict);
    auto j = tp::pickle::to_json(doc->root, "root", nullptr);
    ASSERT_TRUE(j.has_value());
    EXPECT_EQ(*j, nlohmann::json::parse(R"({"k": -32768, "f": 1.5, "s": [1, 2], "n": null})"));

    auto bad = [](const std::string& bytes, const std::string& needle) {
        expect_error([&] { tp::pickle::unpickle(reinterpret_cast<const uint8_t*>(bytes.data()), bytes.size(), "mem"); },
                     {"mem", needle});
    };
    bad("\x80\x02}q\x00"s, "without STOP");
    bad("\x80\x02h\x05.", "memo index 5");
    bad("\x80\x02s.", "stack underflow");
    bad("\x80\x02X\xff\x00\x00\x00" "ab."s, "runs past the end");
    bad("\x80\x02" "cbuiltins\neval\n.", "forbidden global 'builtins.eval'");
    bad("\x80\x02" "c__builtin__\ngetattr\n.", "forbidden global '__builtin__.getattr'");
    bad("\x80\x02i" "os\nsystem\n.", "unsupported pickle opcode");
    bad("\x80\x02" "ctorch\nFloatStorage\n)R.", "cannot be called");
    bad("\x80\x02]q\x00K\x01K\x02s."s, "SETITEM on a list");
}

TEST(PyTorch, WriterRoundTripsThroughOurReader) {
    const std::string dir = tp_test::temp_dir("pt-write");
    const std::string p = dir + "/rt.ckpt";
    std::vector<float> a(24);
    for (size_t i = 0; i < a.size(); ++i) a[i] = 0.5f * float(i) - 3.0f;
    std::vector<uint16_t> h = {0x3c00, 0xc000, 0x0001};      // f16 1, -2, 2^-24
    std::vector<uint16_t> bf = {0x3f80, 0x4049};             // bf16 1, 3.140625
    std::vector<int64_t> ids = {-5, int64_t(1) << 50};
    float s = 42.0f;
    std::vector<tp::TensorToWrite> sd = {{"blk.w", tp::DType::F32, {2, 3, 4}, a.data()},
                                         {"h", tp::DType::F16, {3}, h.data()},
                                         {"bf", tp::DType::BF16, {2}, bf.data()},
                                         {"ids", tp::DType::I64, {2}, ids.data()},
                                         {"scalar", tp::DType::F32, {}, &s}};
    std::vector<tp::TensorToWrite> ema = {{"", tp::DType::F32, {24}, a.data()}};
    nlohmann::json hp = {{"dit_dim", 64}, {"name", "tiny"}, {"lst", {1, 2.5, "x", nullptr, true}}, {"obj", {{"a", 1}}}};
    tp::write_torch_checkpoint(p, sd, hp, &ema);

    auto ck = tp::open_checkpoint(p);
    EXPECT_EQ(ck->format, "pytorch");
    ASSERT_EQ(ck->tensors.size(), 5u);
    EXPECT_EQ(ck->tensors[0].name, "blk.w");
    EXPECT_EQ(ck->tensors[0].shape, (std::vector<int64_t>{2, 3, 4}));
    EXPECT_EQ(f32(ck->tensors[0]), a);
    EXPECT_EQ(f32(ck->tensors[1]), (std::vector<float>{1.0f, -2.0f, std::ldexp(1.0f, -24)}));
    EXPECT_EQ(f32(ck->tensors[2]), (std::vector<float>{1.0f, 3.140625f}));
    EXPECT_EQ(raw<int64_t>(ck->tensors[3]), ids);
    EXPECT_TRUE(ck->tensors[4].shape.empty());
    EXPECT_EQ(f32(ck->tensors[4]), std::vector<float>{42.0f});
    ASSERT_EQ(ck->ema_weights.size(), 1u);
    EXPECT_EQ(f32(ck->ema_weights[0]), a);
    ASSERT_TRUE(ck->config.has_value());
    EXPECT_EQ(*ck->config, hp);
    // torch aligns every entry's data to 64 bytes.
    for (const auto& t : ck->tensors) {
        EXPECT_EQ((reinterpret_cast<uintptr_t>(t.data) - reinterpret_cast<uintptr_t>(ck->files[0]->data())) % 64, 0u)
            << t.name;
    }
    // Without EMA there is no callbacks entry.
    tp::write_torch_checkpoint(p, sd, nlohmann::json::object(), nullptr);
    ck = tp::open_checkpoint(p);
    EXPECT_TRUE(ck->ema_weights.empty());
    EXPECT_EQ(*ck->config, nlohmann::json::object());
    expect_error([&] { tp::write_torch_checkpoint(p, {sd[0], sd[0]}, hp, nullptr); }, {"duplicate tensor name blk.w"});
}

// The torch.load check: our file loads in torch with the right values, and torch.save of what it loaded (to a file
// whose stem is our archive name, so the archive names agree) is byte-identical to our file.
TEST(PyTorch, WriterOutputLoadsInTorchAndMatchesTorchSaveByteForByte) {
    if (!python_has_torch())  // install-deps.sh installs python3-torch: under CI its absence fails
        TP_SKIP_TEST("the torch.load / torch.save byte-identity check",
                     "/usr/bin/python3 cannot import torch (Debian package python3-torch)");
    const std::string dir = tp_test::temp_dir("pt-torch");
    std::vector<float> a(2 * 3 * 4 * 5);
    for (size_t i = 0; i < a.size(); ++i) a[i] = 0.25f * float(i) - 7.0f;
    std::vector<uint16_t> bf = {0x3f80, 0xc040};  // 1, -3
    std::vector<uint16_t> h = {0x3c00, 0x7bff};   // 1, 65504
    std::vector<int64_t> ids = {3, -4};
    std::vector<tp::TensorToWrite> sd;
    std::vector<std::string> names;
    for (int i = 0; i < 12; ++i) names.push_back("layer." + std::to_string(i) + ".w");  // > 10 storages: key order "0","1","10",...
    for (int i = 0; i < 12; ++i) sd.push_back({names[i], tp::DType::F32, {2, 3, 4, 5}, a.data()});
    sd.push_back({"bf", tp::DType::BF16, {2}, bf.data()});
    sd.push_back({"h", tp::DType::F16, {1, 2}, h.data()});
    sd.push_back({"ids", tp::DType::I64, {2}, ids.data()});
    std::vector<tp::TensorToWrite> ema = {{"", tp::DType::F32, {120}, a.data()}, {"", tp::DType::BF16, {2}, bf.data()}};
    nlohmann::json hp = {{"dit_dim", 64},     {"rope_theta", 32.0}, {"name", "tiny"}, {"a", "b"},
                         {"flags", {true, false}}, {"none", nullptr}, {"big", int64_t(1) << 40},
                         {"neg", -70000},    {"nested", {{"x", {1, 2, 3}}}}};
    const std::string ours = dir + "/ours.pt";
    tp::write_torch_checkpoint(ours, sd, hp, &ema);
    tp::TorchWriteOptions z64;
    z64.zip64_threshold = 0;  // every size and offset takes the zip64 path
    const std::string big = dir + "/zip64.pt";
    tp::write_torch_checkpoint(big, sd, hp, &ema, z64);
    auto ck = tp::open_checkpoint(big);
    EXPECT_EQ(ck->tensors.size(), sd.size());
    EXPECT_EQ(f32(ck->tensors[11]), a);
    EXPECT_EQ(*ck->config, hp);

    const std::string script = dir + "/check.py";
    tp_test::write_file(script, R"PY(
import os, sys, torch
ours, big, outdir = sys.argv[1], sys.argv[2], sys.argv[3]
for path in (ours, big):
    ck = torch.load(path)
    sd = ck["state_dict"]
    assert list(sd.keys())[:2] == ["layer.0.w", "layer.1.w"], list(sd.keys())
    w = sd["layer.11.w"]
    assert w.dtype == torch.float32 and tuple(w.shape) == (2, 3, 4, 5)
    assert torch.equal(w.flatten(), torch.arange(120, dtype=torch.float32) * 0.25 - 7.0)
    assert sd["bf"].dtype == torch.bfloat16 and sd["bf"].float().tolist() == [1.0, -3.0]
    assert sd["h"].dtype == torch.float16 and sd["h"].float().tolist() == [[1.0, 65504.0]]
    assert sd["ids"].tolist() == [3, -4]
    ema = ck["callbacks"]["EMA"]["ema_weights"]
    assert len(ema) == 2 and torch.equal(ema[0], w.flatten())
    hp = ck["hyper_parameters"]
    assert hp["rope_theta"] == 32.0 and hp["big"] == 2 ** 40 and hp["neg"] == -70000 and hp["none"] is None
    assert hp["nested"] == {"x": [1, 2, 3]} and hp["flags"] == [True, False], hp
os.makedirs(outdir, exist_ok=True)
resaved = os.path.join(outdir, "archive.pt")
torch.save(torch.load(ours), resaved)
a, b = open(ours, "rb").read(), open(resaved, "rb").read()
print("IDENTICAL" if a == b else "DIFFERENT %d vs %d bytes" % (len(a), len(b)))
)PY");
    auto r = tp_test::run("/usr/bin/python3 " + script + " " + ours + " " + big + " " + dir + "/resave");
    EXPECT_EQ(r.exit_code, 0) << r.out << r.err;
    EXPECT_NE(r.out.find("IDENTICAL"), std::string::npos) << r.out << r.err;
}

// The committed trained checkpoint (torch.save by torch 1.13, Lightning layout; pruned of the 21 tensors inference
// never reads, see tests/data/trained-tiny/README.md).
TEST(PyTorch, TrainedTinyCheckpoint) {
    const std::string path = tp_test::source_dir() + "/tests/data/trained-tiny/thinkproprio-tiny-toy.ckpt";
    auto ck = tp::open_checkpoint(path);
    EXPECT_EQ(ck->format, "pytorch");
    ASSERT_EQ(ck->tensors.size(), 287u);
    for (const auto& t : ck->tensors) EXPECT_EQ(t.dtype, tp::DType::F32) << t.name;
    EXPECT_EQ(ck->tensors.front().name, "prompt_embeds");
    EXPECT_EQ(ck->tensors.back().name, "selector.ctx_proj.bias");
    const auto* qkv = ck->find("dit.0.self_attn.qkv.weight");
    ASSERT_TRUE(qkv);
    EXPECT_EQ(qkv->shape, (std::vector<int64_t>{192, 64}));
    std::vector<float> v = f32(*qkv);
    double sum = 0;
    for (float x : v) sum += x;
    EXPECT_NEAR(sum, -7.532408855742688, 1e-6);  // torch: t.double().sum()
    EXPECT_FLOAT_EQ(v[0], 0.1306658238172531f);
    EXPECT_FLOAT_EQ(v[1], -0.017780674621462822f);
    ASSERT_TRUE(ck->config.has_value());
    EXPECT_EQ((*ck->config)["dit_dim"], 64);
    EXPECT_EQ((*ck->config)["davit_dims"], nlohmann::json({16, 32, 64, 128}));
    auto side = nlohmann::json::parse(tp_test::read_file(path + ".config.json"));
    EXPECT_EQ(*ck->config, side);
}

}  // namespace
