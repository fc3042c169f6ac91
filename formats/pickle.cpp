// Restricted unpickler and CPython-compatible protocol-2 pickler (see pickle.h).
#include "formats/pickle.h"

#include <cmath>
#include <cstring>
#include <limits>
#include <set>

#include "base/error.h"

namespace tp::pickle {

namespace {

struct AllowedGlobal {
    const char* module;
    const char* name;
    GlobalId id;
    DType dtype;
};

const AllowedGlobal kAllowed[] = {
    {"collections", "OrderedDict", GlobalId::OrderedDict, DType::F32},
    {"torch._utils", "_rebuild_tensor_v2", GlobalId::RebuildTensorV2, DType::F32},
    {"torch._utils", "_rebuild_parameter", GlobalId::RebuildParameter, DType::F32},
    {"torch._utils", "_rebuild_parameter_with_state", GlobalId::RebuildParameterWithState, DType::F32},
    {"torch", "FloatStorage", GlobalId::StorageType, DType::F32},
    {"torch", "HalfStorage", GlobalId::StorageType, DType::F16},
    {"torch", "BFloat16Storage", GlobalId::StorageType, DType::BF16},
    {"torch", "DoubleStorage", GlobalId::StorageType, DType::F64},
    {"torch", "LongStorage", GlobalId::StorageType, DType::I64},
    {"torch", "IntStorage", GlobalId::StorageType, DType::I32},
    {"torch", "ShortStorage", GlobalId::StorageType, DType::I16},
    {"torch", "CharStorage", GlobalId::StorageType, DType::I8},
    {"torch", "ByteStorage", GlobalId::StorageType, DType::U8},
    {"torch", "BoolStorage", GlobalId::StorageType, DType::BOOL},
    {"torch", "Size", GlobalId::TorchSize, DType::F32},
    {"builtins", "set", GlobalId::Set, DType::F32},
    {"builtins", "frozenset", GlobalId::FrozenSet, DType::F32},
    // Python 3 pickles builtins under their Python 2 module name at protocol <= 2 (fix_imports).
    {"__builtin__", "set", GlobalId::Set, DType::F32},
    {"__builtin__", "frozenset", GlobalId::FrozenSet, DType::F32},
    {"_codecs", "encode", GlobalId::CodecsEncode, DType::F32},
};

// Opcodes (CPython Lib/pickle.py names).
enum Op : uint8_t {
    MARK = '(', STOP = '.', POP = '0', POP_MARK = '1', DUP = '2', BININT = 'J', BININT1 = 'K', BININT2 = 'M',
    NONE = 'N', BINPERSID = 'Q', REDUCE = 'R', BINSTRING = 'T', SHORT_BINSTRING = 'U', BINUNICODE = 'X',
    APPEND = 'a', BUILD = 'b', GLOBAL = 'c', DICT = 'd', EMPTY_DICT = '}', APPENDS = 'e', BINGET = 'h',
    LONG_BINGET = 'j', LIST = 'l', EMPTY_LIST = ']', BINPUT = 'q', LONG_BINPUT = 'r', SETITEM = 's', TUPLE = 't',
    EMPTY_TUPLE = ')', SETITEMS = 'u', BINFLOAT = 'G',
    PROTO = 0x80, NEWOBJ = 0x81, TUPLE1 = 0x85, TUPLE2 = 0x86, TUPLE3 = 0x87, NEWTRUE = 0x88, NEWFALSE = 0x89,
    LONG1 = 0x8a, LONG4 = 0x8b,
    BINBYTES = 'B', SHORT_BINBYTES = 'C',
    SHORT_BINUNICODE = 0x8c, BINUNICODE8 = 0x8d, BINBYTES8 = 0x8e, EMPTY_SET = 0x8f, ADDITEMS = 0x90,
    FROZENSET = 0x91, NEWOBJ_EX = 0x92, STACK_GLOBAL = 0x93, MEMOIZE = 0x94, FRAME = 0x95,
};

bool valid_utf8(const std::string& s) {
    size_t i = 0, n = s.size();
    while (i < n) {
        unsigned char c = static_cast<unsigned char>(s[i]);
        size_t len;
        uint32_t cp;
        if (c < 0x80) {
            ++i;
            continue;
        } else if ((c & 0xe0) == 0xc0) {
            len = 2;
            cp = c & 0x1f;
        } else if ((c & 0xf0) == 0xe0) {
            len = 3;
            cp = c & 0x0f;
        } else if ((c & 0xf8) == 0xf0) {
            len = 4;
            cp = c & 0x07;
        } else {
            return false;
        }
        if (i + len > n) return false;
        for (size_t k = 1; k < len; ++k) {
            unsigned char cc = static_cast<unsigned char>(s[i + k]);
            if ((cc & 0xc0) != 0x80) return false;
            cp = (cp << 6) | (cc & 0x3f);
        }
        if ((len == 2 && cp < 0x80) || (len == 3 && cp < 0x800) || (len == 4 && (cp < 0x10000 || cp > 0x10ffff)))
            return false;
        if (cp >= 0xd800 && cp <= 0xdfff) return false;
        i += len;
    }
    return true;
}

std::string latin1_to_utf8(const uint8_t* p, size_t n) {
    std::string s;
    s.reserve(n);
    for (size_t i = 0; i < n; ++i) {
        if (p[i] < 0x80) {
            s.push_back(static_cast<char>(p[i]));
        } else {
            s.push_back(static_cast<char>(0xc0 | (p[i] >> 6)));
            s.push_back(static_cast<char>(0x80 | (p[i] & 0x3f)));
        }
    }
    return s;
}

class Reader {
public:
    Reader(const uint8_t* data, size_t size, const std::string& what, const UnpickleOptions& opt)
        : p_(data), n_(size), what_(what), opt_(opt) {}

    std::unique_ptr<Document> run() {
        doc_ = std::make_unique<Document>();
        while (true) {
            if (pos_ >= n_) err("pickle ends without STOP (truncated data.pkl?)");
            op_pos_ = pos_;
            const uint8_t op = p_[pos_++];
            switch (op) {
                case PROTO: {
                    uint8_t v = u8();
                    if (v > 5) err("unsupported pickle protocol ", int(v));
                    break;
                }
                case FRAME: (void)take(8); break;
                case STOP: {
                    Value* root = pop();
                    doc_->root = root;
                    return std::move(doc_);
                }
                case MARK: marks_.push_back(stack_.size()); break;
                case POP:
                    if (!marks_.empty() && marks_.back() == stack_.size()) marks_.pop_back();
                    else pop();
                    break;
                case POP_MARK: (void)pop_mark(); break;
                case DUP: push(top()); break;
                case NONE: push(make(Value::Kind::None)); break;
                case NEWTRUE:
                case NEWFALSE: {
                    Value* v = make(Value::Kind::Bool);
                    v->b = (op == NEWTRUE);
                    push(v);
                    break;
                }
                case BININT: {
                    int32_t x;
                    std::memcpy(&x, take(4), 4);
                    push_int(x);
                    break;
                }
                case BININT1: push_int(u8()); break;
                case BININT2: {
                    const uint8_t* b = take(2);
                    push_int(b[0] | (b[1] << 8));
                    break;
                }
                case LONG1: push_long(u8()); break;
                case LONG4: {
                    int32_t len;
                    std::memcpy(&len, take(4), 4);
                    if (len < 0) err("negative LONG4 length");
                    push_long(static_cast<size_t>(len));
                    break;
                }
                case BINFLOAT: {
                    const uint8_t* b = take(8);
                    uint64_t bits = 0;
                    for (int i = 0; i < 8; ++i) bits = (bits << 8) | b[i];
                    Value* v = make(Value::Kind::Float);
                    std::memcpy(&v->f, &bits, 8);
                    push(v);
                    break;
                }
                case BINUNICODE: push_str(u32(), Value::Kind::Str); break;
                case SHORT_BINUNICODE: push_str(u8(), Value::Kind::Str); break;
                case BINUNICODE8: push_str(u64(), Value::Kind::Str); break;
                case BINBYTES: push_str(u32(), Value::Kind::Bytes); break;
                case SHORT_BINBYTES: push_str(u8(), Value::Kind::Bytes); break;
                case BINBYTES8: push_str(u64(), Value::Kind::Bytes); break;
                case BINSTRING:
                case SHORT_BINSTRING: {
                    // Python 2 str; torch.load decodes it as text. Kept as latin-1 -> UTF-8 so no byte is lost.
                    size_t len;
                    if (op == BINSTRING) {
                        int32_t l;
                        std::memcpy(&l, take(4), 4);
                        if (l < 0) err("negative BINSTRING length");
                        len = static_cast<size_t>(l);
                    } else {
                        len = u8();
                    }
                    const uint8_t* b = take(len);
                    Value* v = make(Value::Kind::Str);
                    v->s = latin1_to_utf8(b, len);
                    push(v);
                    break;
                }
                case EMPTY_DICT: push(make(Value::Kind::Dict)); break;
                case EMPTY_LIST:
                case EMPTY_SET: push(make(Value::Kind::List)); break;
                case EMPTY_TUPLE: push(make(Value::Kind::Tuple)); break;
                case DICT: {
                    std::vector<Value*> xs = pop_mark();
                    if (xs.size() % 2) err("DICT with an odd number of items");
                    Value* d = make(Value::Kind::Dict);
                    for (size_t i = 0; i < xs.size(); i += 2) setitem(d, xs[i], xs[i + 1]);
                    push(d);
                    break;
                }
                case LIST:
                case FROZENSET: {
                    Value* l = make(Value::Kind::List);
                    l->items = pop_mark();
                    push(l);
                    break;
                }
                case TUPLE: {
                    Value* t = make(Value::Kind::Tuple);
                    t->items = pop_mark();
                    push(t);
                    break;
                }
                case TUPLE1:
                case TUPLE2:
                case TUPLE3: {
                    size_t k = op - TUPLE1 + 1;
                    if (stack_.size() < k + floor()) err("stack underflow");
                    Value* t = make(Value::Kind::Tuple);
                    t->items.assign(stack_.end() - k, stack_.end());
                    stack_.resize(stack_.size() - k);
                    push(t);
                    break;
                }
                case APPEND: {
                    Value* x = pop();
                    Value* l = top();
                    if (l->kind == Value::Kind::Opaque) break;
                    if (l->kind != Value::Kind::List) err("APPEND to a ", l->kind_name());
                    l->items.push_back(x);
                    break;
                }
                case APPENDS:
                case ADDITEMS: {
                    std::vector<Value*> xs = pop_mark();
                    Value* l = top();
                    if (l->kind == Value::Kind::Opaque) break;
                    if (l->kind != Value::Kind::List) err(op == APPENDS ? "APPENDS" : "ADDITEMS", " to a ", l->kind_name());
                    l->items.insert(l->items.end(), xs.begin(), xs.end());
                    break;
                }
                case SETITEM: {
                    Value* v = pop();
                    Value* k = pop();
                    Value* d = top();
                    if (d->kind == Value::Kind::Opaque) break;
                    if (d->kind != Value::Kind::Dict) err("SETITEM on a ", d->kind_name());
                    setitem(d, k, v);
                    break;
                }
                case SETITEMS: {
                    std::vector<Value*> xs = pop_mark();
                    if (xs.size() % 2) err("SETITEMS with an odd number of items");
                    Value* d = top();
                    if (d->kind == Value::Kind::Opaque) break;
                    if (d->kind != Value::Kind::Dict) err("SETITEMS on a ", d->kind_name());
                    for (size_t i = 0; i < xs.size(); i += 2) setitem(d, xs[i], xs[i + 1]);
                    break;
                }
                case BINPUT: memo_[u8()] = top(); break;
                case LONG_BINPUT: memo_[u32()] = top(); break;
                case MEMOIZE: memo_[static_cast<uint64_t>(memo_.size())] = top(); break;
                case BINGET: push(memo_get(u8())); break;
                case LONG_BINGET: push(memo_get(u32())); break;
                case GLOBAL: {
                    std::string module = line(), name = line();
                    push(make_global(module, name));
                    break;
                }
                case STACK_GLOBAL: {
                    Value* name = pop();
                    Value* module = pop();
                    if (name->kind != Value::Kind::Str || module->kind != Value::Kind::Str)
                        err("STACK_GLOBAL needs two str");
                    push(make_global(module->s, name->s));
                    break;
                }
                case REDUCE: {
                    Value* args = pop();
                    Value* fn = pop();
                    push(call(fn, args, "REDUCE"));
                    break;
                }
                case NEWOBJ: {
                    Value* args = pop();
                    Value* cls = pop();
                    push(newobj(cls, args));
                    break;
                }
                case NEWOBJ_EX: {
                    Value* kwargs = pop();
                    Value* args = pop();
                    Value* cls = pop();
                    if (kwargs->kind != Value::Kind::Dict || !kwargs->entries.empty())
                        err("NEWOBJ_EX with keyword arguments is not supported");
                    push(newobj(cls, args));
                    break;
                }
                case BUILD: {
                    // Object state (e.g. an OrderedDict's _metadata): data we do not need; nothing is applied.
                    (void)pop();
                    (void)top();
                    break;
                }
                case BINPERSID: push(persistent(pop())); break;
                default: {
                    char buf[8];
                    std::snprintf(buf, sizeof buf, "0x%02x", op);
                    err("unsupported pickle opcode ", buf,
                        (op >= 0x20 && op < 0x7f) ? std::string(" '") + char(op) + "'" : std::string());
                }
            }
        }
    }

private:
    template <typename... Args>
    [[noreturn]] void err(const Args&... args) const {
        fail(what_, ": data.pkl offset ", op_pos_, ": ", args...);
    }

    const uint8_t* take(size_t k) {
        if (k > n_ - pos_) err("pickle truncated (needs ", k, " more bytes, ", n_ - pos_, " left)");
        const uint8_t* b = p_ + pos_;
        pos_ += k;
        return b;
    }
    uint8_t u8() { return *take(1); }
    uint32_t u32() {
        const uint8_t* b = take(4);
        return uint32_t(b[0]) | (uint32_t(b[1]) << 8) | (uint32_t(b[2]) << 16) | (uint32_t(b[3]) << 24);
    }
    uint64_t u64() {
        const uint8_t* b = take(8);
        uint64_t x = 0;
        for (int i = 7; i >= 0; --i) x = (x << 8) | b[i];
        return x;
    }
    std::string line() {
        size_t start = pos_;
        while (pos_ < n_ && p_[pos_] != '\n') {
            if (pos_ - start > 512) err("GLOBAL name too long");
            ++pos_;
        }
        if (pos_ >= n_) err("pickle truncated inside GLOBAL");
        std::string s(reinterpret_cast<const char*>(p_ + start), pos_ - start);
        ++pos_;
        return s;
    }

    Value* make(Value::Kind k) {
        doc_->arena.emplace_back();
        Value* v = &doc_->arena.back();
        v->kind = k;
        return v;
    }
    size_t floor() const { return marks_.empty() ? 0 : marks_.back(); }
    void push(Value* v) { stack_.push_back(v); }
    Value* pop() {
        if (stack_.size() <= floor()) err("stack underflow");
        Value* v = stack_.back();
        stack_.pop_back();
        return v;
    }
    Value* top() {
        if (stack_.size() <= floor()) err("stack underflow");
        return stack_.back();
    }
    std::vector<Value*> pop_mark() {
        if (marks_.empty()) err("no MARK on the stack");
        size_t m = marks_.back();
        marks_.pop_back();
        std::vector<Value*> xs(stack_.begin() + static_cast<ptrdiff_t>(m), stack_.end());
        stack_.resize(m);
        return xs;
    }
    Value* memo_get(uint64_t idx) {
        auto it = memo_.find(idx);
        if (it == memo_.end()) err("memo index ", idx, " was never stored");
        return it->second;
    }
    void push_int(int64_t x) {
        Value* v = make(Value::Kind::Int);
        v->i = x;
        push(v);
    }
    void push_long(size_t len) {
        if (len > (1u << 20)) err("LONG of ", len, " bytes is too large");
        const uint8_t* b = take(len);
        if (len == 0) return push_int(0);
        if (len <= 8) {
            uint64_t x = 0;
            for (size_t i = len; i-- > 0;) x = (x << 8) | b[i];
            if (len < 8 && (b[len - 1] & 0x80)) x |= ~uint64_t(0) << (8 * len);  // sign-extend
            int64_t sx;
            std::memcpy(&sx, &x, 8);
            return push_int(sx);
        }
        Value* v = make(Value::Kind::BigInt);
        v->s.assign(reinterpret_cast<const char*>(b), len);
        push(v);
    }
    void push_str(uint64_t len, Value::Kind k) {
        if (len > n_ - pos_) err("string of ", len, " bytes runs past the end of the pickle");
        const uint8_t* b = take(static_cast<size_t>(len));
        Value* v = make(k);
        v->s.assign(reinterpret_cast<const char*>(b), static_cast<size_t>(len));
        push(v);
    }

    // Key identity for dict updates (Python semantics for the hashable kinds we meet; 1 == 1.0 == True).
    bool key_repr(const Value* k, std::string* out, int depth = 0) {
        switch (k->kind) {
            case Value::Kind::Str: *out += "s" + std::to_string(k->s.size()) + ":" + k->s; return true;
            case Value::Kind::Bytes: *out += "y" + std::to_string(k->s.size()) + ":" + k->s; return true;
            case Value::Kind::Int: *out += "i" + std::to_string(k->i) + ";"; return true;
            case Value::Kind::Bool: *out += k->b ? "i1;" : "i0;"; return true;
            case Value::Kind::None: *out += "n;"; return true;
            case Value::Kind::BigInt: *out += "b" + std::to_string(k->s.size()) + ":" + k->s; return true;
            case Value::Kind::Float: {
                if (std::isfinite(k->f) && k->f == std::floor(k->f) && std::fabs(k->f) < 9.0e18) {
                    *out += "i" + std::to_string(static_cast<int64_t>(k->f)) + ";";
                } else {
                    uint64_t bits;
                    std::memcpy(&bits, &k->f, 8);
                    *out += "f" + std::to_string(bits) + ";";
                }
                return true;
            }
            case Value::Kind::Tuple: {
                if (depth > 32) return false;
                *out += "(";
                for (const Value* x : k->items)
                    if (!key_repr(x, out, depth + 1)) return false;
                *out += ")";
                return true;
            }
            case Value::Kind::Global:
            case Value::Kind::Storage:
            case Value::Kind::Tensor:
            case Value::Kind::Opaque: {  // hashed by identity in Python
                char buf[32];
                std::snprintf(buf, sizeof buf, "p%p;", static_cast<const void*>(k));
                *out += buf;
                return true;
            }
            default: return false;
        }
    }
    void setitem(Value* d, Value* k, Value* v) {
        std::string repr;
        if (!key_repr(k, &repr)) err("unhashable dict key of type ", k->kind_name());
        if (!d->index) d->index = std::make_unique<std::unordered_map<std::string, size_t>>();
        auto it = d->index->find(repr);
        if (it != d->index->end()) {
            d->entries[it->second].second = v;
        } else {
            (*d->index)[repr] = d->entries.size();
            d->entries.emplace_back(k, v);
        }
    }

    Value* make_global(const std::string& module, const std::string& name) {
        for (const auto& a : kAllowed) {
            if (module == a.module && name == a.name) {
                Value* v = make(Value::Kind::Global);
                v->s = module + "." + name;
                v->global = a.id;
                if (a.id == GlobalId::StorageType) {
                    v->tensor = std::make_unique<TensorInfo>();
                    v->tensor->dtype = a.dtype;
                }
                return v;
            }
        }
        const std::string full = module + "." + name;
        if (module == "torch" && name.size() > 7 && name.compare(name.size() - 7, 7, "Storage") == 0)
            fail(what_, ": pickle asks for unsupported tensor storage type '", full, "'");
        if (!opt_.allow_unknown_globals) fail(what_, ": pickle asks for forbidden global '", full, "'");
        if (opt_.unknown_globals && seen_unknown_.insert(full).second) opt_.unknown_globals->push_back(full);
        Value* v = make(Value::Kind::Opaque);
        v->s = full;
        return v;
    }
    Value* opaque_result(const Value* from) {
        Value* v = make(Value::Kind::Opaque);
        v->s = from->s;
        return v;
    }

    Value* arg(const Value* args, size_t k) { return args->items[k]; }
    int64_t int_arg(const Value* a, const char* what) {
        if (a->kind == Value::Kind::Int) return a->i;
        if (a->kind == Value::Kind::Bool) return a->b;
        err(what, " is a ", a->kind_name(), ", expected int");
    }
    std::vector<int64_t> int_tuple(const Value* a, const char* what) {
        if (a->kind != Value::Kind::Tuple && a->kind != Value::Kind::List) err(what, " is a ", a->kind_name());
        if (a->items.size() > 64) err(what, " has ", a->items.size(), " dimensions");
        std::vector<int64_t> r;
        for (const Value* x : a->items) r.push_back(int_arg(x, what));
        return r;
    }

    Value* call(Value* fn, Value* args, const char* op) {
        if (fn->kind == Value::Kind::Opaque) return opaque_result(fn);  // lenient mode: never called
        if (fn->kind != Value::Kind::Global) err(op, " on a ", fn->kind_name(), " (not callable)");
        if (args->kind != Value::Kind::Tuple) err(op, " of ", fn->s, " with arguments that are a ", args->kind_name());
        const size_t na = args->items.size();
        switch (fn->global) {
            case GlobalId::OrderedDict: {
                Value* d = make(Value::Kind::Dict);
                if (na == 0) return d;
                const Value* src = arg(args, 0);
                if (na != 1 || (src->kind != Value::Kind::List && src->kind != Value::Kind::Tuple))
                    err(fn->s, " called with unsupported arguments");
                for (Value* pr : src->items) {
                    if (pr->kind != Value::Kind::Tuple || pr->items.size() != 2) err(fn->s, " item is not a pair");
                    setitem(d, pr->items[0], pr->items[1]);
                }
                return d;
            }
            case GlobalId::RebuildTensorV2: {
                if (na != 6 && na != 7) err(fn->s, " with ", na, " arguments (expected 6 or 7)");
                const Value* st = arg(args, 0);
                if (st->kind != Value::Kind::Storage) err(fn->s, ": first argument is a ", st->kind_name(), ", not a storage");
                Value* t = make(Value::Kind::Tensor);
                t->tensor = std::make_unique<TensorInfo>(*st->tensor);
                t->tensor->offset = int_arg(arg(args, 1), "storage offset");
                t->tensor->shape = int_tuple(arg(args, 2), "size");
                t->tensor->strides = int_tuple(arg(args, 3), "stride");
                if (t->tensor->shape.size() != t->tensor->strides.size())
                    err(fn->s, ": size has ", t->tensor->shape.size(), " dims but stride has ", t->tensor->strides.size());
                const Value* rg = arg(args, 4);
                if (rg->kind != Value::Kind::Bool) err(fn->s, ": requires_grad is a ", rg->kind_name());
                t->tensor->requires_grad = rg->b;
                return t;
            }
            case GlobalId::RebuildParameter:
            case GlobalId::RebuildParameterWithState: {
                size_t want = fn->global == GlobalId::RebuildParameter ? 3 : 4;
                if (na != want) err(fn->s, " with ", na, " arguments (expected ", want, ")");
                Value* data = arg(args, 0);
                if (data->kind != Value::Kind::Tensor) err(fn->s, ": data is a ", data->kind_name());
                return data;
            }
            case GlobalId::TorchSize: {
                if (na != 1) err(fn->s, " with ", na, " arguments");
                Value* t = make(Value::Kind::Tuple);
                for (int64_t d : int_tuple(arg(args, 0), "torch.Size")) {
                    Value* x = make(Value::Kind::Int);
                    x->i = d;
                    t->items.push_back(x);
                }
                return t;
            }
            case GlobalId::Set:
            case GlobalId::FrozenSet: {
                Value* l = make(Value::Kind::List);
                if (na == 0) return l;
                const Value* src = arg(args, 0);
                if (na != 1 || (src->kind != Value::Kind::List && src->kind != Value::Kind::Tuple))
                    err(fn->s, " called with unsupported arguments");
                l->items = src->items;
                return l;
            }
            case GlobalId::CodecsEncode: {
                if (na != 2 || arg(args, 0)->kind != Value::Kind::Str || arg(args, 1)->kind != Value::Kind::Str)
                    err(fn->s, " called with unsupported arguments");
                const std::string& enc = arg(args, 1)->s;
                if (enc != "latin1" && enc != "latin-1") err(fn->s, " with encoding '", enc, "'");
                const std::string& s = arg(args, 0)->s;
                Value* b = make(Value::Kind::Bytes);
                for (size_t i = 0; i < s.size();) {
                    unsigned char c = static_cast<unsigned char>(s[i]);
                    if (c < 0x80) {
                        b->s.push_back(static_cast<char>(c));
                        i += 1;
                    } else if ((c & 0xe0) == 0xc0 && i + 1 < s.size()) {
                        uint32_t cp = ((c & 0x1fu) << 6) | (static_cast<unsigned char>(s[i + 1]) & 0x3fu);
                        if (cp > 0xff) err(fn->s, ": character outside latin-1");
                        b->s.push_back(static_cast<char>(cp));
                        i += 2;
                    } else {
                        err(fn->s, ": character outside latin-1");
                    }
                }
                return b;
            }
            case GlobalId::StorageType: err(fn->s, " cannot be called (only used inside a persistent id)");
        }
        err("internal: unknown global");
    }

    Value* newobj(Value* cls, Value* args) {
        if (cls->kind == Value::Kind::Opaque) return opaque_result(cls);
        if (cls->kind != Value::Kind::Global) err("NEWOBJ on a ", cls->kind_name());
        switch (cls->global) {
            case GlobalId::OrderedDict:
            case GlobalId::Set:
            case GlobalId::FrozenSet:
            case GlobalId::TorchSize: return call(cls, args, "NEWOBJ");
            default: err("NEWOBJ of ", cls->s, " is not supported");
        }
    }

    Value* persistent(Value* pid) {
        if (pid->kind != Value::Kind::Tuple || pid->items.size() != 5)
            err("persistent id is not a 5-tuple ('storage', type, key, location, numel)");
        const Value* tag = pid->items[0];
        const Value* type = pid->items[1];
        const Value* key = pid->items[2];
        const Value* loc = pid->items[3];
        const Value* numel = pid->items[4];
        if (tag->kind != Value::Kind::Str || tag->s != "storage") err("persistent id is not a 'storage' record");
        if (type->kind != Value::Kind::Global || type->global != GlobalId::StorageType)
            err("persistent id storage type is a ", type->kind_name(), " (", type->s, "), not a torch storage type");
        if (key->kind != Value::Kind::Str) err("persistent id key is a ", key->kind_name());
        if (loc->kind != Value::Kind::Str) err("persistent id location is a ", loc->kind_name());
        if (numel->kind != Value::Kind::Int || numel->i < 0) err("persistent id numel is not a non-negative int");
        Value* s = make(Value::Kind::Storage);
        s->s = key->s;
        s->tensor = std::make_unique<TensorInfo>();
        s->tensor->dtype = type->tensor->dtype;
        s->tensor->key = key->s;
        s->tensor->location = loc->s;
        s->tensor->storage_numel = numel->i;
        return s;
    }

    const uint8_t* p_;
    size_t n_;
    size_t pos_ = 0, op_pos_ = 0;
    const std::string& what_;
    const UnpickleOptions& opt_;
    std::unique_ptr<Document> doc_;
    std::vector<Value*> stack_;
    std::vector<size_t> marks_;
    std::unordered_map<uint64_t, Value*> memo_;
    std::set<std::string> seen_unknown_;
};

struct JsonCtx {
    std::vector<std::string>* skipped;
    size_t budget = 1000000;  // nodes: guards against exponential blow-up through shared sub-objects
};

std::optional<nlohmann::json> convert(const Value* v, const std::string& path, JsonCtx& ctx, int depth) {
    auto skip = [&](const std::string& why) -> std::optional<nlohmann::json> {
        if (ctx.skipped) ctx.skipped->push_back(path + " (" + why + ")");
        return std::nullopt;
    };
    if (depth > 64) return skip("nested too deeply");
    if (ctx.budget == 0) return skip("too many values");
    --ctx.budget;
    switch (v->kind) {
        case Value::Kind::None: return nlohmann::json(nullptr);
        case Value::Kind::Bool: return nlohmann::json(v->b);
        case Value::Kind::Int: return nlohmann::json(v->i);
        case Value::Kind::Float: return nlohmann::json(v->f);
        case Value::Kind::Str:
            if (!valid_utf8(v->s)) return skip("str is not valid UTF-8");
            return nlohmann::json(v->s);
        case Value::Kind::List:
        case Value::Kind::Tuple: {
            nlohmann::json a = nlohmann::json::array();
            for (size_t i = 0; i < v->items.size(); ++i) {
                auto e = convert(v->items[i], path + "[" + std::to_string(i) + "]", ctx, depth + 1);
                if (!e) return std::nullopt;  // the element's skip was recorded; drop the whole list
                a.push_back(std::move(*e));
            }
            return a;
        }
        case Value::Kind::Dict: {
            nlohmann::json o = nlohmann::json::object();
            for (const auto& kv : v->entries) {
                std::string key;
                if (kv.first->kind == Value::Kind::Str && valid_utf8(kv.first->s)) {
                    key = kv.first->s;
                } else {
                    if (ctx.skipped) ctx.skipped->push_back(path + "[<" + kv.first->kind_name() + " key>] (key is not a str)");
                    continue;
                }
                auto e = convert(kv.second, path + "." + key, ctx, depth + 1);
                if (e) o[key] = std::move(*e);
            }
            return o;
        }
        case Value::Kind::Opaque: return skip("an object of " + v->s + " is not plain data");
        default: return skip(std::string("a ") + v->kind_name() + " is not plain data");
    }
}

}  // namespace

const std::vector<std::string>& allowed_globals() {
    static const std::vector<std::string> names = [] {
        std::vector<std::string> r;
        for (const auto& a : kAllowed) r.push_back(std::string(a.module) + "." + a.name);
        return r;
    }();
    return names;
}

const char* Value::kind_name() const {
    switch (kind) {
        case Kind::None: return "None";
        case Kind::Bool: return "bool";
        case Kind::Int: return "int";
        case Kind::BigInt: return "big int";
        case Kind::Float: return "float";
        case Kind::Str: return "str";
        case Kind::Bytes: return "bytes";
        case Kind::List: return "list";
        case Kind::Tuple: return "tuple";
        case Kind::Dict: return "dict";
        case Kind::Global: return "global";
        case Kind::Storage: return "storage";
        case Kind::Tensor: return "tensor";
        case Kind::Opaque: return "opaque object";
    }
    return "?";
}

const Value* Value::get(const std::string& key) const {
    if (kind != Kind::Dict) return nullptr;
    for (const auto& kv : entries)
        if (kv.first->kind == Kind::Str && kv.first->s == key) return kv.second;
    return nullptr;
}

std::unique_ptr<Document> unpickle(const uint8_t* data, size_t size, const std::string& what,
                                   const UnpickleOptions& options) {
    Reader r(data, size, what, options);
    return r.run();
}

std::optional<nlohmann::json> to_json(const Value* v, const std::string& path, std::vector<std::string>* skipped) {
    JsonCtx ctx{skipped};
    return convert(v, path, ctx, 0);
}

// ------------------------------------------------------------------------------------------------ writer

void Writer::proto() {
    out_.push_back(static_cast<char>(PROTO));
    out_.push_back(2);
}
void Writer::stop() { out_.push_back(STOP); }
void Writer::mark() { out_.push_back(MARK); }
void Writer::none() { out_.push_back(NONE); }
void Writer::boolean(bool v) { out_.push_back(static_cast<char>(v ? NEWTRUE : NEWFALSE)); }

void Writer::integer(int64_t v) {
    if (v >= 0 && v <= 0xff) {
        out_.push_back(BININT1);
        out_.push_back(static_cast<char>(v));
    } else if (v >= 0 && v <= 0xffff) {
        out_.push_back(BININT2);
        out_.push_back(static_cast<char>(v & 0xff));
        out_.push_back(static_cast<char>(v >> 8));
    } else if (v >= -0x80000000LL && v <= 0x7fffffffLL) {
        out_.push_back(BININT);
        uint32_t u = static_cast<uint32_t>(static_cast<int32_t>(v));
        for (int i = 0; i < 4; ++i) out_.push_back(static_cast<char>(u >> (8 * i)));
    } else {
        // CPython encode_long: (bit_length >> 3) + 1 bytes of two's complement, trimmed for negatives.
        uint64_t mag = v < 0 ? static_cast<uint64_t>(-(v + 1)) + 1 : static_cast<uint64_t>(v);
        int bits = 0;
        while (bits < 64 && (mag >> bits)) ++bits;
        size_t nbytes = static_cast<size_t>(bits >> 3) + 1;
        std::string b;
        uint64_t u = static_cast<uint64_t>(v);
        for (size_t i = 0; i < nbytes; ++i) b.push_back(static_cast<char>(i < 8 ? (u >> (8 * i)) & 0xff : (v < 0 ? 0xff : 0)));
        if (v < 0 && nbytes > 1 && static_cast<uint8_t>(b[nbytes - 1]) == 0xff && (static_cast<uint8_t>(b[nbytes - 2]) & 0x80))
            b.pop_back();
        out_.push_back(static_cast<char>(LONG1));
        out_.push_back(static_cast<char>(b.size()));
        out_ += b;
    }
}

void Writer::uinteger(uint64_t v) {
    if (v <= static_cast<uint64_t>(std::numeric_limits<int64_t>::max())) return integer(static_cast<int64_t>(v));
    out_.push_back(static_cast<char>(LONG1));
    out_.push_back(9);
    for (int i = 0; i < 8; ++i) out_.push_back(static_cast<char>(v >> (8 * i)));
    out_.push_back(0);
}

void Writer::real(double v) {
    uint64_t bits;
    std::memcpy(&bits, &v, 8);
    out_.push_back(BINFLOAT);
    for (int i = 7; i >= 0; --i) out_.push_back(static_cast<char>(bits >> (8 * i)));
}

void Writer::str(const std::string& s, bool shared) {
    // CPython keeps one object for '' and for each 1-character latin-1 str, so the pickler memoises those by value.
    bool singleton = s.empty() || s.size() == 1 ||
                     (s.size() == 2 && (static_cast<uint8_t>(s[0]) == 0xc2 || static_cast<uint8_t>(s[0]) == 0xc3));
    std::string key;
    if (singleton) key = "1:" + s;
    else if (shared) key = "c:" + s;
    if (!key.empty()) {
        auto it = shared_.find(key);
        if (it != shared_.end()) return get(it->second);
    }
    out_.push_back(BINUNICODE);
    uint32_t n = static_cast<uint32_t>(s.size());
    for (int i = 0; i < 4; ++i) out_.push_back(static_cast<char>(n >> (8 * i)));
    out_ += s;
    if (!key.empty()) shared_[key] = next_memo_;
    put();
}

void Writer::global(const std::string& module, const std::string& name) {
    std::string key = module + "\n" + name;
    auto it = globals_.find(key);
    if (it != globals_.end()) return get(it->second);
    out_.push_back(GLOBAL);
    out_ += module;
    out_.push_back('\n');
    out_ += name;
    out_.push_back('\n');
    globals_[key] = next_memo_;
    put();
}

void Writer::empty_tuple() { out_.push_back(EMPTY_TUPLE); }
void Writer::tuple(size_t n) {
    if (n == 0) out_.push_back(EMPTY_TUPLE);
    else if (n <= 3) out_.push_back(static_cast<char>(TUPLE1 + n - 1));
    else out_.push_back(TUPLE);
    if (n) put();
}
void Writer::empty_dict() { out_.push_back(EMPTY_DICT); }
void Writer::empty_list() { out_.push_back(EMPTY_LIST); }
void Writer::setitem() { out_.push_back(SETITEM); }
void Writer::setitems() { out_.push_back(SETITEMS); }
void Writer::append() { out_.push_back(APPEND); }
void Writer::appends() { out_.push_back(APPENDS); }
void Writer::reduce() { out_.push_back(REDUCE); }
void Writer::binpersid() { out_.push_back(BINPERSID); }

void Writer::put() {
    uint32_t idx = next_memo_++;
    if (idx < 256) {
        out_.push_back(BINPUT);
        out_.push_back(static_cast<char>(idx));
    } else {
        out_.push_back(LONG_BINPUT);
        for (int i = 0; i < 4; ++i) out_.push_back(static_cast<char>(idx >> (8 * i)));
    }
}

void Writer::get(uint32_t idx) {
    if (idx < 256) {
        out_.push_back(BINGET);
        out_.push_back(static_cast<char>(idx));
    } else {
        out_.push_back(LONG_BINGET);
        for (int i = 0; i < 4; ++i) out_.push_back(static_cast<char>(idx >> (8 * i)));
    }
}

void Writer::json(const nlohmann::json& j) {
    switch (j.type()) {
        case nlohmann::json::value_t::null: none(); break;
        case nlohmann::json::value_t::boolean: boolean(j.get<bool>()); break;
        case nlohmann::json::value_t::number_integer: integer(j.get<int64_t>()); break;
        case nlohmann::json::value_t::number_unsigned: uinteger(j.get<uint64_t>()); break;
        case nlohmann::json::value_t::number_float: real(j.get<double>()); break;
        case nlohmann::json::value_t::string: str(j.get<std::string>()); break;
        case nlohmann::json::value_t::array: {
            empty_list();
            put();
            const size_t n = j.size();
            for (size_t b = 0; b < n; b += 1000) {
                size_t e = std::min(n, b + 1000);
                if (e - b > 1) {
                    mark();
                    for (size_t i = b; i < e; ++i) json(j[i]);
                    appends();
                } else {
                    json(j[b]);
                    append();
                }
            }
            break;
        }
        case nlohmann::json::value_t::object: {
            empty_dict();
            put();
            std::vector<nlohmann::json::const_iterator> items;
            for (auto it = j.begin(); it != j.end(); ++it) items.push_back(it);
            const size_t n = items.size();
            for (size_t b = 0; b < n; b += 1000) {
                size_t e = std::min(n, b + 1000);
                if (e - b > 1) {
                    mark();
                    for (size_t i = b; i < e; ++i) {
                        str(items[i].key());
                        json(items[i].value());
                    }
                    setitems();
                } else {
                    str(items[b].key());
                    json(items[b].value());
                    setitem();
                }
            }
            break;
        }
        default: fail("pickle writer: JSON value of type ", j.type_name(), " cannot be pickled");
    }
}

}  // namespace tp::pickle
