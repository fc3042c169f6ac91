#include "server/protocol.h"

#include <cstring>
#include <set>

namespace tp_serve {
namespace {

// The value under key: the key as it is, else a path of nested maps split at '/'.
const msgpack::object* lookup(const msgpack::object& root, const std::string& key) {
    if (const msgpack::object* v = map_find(root, key)) return v;
    const msgpack::object* node = &root;
    size_t start = 0;
    while (node && start <= key.size()) {
        size_t slash = key.find('/', start);
        if (slash == std::string::npos) slash = key.size();
        node = map_find(*node, key.substr(start, slash - start));
        start = slash + 1;
    }
    return node;
}

bool valid_utf8(const std::string& s) {
    size_t i = 0;
    while (i < s.size()) {
        const unsigned char c = static_cast<unsigned char>(s[i]);
        size_t n = c < 0x80 ? 1 : (c >> 5) == 0x6 ? 2 : (c >> 4) == 0xE ? 3 : (c >> 3) == 0x1E ? 4 : 0;
        if (n == 0 || i + n > s.size()) return false;
        uint32_t cp = n == 1 ? c : n == 2 ? (c & 0x1F) : n == 3 ? (c & 0x0F) : (c & 0x07);
        for (size_t k = 1; k < n; ++k) {
            const unsigned char d = static_cast<unsigned char>(s[i + k]);
            if ((d >> 6) != 0x2) return false;
            cp = (cp << 6) | (d & 0x3F);
        }
        if ((n == 2 && cp < 0x80) || (n == 3 && cp < 0x800) || (n == 4 && (cp < 0x10000 || cp > 0x10FFFF)) ||
            (cp >= 0xD800 && cp <= 0xDFFF))
            return false;
        i += n;
    }
    return true;
}

RgbImage decode_image(const msgpack::object& root, const std::string& key) {
    const msgpack::object* o = lookup(root, key);
    if (!o) throw RequestError("missing key '" + key + "' (an RGB image, uint8 H x W x 3)");
    const NdArrayView a = decode_ndarray(*o, key);
    if (a.dtype != Dtype::U8)
        throw RequestError(key + ": dtype " + std::string(dtype_string(a.dtype)) + ", expected |u1 (uint8 RGB)");
    // H x W x 3 (openpi's LIBERO clients) or 3 x H x W (its ALOHA clients send channels first).
    const bool hwc = a.shape.size() == 3 && a.shape[2] == 3;
    const bool chw = !hwc && a.shape.size() == 3 && a.shape[0] == 3;
    if (!hwc && !chw)
        throw RequestError(key + ": shape " + shape_text(a.shape) + ", expected (H, W, 3) or (3, H, W) RGB");
    const int64_t h = hwc ? a.shape[0] : a.shape[1], w = hwc ? a.shape[1] : a.shape[2];
    if (h != w)
        throw RequestError(key + ": image is " + std::to_string(h) + " x " + std::to_string(w) +
                           ", not square (Florence-2 needs a square token grid: crop or pad it)");
    if (h < 1) throw RequestError(key + ": image is empty");
    RgbImage img;
    img.size = static_cast<int>(h);
    img.rgb.resize(a.bytes);
    if (hwc) {
        std::memcpy(img.rgb.data(), a.data, a.bytes);
    } else {
        const size_t plane = static_cast<size_t>(h) * w;
        for (size_t p = 0; p < plane; ++p)
            for (int c = 0; c < 3; ++c) img.rgb[p * 3 + c] = static_cast<uint8_t>(a.data[c * plane + p]);
    }
    return img;
}

}  // namespace

void parse_key_map(const std::string& spec, KeyMap& out) {
    KeyMap keys = out;  // (out changes only when the whole spec parses)
    std::set<std::string> seen;
    size_t start = 0;
    while (start <= spec.size()) {
        size_t comma = spec.find(',', start);
        if (comma == std::string::npos) comma = spec.size();
        const std::string item = spec.substr(start, comma - start);
        start = comma + 1;
        if (item.empty()) continue;
        const size_t eq = item.find('=');
        if (eq == std::string::npos || eq + 1 == item.size())
            throw RequestError("'" + item + "' is not ROLE=KEY");
        const std::string role = item.substr(0, eq), key = item.substr(eq + 1);
        if (!seen.insert(role).second) throw RequestError("role '" + role + "' given twice");
        std::string* slot = role == "image" ? &keys.image : role == "wrist_image" ? &keys.wrist_image
                            : role == "state" ? &keys.state : role == "prompt" ? &keys.prompt
                            : role == "noise" ? &keys.noise : role == "seed" ? &keys.seed : nullptr;
        if (!slot)
            throw RequestError("unknown role '" + role + "' (roles: image, wrist_image, state, prompt, noise, seed)");
        *slot = key;
    }
    out = keys;
}

Request decode_request(const char* data, size_t size, const KeyMap& keys, const ModelShape& shape) {
    msgpack::object_handle oh;
    size_t offset = 0;
    try {
        // Reference str / bin payloads in place (no copy into the zone): data outlives this call's views.
        oh = msgpack::unpack(data, size, offset, [](msgpack::type::object_type, size_t, void*) { return true; },
                             nullptr, request_unpack_limit(size));
    } catch (const std::exception& e) {
        throw RequestError(std::string("malformed msgpack: ") + e.what());
    }
    if (offset != size)
        throw RequestError("malformed msgpack: " + std::to_string(size - offset) + " bytes after the request map");
    const msgpack::object& root = oh.get();
    if (root.type != msgpack::type::MAP) throw RequestError("the request must be a msgpack map (a dict)");

    Request r;
    r.image = decode_image(root, keys.image);
    r.wrist_image = decode_image(root, keys.wrist_image);

    const msgpack::object* prompt = lookup(root, keys.prompt);
    if (!prompt) throw RequestError("missing key '" + keys.prompt + "' (the instruction, a string)");
    if (!object_text(unwrap_npgeneric(*prompt), r.prompt))
        throw RequestError(keys.prompt + ": expected a string");
    if (!valid_utf8(r.prompt)) throw RequestError(keys.prompt + ": not valid UTF-8");

    if (shape.proprio_dim > 0) {
        const msgpack::object* st = lookup(root, keys.state);
        if (!st)
            throw RequestError("missing key '" + keys.state + "' (the robot state, float32 or float64, " +
                               std::to_string(shape.proprio_dim) + " values)");
        const NdArrayView a = decode_ndarray(*st, keys.state);
        if (a.shape.size() != 1 || a.shape[0] != shape.proprio_dim)
            throw RequestError(keys.state + ": shape " + shape_text(a.shape) + ", expected (" +
                               std::to_string(shape.proprio_dim) + ",)");
        r.state = finite_doubles(a, keys.state);
    }  // a FLOWER-mode model takes no state: one sent anyway is ignored

    if (const msgpack::object* nz = lookup(root, keys.noise); nz && nz->type != msgpack::type::NIL) {
        const NdArrayView a = decode_ndarray(*nz, keys.noise);
        if (a.shape.size() != 2 || a.shape[0] != shape.act_window || a.shape[1] != shape.action_dim)
            throw RequestError(keys.noise + ": shape " + shape_text(a.shape) + ", expected (" +
                               std::to_string(shape.act_window) + ", " + std::to_string(shape.action_dim) + ")");
        r.noise = finite_floats(a, keys.noise);
    }
    if (const msgpack::object* sd = lookup(root, keys.seed); sd && sd->type != msgpack::type::NIL) {
        const msgpack::object& v = unwrap_npgeneric(*sd);
        if (v.type != msgpack::type::POSITIVE_INTEGER)
            throw RequestError(keys.seed + ": expected a non-negative integer");
        r.seed = v.via.u64;
    }
    return r;
}

std::string encode_reply(const Prediction& p, const ModelShape& shape) {
    msgpack::sbuffer buf;
    msgpack::packer<msgpack::sbuffer> pk(&buf);
    pk.pack_map(3);
    pack_str(pk, "actions");
    pack_ndarray(pk, Dtype::F32, {shape.act_window, shape.action_dim}, p.actions.data(), p.actions.size() * 4);
    pack_str(pk, "kept");
    pk.pack_map(3);
    const std::pair<const char*, const std::vector<int32_t>*> kept[] = {
        {"union", &p.kept}, {"instruction", &p.kept_instruction}, {"proprio", &p.kept_proprio}};
    for (const auto& [name, v] : kept) {
        pack_str(pk, name);
        pack_ndarray(pk, Dtype::I32, {static_cast<int64_t>(v->size())}, v->data(), v->size() * 4);
    }
    pack_str(pk, "server_timing");
    pk.pack_map(static_cast<uint32_t>(p.timing_ms.size()));
    for (const auto& [name, ms] : p.timing_ms) {
        pack_str(pk, name);
        pk.pack_double(ms);
    }
    return std::string(buf.data(), buf.size());
}

std::string encode_metadata(const std::vector<MetaEntry>& entries, const KeyMap& keys) {
    msgpack::sbuffer buf;
    msgpack::packer<msgpack::sbuffer> pk(&buf);
    pk.pack_map(static_cast<uint32_t>(entries.size() + 1));
    for (const MetaEntry& e : entries) {
        pack_str(pk, e.key);
        if (e.is_int) pk.pack_int64(e.i);
        else pack_str(pk, e.s);
    }
    pack_str(pk, "keys");
    const std::pair<const char*, const std::string*> roles[] = {
        {"image", &keys.image}, {"wrist_image", &keys.wrist_image}, {"state", &keys.state},
        {"prompt", &keys.prompt}, {"noise", &keys.noise}, {"seed", &keys.seed}};
    pk.pack_map(6);
    for (const auto& [role, key] : roles) {
        pack_str(pk, role);
        pack_str(pk, *key);
    }
    return std::string(buf.data(), buf.size());
}

}  // namespace tp_serve
