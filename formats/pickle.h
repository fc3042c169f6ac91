// A restricted pickle reader and a small pickle writer, enough for what torch.save writes (protocol 2, plus the
// protocol 3/4 opcodes of newer writers). The reader executes nothing: it builds plain values (None, bool, int,
// float, str, bytes, list, tuple, dict) and recognises a fixed list of globals, whose "calls" (REDUCE / NEWOBJ) it
// interprets itself. Any other global is an error naming it. Tensors become Tensor values that refer to a storage by
// its persistent id; the caller resolves and bounds-checks them.
#pragma once
#include <cstdint>
#include <deque>
#include <memory>
#include <optional>
#include <string>
#include <unordered_map>
#include <utility>
#include <vector>

#include <nlohmann/json.hpp>

#include "formats/checkpoint.h"

namespace tp::pickle {

// The globals a pickle may name. Everything else is refused.
enum class GlobalId : uint8_t {
    OrderedDict,                // collections.OrderedDict -> Dict
    RebuildTensorV2,            // torch._utils._rebuild_tensor_v2 -> Tensor
    RebuildParameter,           // torch._utils._rebuild_parameter -> its tensor
    RebuildParameterWithState,  // torch._utils._rebuild_parameter_with_state -> its tensor
    StorageType,                // torch.FloatStorage, ... (only as the storage type of a persistent id)
    TorchSize,                  // torch.Size -> Tuple
    Set,                        // builtins.set / __builtin__.set -> List
    FrozenSet,                  // builtins.frozenset / __builtin__.frozenset -> List
    CodecsEncode,               // _codecs.encode(str, 'latin1') -> Bytes (protocol 2 spelling of bytes)
};

// Returns the list of allowed globals as "module.name" strings (for docs and error messages).
const std::vector<std::string>& allowed_globals();

struct TensorInfo {
    // persistent id ('storage', storage_type, key, location, numel)
    DType dtype = DType::F32;
    std::string key;
    std::string location;
    int64_t storage_numel = 0;
    // _rebuild_tensor_v2 arguments
    int64_t offset = 0;
    std::vector<int64_t> shape, strides;
    bool requires_grad = false;
};

struct Value {
    // Opaque: an object built from a global outside the allow-list, only in the opt-in lenient mode (nothing is
    // called; its arguments, items and state are dropped).
    enum class Kind : uint8_t { None, Bool, Int, BigInt, Float, Str, Bytes, List, Tuple, Dict, Global, Storage, Tensor, Opaque };
    Kind kind = Kind::None;
    bool b = false;
    int64_t i = 0;        // Int
    double f = 0.0;       // Float
    std::string s;        // Str (UTF-8), Bytes, Global / Opaque ("module.name"), BigInt (little-endian two's complement)
    GlobalId global{};    // Global
    std::vector<Value*> items;                       // List, Tuple
    std::vector<std::pair<Value*, Value*>> entries;  // Dict, insertion order
    std::unique_ptr<std::unordered_map<std::string, size_t>> index;  // Dict: hashable key -> entries slot
    std::unique_ptr<TensorInfo> tensor;              // Storage (key fields only), Tensor

    const char* kind_name() const;
    // Dict lookup of a str key; nullptr when absent or not a Dict.
    const Value* get(const std::string& key) const;
};

struct Document {
    std::deque<Value> arena;  // owns every value (pickles can share and even cycle)
    Value* root = nullptr;
};

struct UnpickleOptions {
    // false (default): a global outside the allow-list is an error naming it. true: it becomes an Opaque value and
    // is listed in `unknown_globals`; torch storage types outside the list stay errors (their tensors are unreadable).
    bool allow_unknown_globals = false;
    std::vector<std::string>* unknown_globals = nullptr;
};

// Parses a pickle. `what` names the source in every error (the checkpoint path). Throws tp::Error.
std::unique_ptr<Document> unpickle(const uint8_t* data, size_t size, const std::string& what,
                                   const UnpickleOptions& options = {});

// Converts plain data (None, bool, int, float, str, list, tuple, str-keyed dict) to JSON. Values that are not plain
// data (tensors, bytes, big ints, non-str keys, invalid UTF-8, cycles, too deep) are skipped: a dict key is dropped
// and a list that holds one is dropped whole; each skip adds a line to `skipped` with its path.
std::optional<nlohmann::json> to_json(const Value* v, const std::string& path, std::vector<std::string>* skipped);

// Writes protocol-2 pickles the way CPython's pickle.Pickler does (memo numbering, batching of SETITEMS / APPENDS in
// 1000s, TUPLE1-3, BININT1/BININT2/BININT/LONG1), so output can be byte-identical to torch.save's.
class Writer {
public:
    std::string& out() { return out_; }
    void proto();
    void stop();
    void mark();
    void none();
    void boolean(bool v);
    void integer(int64_t v);
    void uinteger(uint64_t v);
    void real(double v);
    // A str; `shared` strings are memoised by value (like a Python constant that is the same object each time).
    void str(const std::string& s, bool shared = false);
    void global(const std::string& module, const std::string& name);  // memoised by name
    void empty_tuple();
    void tuple(size_t n);  // after n items: TUPLE1/2/3 (or MARK ... TUPLE: call mark() before the items when n > 3)
    void empty_dict();
    void empty_list();
    void setitem();
    void setitems();
    void append();
    void appends();
    void reduce();
    void binpersid();
    void put();  // memoise the top of the stack (BINPUT / LONG_BINPUT)
    // A JSON value as Python would pickle json.loads() of it (dict, list, str, int, float, bool, None).
    void json(const nlohmann::json& j);

private:
    void get(uint32_t idx);
    std::string out_;
    uint32_t next_memo_ = 0;
    std::unordered_map<std::string, uint32_t> globals_, shared_;
};

}  // namespace tp::pickle
