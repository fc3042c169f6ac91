// The request parser of `thinkproprio serve` (server/protocol.cpp, server/msgpack_numpy.cpp): the bytes of one
// websocket message from the network, through msgpack-cxx's unpack (with the request limits), the key lookup
// (nested paths), the msgpack-numpy arrays (marker, dtype, shape, byte count), the images (HWC / CHW, square), the
// prompt's UTF-8 check, state, noise and seed. Twice: for a ThinkProprio-mode model (state required) and a
// FLOWER-mode one (state ignored).
#include "server/protocol.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
    static const tp_serve::KeyMap keys;  // openpi's LIBERO keys, the defaults of serve
    for (int proprio_dim : {8, 0}) {
        tp_serve::ModelShape shape;
        shape.act_window = 10;
        shape.action_dim = 7;
        shape.proprio_dim = proprio_dim;
        try {
            (void)tp_serve::decode_request(reinterpret_cast<const char*>(data), size, keys, shape);
        } catch (const tp_serve::RequestError&) {
        }
    }
    return 0;
}
