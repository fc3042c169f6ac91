// The request / reply / metadata messages of `thinkproprio serve` (docs/serve.md): openpi's websocket policy
// protocol with msgpack-numpy arrays. decode_request checks everything a predict needs before any model work, so a
// bad request costs a parse and gets a RequestError naming the key; the runtime's own checks stay behind it.
#pragma once
#include <cstddef>
#include <cstdint>
#include <map>
#include <string>
#include <vector>

#include "server/msgpack_numpy.h"

namespace tp_serve {

// Where each input is found in a request. Defaults are openpi's LIBERO keys; --keys ROLE=KEY,... changes them.
// A key is looked up as it is, and when absent, as a path through nested maps split at '/'
// ("observation/image" finds {"observation": {"image": ...}} too).
struct KeyMap {
    std::string image = "observation/image";              // static view
    std::string wrist_image = "observation/wrist_image";  // gripper view
    std::string state = "observation/state";              // proprio
    std::string prompt = "prompt";
    std::string noise = "noise";
    std::string seed = "seed";
};
// Parses "image=cam_high,state=qpos" (roles: image, wrist_image, state, prompt, noise, seed) onto keys; throws
// RequestError with the reason on an unknown role, an empty key or a repeated role (keys then unchanged).
void parse_key_map(const std::string& spec, KeyMap& keys);

// What the loaded model expects (from the C API).
struct ModelShape {
    int act_window = 0, action_dim = 0, proprio_dim = 0;
};

struct RgbImage {
    std::vector<uint8_t> rgb;  // size x size x 3, packed
    int size = 0;
};

struct Request {
    RgbImage image, wrist_image;
    std::string prompt;
    std::vector<double> state;  // proprio_dim values (empty for a FLOWER-mode model)
    std::vector<float> noise;   // act_window x action_dim, or empty: drawn from seed
    uint64_t seed = 0;
};

// Decodes one request message (a msgpack map). Throws RequestError for malformed msgpack, a missing key, a wrong
// dtype or shape, a non-square image, NaN / Inf, a bad seed.
Request decode_request(const char* data, size_t size, const KeyMap& keys, const ModelShape& shape);

// What a predict produced, for the reply.
struct Prediction {
    std::vector<float> actions;  // act_window x action_dim
    std::vector<int32_t> kept, kept_instruction, kept_proprio;
    std::vector<std::pair<std::string, double>> timing_ms;  // server_timing entries, in order
};
// {"actions": f32 ndarray (T, A), "kept": {"union", "instruction", "proprio": i32 ndarrays},
//  "server_timing": {name: ms, ...}}.
std::string encode_reply(const Prediction& p, const ModelShape& shape);

// The metadata map sent on connect: string and integer entries, in order.
struct MetaEntry {
    std::string key;
    bool is_int;
    int64_t i;
    std::string s;
};
std::string encode_metadata(const std::vector<MetaEntry>& entries, const KeyMap& keys);

}  // namespace tp_serve
