// The server's msgpack-numpy decoder and request codec (server/msgpack_numpy.h, server/protocol.h): every check a
// request goes through before model work (dtype, shape, byte count, NaN / Inf, square images, keys), and that the
// writers produce openpi's layout (bin keys). The protocol end to end: tests/serve/test_serve.py.
#include <gtest/gtest.h>

#include <cmath>
#include <cstring>
#include <limits>

#include "server/protocol.h"

namespace {

using tp_serve::RequestError;
using Packer = msgpack::packer<msgpack::sbuffer>;

void key(Packer& pk, const std::string& k, bool bin) {
    if (bin) {
        pk.pack_bin(static_cast<uint32_t>(k.size()));
        pk.pack_bin_body(k.data(), static_cast<uint32_t>(k.size()));
    } else {
        tp_serve::pack_str(pk, k);
    }
}

// An ndarray map as openpi writes it, with every part overridable to make it wrong.
struct Arr {
    std::string dtype = "<f4";
    std::vector<int64_t> shape = {2, 3};
    std::string data = std::string(24, '\0');
    bool bin_keys = true, marker = true;
    void pack(Packer& pk) const {
        pk.pack_map(4);
        key(pk, "__ndarray__", bin_keys);
        if (marker) pk.pack_true(); else pk.pack_false();
        key(pk, "data", bin_keys);
        pk.pack_bin(static_cast<uint32_t>(data.size()));
        pk.pack_bin_body(data.data(), static_cast<uint32_t>(data.size()));
        key(pk, "dtype", bin_keys);
        tp_serve::pack_str(pk, dtype);
        key(pk, "shape", bin_keys);
        pk.pack_array(static_cast<uint32_t>(shape.size()));
        for (int64_t d : shape) {
            if (d < 0) pk.pack_int64(d); else pk.pack_uint64(static_cast<uint64_t>(d));
        }
    }
};

// Decodes one array through decode_ndarray; returns the error text, "" on success.
// A decoded view points into the unpacked message's zone, so a caller that reads *out passes `keep` to hold the
// message (the zone) alive; without it the view would dangle once this returns (ASan caught that).
std::string decode_error(const Arr& a, tp_serve::NdArrayView* out = nullptr, msgpack::object_handle* keep = nullptr) {
    msgpack::sbuffer buf;
    Packer pk(&buf);
    a.pack(pk);
    msgpack::object_handle oh = msgpack::unpack(buf.data(), buf.size());
    try {
        tp_serve::NdArrayView v = tp_serve::decode_ndarray(oh.get(), "k");
        if (out) *out = v;
        if (keep) *keep = std::move(oh);
        return "";
    } catch (const RequestError& e) {
        return e.what();
    }
}

template <typename T>
std::string bytes_of(const std::vector<T>& v) {
    return std::string(reinterpret_cast<const char*>(v.data()), v.size() * sizeof(T));
}

TEST(MsgpackNumpy, AcceptsOpenpiArraysWithBinOrStrKeys) {
    Arr a;
    EXPECT_EQ(decode_error(a), "");
    a.bin_keys = false;
    tp_serve::NdArrayView v;
    msgpack::object_handle held;  // keeps the zone that v points into
    EXPECT_EQ(decode_error(a, &v, &held), "");
    EXPECT_EQ(v.dtype, tp_serve::Dtype::F32);
    EXPECT_EQ(v.count(), 6);
    EXPECT_EQ(v.bytes, 24u);
    Arr u8;
    u8.dtype = "|u1";
    u8.shape = {4, 4, 3};
    u8.data = std::string(48, 'x');
    EXPECT_EQ(decode_error(u8), "");
    Arr scalar;  // a 0-d array: one element
    scalar.shape = {};
    scalar.data = std::string(4, '\0');
    EXPECT_EQ(decode_error(scalar), "");
}

TEST(MsgpackNumpy, RejectsBadDtypes) {
    Arr a;
    a.dtype = "<c8";
    EXPECT_EQ(decode_error(a), "k: unsupported dtype '<c8' (supported: |u1, <i4, <i8, <f4, <f8)");
    a.dtype = ">f4";
    EXPECT_NE(decode_error(a).find("k: dtype '>f4' is big-endian"), std::string::npos);
    a.dtype = "<f2";
    EXPECT_NE(decode_error(a).find("unsupported dtype '<f2'"), std::string::npos);
    a.dtype = "";
    EXPECT_NE(decode_error(a).find("unsupported dtype ''"), std::string::npos);
    a.dtype = "<f\xff\n";  // quoted printably: the error goes back as a (UTF-8) text message
    EXPECT_NE(decode_error(a).find("unsupported dtype '<f\\xff\\x0a'"), std::string::npos);
}

TEST(MsgpackNumpy, RejectsBadShapesAndByteCounts) {
    Arr a;
    a.shape = {2, -3};
    EXPECT_EQ(decode_error(a), "k: numpy array shape entry 1 is not a non-negative integer");
    a.shape = {1, 1, 1, 1, 1, 1, 1, 1, 1};
    EXPECT_EQ(decode_error(a), "k: numpy array has 9 dimensions (at most 8)");
    a.shape = {2, 4};
    EXPECT_EQ(decode_error(a), "k: numpy array of shape (2, 4) and dtype <f4 needs 32 bytes of data, got 24");
    a.shape = {2, 3};
    a.data = std::string(23, '\0');
    EXPECT_EQ(decode_error(a), "k: numpy array of shape (2, 3) and dtype <f4 needs 24 bytes of data, got 23");
    a.shape = {int64_t(1) << 40, int64_t(1) << 40};  // the element count overflows before the byte count does
    EXPECT_NE(decode_error(a).find("is too large"), std::string::npos);
    a.shape = {0, 3};  // empty is well-formed here; the request checks reject it by shape
    a.data.clear();
    EXPECT_EQ(decode_error(a), "");
}

TEST(MsgpackNumpy, RejectsMapsThatAreNotArrays) {
    Arr a;
    a.marker = false;
    EXPECT_NE(decode_error(a).find("k: expected a numpy array"), std::string::npos);
    msgpack::sbuffer buf;
    Packer pk(&buf);
    pk.pack_map(2);
    key(pk, "__ndarray__", true);
    pk.pack_true();
    key(pk, "dtype", true);
    tp_serve::pack_str(pk, "<f4");
    msgpack::object_handle oh = msgpack::unpack(buf.data(), buf.size());
    EXPECT_THROW(
        {
            try {
                tp_serve::decode_ndarray(oh.get(), "k");
            } catch (const RequestError& e) {
                EXPECT_STREQ(e.what(), "k: numpy array map lacks 'data'");
                throw;
            }
        },
        RequestError);
}

TEST(MsgpackNumpy, FiniteChecksNameTheIndex) {
    std::vector<float> f = {1, 2, 3, 4, std::numeric_limits<float>::quiet_NaN(), 6};
    Arr a;
    a.data = bytes_of(f);
    tp_serve::NdArrayView v;
    msgpack::object_handle held;  // keeps the zone that v points into
    ASSERT_EQ(decode_error(a, &v, &held), "");
    try {
        tp_serve::finite_floats(v, "noise");
        FAIL() << "NaN accepted";
    } catch (const RequestError& e) {
        EXPECT_STREQ(e.what(), "noise: value 4 is NaN");
    }
    std::vector<double> d = {0.5, -std::numeric_limits<double>::infinity()};
    Arr b;
    b.dtype = "<f8";
    b.shape = {2};
    b.data = bytes_of(d);
    ASSERT_EQ(decode_error(b, &v, &held), "");
    try {
        tp_serve::finite_doubles(v, "state");
        FAIL() << "Inf accepted";
    } catch (const RequestError& e) {
        EXPECT_STREQ(e.what(), "state: value 1 is infinite");
    }
    EXPECT_THROW(tp_serve::finite_floats(v, "noise"), RequestError);  // f64 where f32 is required
    // unaligned data (msgpack bin has no alignment): values still read exactly
    std::vector<float> g = {1.25f, -7.5f};
    Arr c;
    c.shape = {2};
    c.data = bytes_of(g);
    ASSERT_EQ(decode_error(c, &v, &held), "");
    EXPECT_EQ(tp_serve::finite_doubles(v, "x"), (std::vector<double>{1.25, -7.5}));
}

// A request map: entries packed by the callers' lambdas.
struct Req {
    std::vector<std::pair<std::string, std::function<void(Packer&)>>> entries;
    std::string bytes() const {
        msgpack::sbuffer buf;
        Packer pk(&buf);
        pk.pack_map(static_cast<uint32_t>(entries.size()));
        for (const auto& [k, f] : entries) {
            tp_serve::pack_str(pk, k);
            f(pk);
        }
        return std::string(buf.data(), buf.size());
    }
};

tp_serve::ModelShape shape() {
    tp_serve::ModelShape s;
    s.act_window = 10;
    s.action_dim = 7;
    s.proprio_dim = 3;
    return s;
}

Arr image(int h, int w, int c, bool chw = false) {
    Arr a;
    a.dtype = "|u1";
    a.shape = chw ? std::vector<int64_t>{c, h, w} : std::vector<int64_t>{h, w, c};
    a.data.resize(static_cast<size_t>(h) * w * c);
    for (size_t i = 0; i < a.data.size(); ++i) a.data[i] = static_cast<char>(i * 7);
    return a;
}

Req good_request() {
    Req r;
    r.entries.push_back({"observation/image", [](Packer& pk) { image(4, 4, 3).pack(pk); }});
    r.entries.push_back({"observation/wrist_image", [](Packer& pk) { image(6, 6, 3).pack(pk); }});
    r.entries.push_back({"observation/state", [](Packer& pk) {
        Arr a;
        a.shape = {3};
        a.data = bytes_of(std::vector<float>{0.25f, -0.5f, 1});
        a.pack(pk);
    }});
    r.entries.push_back({"prompt", [](Packer& pk) { tp_serve::pack_str(pk, "push it"); }});
    return r;
}

std::string request_error(const std::string& bytes, const tp_serve::KeyMap& keys = {}) {
    try {
        tp_serve::decode_request(bytes.data(), bytes.size(), keys, shape());
        return "";
    } catch (const RequestError& e) {
        return e.what();
    }
}

TEST(ServeRequest, DecodesAGoodRequest) {
    const std::string b = good_request().bytes();
    tp_serve::Request r = tp_serve::decode_request(b.data(), b.size(), {}, shape());
    EXPECT_EQ(r.image.size, 4);
    EXPECT_EQ(r.wrist_image.size, 6);
    EXPECT_EQ(r.state, (std::vector<double>{0.25, -0.5, 1}));
    EXPECT_EQ(r.prompt, "push it");
    EXPECT_TRUE(r.noise.empty());
    EXPECT_EQ(r.seed, 0u);
    const std::string pixels = image(4, 4, 3).data;
    EXPECT_EQ(r.image.rgb, std::vector<uint8_t>(pixels.begin(), pixels.end()));
}

TEST(ServeRequest, ChannelsFirstImagesAreTransposed) {
    Req r = good_request();
    Arr hwc = image(4, 4, 3), chw;
    chw = hwc;
    chw.shape = {3, 4, 4};
    for (int c = 0; c < 3; ++c)
        for (int p = 0; p < 16; ++p) chw.data[c * 16 + p] = hwc.data[p * 3 + c];
    r.entries[0].second = [chw](Packer& pk) { chw.pack(pk); };
    const std::string b = r.bytes();
    EXPECT_EQ(tp_serve::decode_request(b.data(), b.size(), {}, shape()).image.rgb,
              std::vector<uint8_t>(hwc.data.begin(), hwc.data.end()));
}

TEST(ServeRequest, EveryBadInputIsNamed) {
    auto with = [](size_t i, std::function<void(Packer&)> f) {
        Req r = good_request();
        r.entries[i].second = std::move(f);
        return r.bytes();
    };
    auto without = [](size_t i) {
        Req r = good_request();
        r.entries.erase(r.entries.begin() + static_cast<long>(i));
        return r.bytes();
    };
    EXPECT_EQ(request_error(without(0)), "missing key 'observation/image' (an RGB image, uint8 H x W x 3)");
    EXPECT_NE(request_error(without(2)).find("missing key 'observation/state'"), std::string::npos);
    EXPECT_EQ(request_error(without(3)), "missing key 'prompt' (the instruction, a string)");
    EXPECT_EQ(request_error(with(0, [](Packer& pk) { image(4, 5, 3).pack(pk); })),
              "observation/image: image is 4 x 5, not square (Florence-2 needs a square token grid: crop or pad it)");
    EXPECT_EQ(request_error(with(1, [](Packer& pk) { image(4, 4, 4).pack(pk); })),
              "observation/wrist_image: shape (4, 4, 4), expected (H, W, 3) or (3, H, W) RGB");
    EXPECT_EQ(request_error(with(0, [](Packer& pk) {
                  Arr a;
                  a.shape = {2, 2, 3};
                  a.data = std::string(48, '\0');
                  a.pack(pk);
              })),
              "observation/image: dtype <f4, expected |u1 (uint8 RGB)");
    EXPECT_EQ(request_error(with(2, [](Packer& pk) {
                  Arr a;
                  a.shape = {4};
                  a.data = std::string(16, '\0');
                  a.pack(pk);
              })),
              "observation/state: shape (4,), expected (3,)");
    EXPECT_EQ(request_error(with(2, [](Packer& pk) {
                  Arr a;
                  a.shape = {3};
                  a.data = bytes_of(std::vector<float>{0, std::nanf(""), 0});
                  a.pack(pk);
              })),
              "observation/state: value 1 is NaN");
    EXPECT_EQ(request_error(with(3, [](Packer& pk) { pk.pack_int(3); })), "prompt: expected a string");
    EXPECT_EQ(request_error(with(3, [](Packer& pk) { tp_serve::pack_str(pk, "bad \xC3"); })),
              "prompt: not valid UTF-8");
    Req noisy = good_request();
    noisy.entries.push_back({"noise", [](Packer& pk) {
        Arr a;
        a.shape = {10, 6};
        a.data = std::string(240, '\0');
        a.pack(pk);
    }});
    EXPECT_EQ(request_error(noisy.bytes()), "noise: shape (10, 6), expected (10, 7)");
    Req seeded = good_request();
    seeded.entries.push_back({"seed", [](Packer& pk) { pk.pack_int(-2); }});
    EXPECT_EQ(request_error(seeded.bytes()), "seed: expected a non-negative integer");
}

TEST(ServeRequest, MalformedMessages) {
    const std::string good = good_request().bytes();
    EXPECT_NE(request_error(good.substr(0, good.size() - 3)).find("malformed msgpack"), std::string::npos);
    EXPECT_EQ(request_error(good + "x"), "malformed msgpack: 1 bytes after the request map");
    EXPECT_NE(request_error(std::string("\xc1", 1)).find("malformed msgpack"), std::string::npos);
    EXPECT_EQ(request_error(std::string("\x93\x01\x02\x03", 4)), "the request must be a msgpack map (a dict)");
    // A 5-byte message claiming 2^32 - 1 array entries: refused by the unpack limits, nothing allocated for it.
    EXPECT_NE(request_error(std::string("\xdd\xff\xff\xff\xff", 5)).find("malformed msgpack"), std::string::npos);
    // Deep nesting beyond the depth limit.
    EXPECT_NE(request_error(std::string(20, '\x91') + "\x01").find("malformed msgpack"), std::string::npos);
    EXPECT_EQ(request_error(""), request_error(std::string()));
    EXPECT_NE(request_error("").find("malformed msgpack"), std::string::npos);
}

TEST(ServeRequest, KeyMapAndNestedLookup) {
    tp_serve::KeyMap keys;
    tp_serve::parse_key_map("image=cams/high,prompt=task", keys);
    EXPECT_EQ(keys.image, "cams/high");
    EXPECT_EQ(keys.prompt, "task");
    EXPECT_EQ(keys.state, "observation/state");
    EXPECT_THROW(tp_serve::parse_key_map("camera=x", keys), RequestError);
    EXPECT_THROW(tp_serve::parse_key_map("image=", keys), RequestError);
    EXPECT_THROW(tp_serve::parse_key_map("image=a,image=b", keys), RequestError);
    EXPECT_EQ(keys.image, "cams/high");  // a spec that fails changes nothing
    // {"cams": {"high": img}, "task": "...", ...}: found through the nested map
    Req r = good_request();
    r.entries[0] = {"cams", [](Packer& pk) {
        pk.pack_map(1);
        tp_serve::pack_str(pk, "high");
        image(4, 4, 3).pack(pk);
    }};
    r.entries[3].first = "task";
    EXPECT_EQ(request_error(r.bytes(), keys), "");
    EXPECT_EQ(request_error(r.bytes()), "missing key 'observation/image' (an RGB image, uint8 H x W x 3)");
}

TEST(ServeReply, WritesOpenpiLayoutWithBinKeys) {
    tp_serve::Prediction p;
    for (int i = 0; i < 70; ++i) p.actions.push_back(0.01f * i);
    p.kept = {1, 5};
    p.kept_instruction = {1};
    p.kept_proprio = {5};
    p.timing_ms = {{"infer_ms", 12.5}};
    const std::string b = tp_serve::encode_reply(p, shape());
    msgpack::object_handle oh = msgpack::unpack(b.data(), b.size());
    const msgpack::object* actions = tp_serve::map_find(oh.get(), "actions");
    ASSERT_NE(actions, nullptr);
    // openpi's unpacker looks up b"__ndarray__": the keys must be bin
    ASSERT_EQ(actions->type, msgpack::type::MAP);
    for (uint32_t i = 0; i < actions->via.map.size; ++i) EXPECT_EQ(actions->via.map.ptr[i].key.type, msgpack::type::BIN);
    tp_serve::NdArrayView v = tp_serve::decode_ndarray(*actions, "actions");
    EXPECT_EQ(v.shape, (std::vector<int64_t>{10, 7}));
    EXPECT_EQ(tp_serve::finite_floats(v, "actions"), p.actions);
    const msgpack::object* kept = tp_serve::map_find(oh.get(), "kept");
    ASSERT_NE(kept, nullptr);
    tp_serve::NdArrayView k = tp_serve::decode_ndarray(*tp_serve::map_find(*kept, "union"), "kept");
    EXPECT_EQ(k.dtype, tp_serve::Dtype::I32);
    EXPECT_EQ(k.count(), 2);
    const msgpack::object* t = tp_serve::map_find(*tp_serve::map_find(oh.get(), "server_timing"), "infer_ms");
    ASSERT_NE(t, nullptr);
    EXPECT_EQ(t->via.f64, 12.5);
}

}  // namespace
