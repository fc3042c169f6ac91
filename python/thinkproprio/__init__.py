"""thinkproprio from Python: the ThinkProprio / FLOWER policy runtime through its C API (include/thinkproprio.h),
with ctypes over the shared library libthinkproprio.so and numpy arrays in and out.

    import numpy as np, thinkproprio
    model = thinkproprio.Model("model.gguf")
    ctx = model.context(threads=2)
    r = ctx.predict(static, gripper, "open the drawer", proprio, seed=0)   # static, gripper: H x W x 3 uint8
    r.actions            # (act_window, action_dim) float32, clamped to [-1, 1]
    r.kept["union"]      # kept visual-token indices (static view first)

The library is found, in this order, at $THINKPROPRIO_LIBRARY (a path to libthinkproprio.so*), next to this package
in an installed prefix (PREFIX/lib/python3/dist-packages/thinkproprio -> PREFIX/lib/libthinkproprio.so.N), and by the
dynamic loader's search (LD_LIBRARY_PATH, ld.so.cache). Errors raise thinkproprio.Error, carrying the C API's status
and its tp_last_error text. Only numpy is needed besides the standard library.
"""
import ctypes
import os
import numpy as np

__all__ = ["Error", "Model", "Context", "Result", "read_image", "library_path", "version", "system_info", "ABI_VERSION"]

ABI_VERSION = 0  # the SONAME's number (cmake/library.cmake TP_ABI_VERSION); this module's structs match that ABI

# ---- status codes (tp_status)
OK = 0
ERR_INVALID_ARGUMENT = 1
ERR_MODEL = 2
ERR_INPUT = 3
ERR_INTERNAL = 4
ERR_ABORTED = 5
ERR_FILE_NOT_FOUND = 6
ERR_NOT_A_MODEL = 7
ERR_UNSUPPORTED = 8
ERR_CORRUPT = 9
ERR_NONFINITE = 10  # a stage produced NaN or Inf: no actions; the message names the first such stage


class Error(Exception):
    """A failed C API call: .status (the tp_status number), .status_name (tp_status_string) and .message
    (tp_last_error's text, naming the file, tensor, key, argument or index)."""

    def __init__(self, status, message):
        self.status = int(status)
        self.status_name = _lib.tp_status_string(self.status).decode() if _lib else str(status)
        self.message = message
        super().__init__("%s (%s)" % (message, self.status_name))


# ---- the C structs (the header's layout; tests/python/test_thinkproprio.py checks the sizes against the C compiler's)
_ABORT_CALLBACK = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_void_p)


class _Image(ctypes.Structure):
    _fields_ = [("rgb", ctypes.POINTER(ctypes.c_uint8)), ("width", ctypes.c_int), ("height", ctypes.c_int),
                ("channels", ctypes.c_int), ("stride", ctypes.c_size_t)]


class _Observation(ctypes.Structure):
    _fields_ = [("static_view", _Image), ("gripper_view", _Image), ("instruction", ctypes.c_char_p),
                ("proprio", ctypes.POINTER(ctypes.c_double)), ("n_proprio", ctypes.c_int),
                ("noise", ctypes.POINTER(ctypes.c_float)), ("seed", ctypes.c_uint64)]


class _ContextParams(ctypes.Structure):
    _fields_ = [("n_threads", ctypes.c_int), ("image_size", ctypes.c_int), ("n_steps", ctypes.c_int),
                ("abort_callback", _ABORT_CALLBACK), ("abort_callback_data", ctypes.c_void_p),
                ("sampler", ctypes.c_char_p)]


class _ModelParams(ctypes.Structure):
    _fields_ = [("validate_only", ctypes.c_int), ("verify_checksums", ctypes.c_int)]


class _Result(ctypes.Structure):
    _fields_ = [("n_visual_tokens", ctypes.c_int), ("n_encoder_tokens", ctypes.c_int), ("n_kept", ctypes.c_int),
                ("n_kept_instruction_only", ctypes.c_int), ("n_kept_proprio_only", ctypes.c_int),
                ("n_kept_both", ctypes.c_int), ("selector_fallback_rows", ctypes.c_int), ("nfe", ctypes.c_int),
                ("ms_preprocess", ctypes.c_double), ("ms_vision", ctypes.c_double), ("ms_selector", ctypes.c_double),
                ("ms_encoder", ctypes.c_double), ("ms_action", ctypes.c_double), ("ms_total", ctypes.c_double),
                ("ms_sampler", ctypes.c_double)]


# tp_index_list
_INDICES = {"union": 0, "instruction": 1, "proprio": 2, "prompt_tokens": 3, "proprio_tokens": 4}


# ---- finding and binding the library

def _candidates():
    env = os.environ.get("THINKPROPRIO_LIBRARY")
    if env:
        return [env]  # an explicit choice is the only candidate: a wrong path is an error, not a silent fallback
    here = os.path.dirname(os.path.abspath(__file__))
    name = "libthinkproprio.so.%d" % ABI_VERSION
    out = []
    # PREFIX/lib/python3/dist-packages/thinkproprio -> PREFIX/lib (and Debian's multiarch lib/<triplet>)
    prefix_lib = os.path.normpath(os.path.join(here, "..", "..", ".."))
    out.append(os.path.join(prefix_lib, name))
    if os.path.isdir(prefix_lib):
        for d in sorted(os.listdir(prefix_lib)):
            if d.endswith("-linux-gnu"):
                out.append(os.path.join(prefix_lib, d, name))
    out.append(name)  # the dynamic loader's own search
    return out


def _load():
    errors = []
    for c in _candidates():
        if os.sep in c and not os.path.exists(c):
            errors.append("%s: no such file" % c)
            continue
        try:
            return ctypes.CDLL(c), c
        except OSError as e:
            errors.append(str(e))
    raise ImportError("thinkproprio: cannot load libthinkproprio.so (set THINKPROPRIO_LIBRARY to its path): " +
                      "; ".join(errors))


_lib = None
_lib, library_path = _load()


def _bind(name, restype, *argtypes):
    f = getattr(_lib, name)
    f.restype = restype
    f.argtypes = list(argtypes)
    return f


_c_int_p = ctypes.POINTER(ctypes.c_int)
_c_float_p = ctypes.POINTER(ctypes.c_float)
_bind("tp_status_string", ctypes.c_char_p, ctypes.c_int)
_bind("tp_version", ctypes.c_char_p)
_bind("tp_system_info", ctypes.c_char_p)
_bind("tp_last_error", ctypes.c_char_p, ctypes.c_void_p)
_bind("tp_model_default_params", _ModelParams)
_bind("tp_model_load", ctypes.c_int, ctypes.c_char_p, _ModelParams, ctypes.POINTER(ctypes.c_void_p))
_bind("tp_model_free", None, ctypes.c_void_p)
for _n in ("action_window", "action_dim", "proprio_dim", "image_size", "vocab_size", "max_kept_tokens", "meta_count"):
    _bind("tp_model_" + _n, ctypes.c_int, ctypes.c_void_p)
_bind("tp_model_meta_key", ctypes.c_int, ctypes.c_void_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_size_t)
_bind("tp_model_meta_string", ctypes.c_int, ctypes.c_void_p, ctypes.c_char_p, ctypes.c_char_p, ctypes.c_size_t)
_bind("tp_context_default_params", _ContextParams)
_bind("tp_context_new", ctypes.c_int, ctypes.c_void_p, _ContextParams, ctypes.POINTER(ctypes.c_void_p))
_bind("tp_context_free", None, ctypes.c_void_p)
_bind("tp_predict_batch", ctypes.c_int, ctypes.c_void_p, ctypes.POINTER(_Observation), ctypes.c_int, _c_float_p,
      ctypes.c_size_t)
_bind("tp_last_result", ctypes.c_int, ctypes.c_void_p, ctypes.c_int, ctypes.POINTER(_Result))
_bind("tp_last_indices", ctypes.c_int, ctypes.c_void_p, ctypes.c_int, ctypes.c_int, _c_int_p, ctypes.c_int, _c_int_p)
_bind("tp_last_actions_preclamp", ctypes.c_int, ctypes.c_void_p, ctypes.c_int, _c_float_p, ctypes.c_size_t)


def version():
    """The library's version ("0.1.0")."""
    return _lib.tp_version().decode()


def system_info():
    """The kernel ISA in use, the CPU's flags and the hardware thread count, as one line."""
    return _lib.tp_system_info().decode()


def _check(status, handle=None):
    if status != OK:
        raise Error(status, _lib.tp_last_error(handle).decode("utf-8", "replace"))


def _snprintf_string(call):
    n = call(None, 0)
    if n < 0:
        return None
    buf = ctypes.create_string_buffer(n + 1)
    call(buf, n + 1)
    return buf.raw[:n].decode("utf-8", "replace")


# ---- the API

class Model:
    """A loaded model (memory-mapped, read-only; one Model may serve any number of contexts and threads)."""

    def __init__(self, path, verify=False):
        """verify=True: check every tensor's CRC-32C first (reads the whole file once); a changed byte raises Error
        with status ERR_CORRUPT naming the tensor."""
        self._handle = None
        self.path = os.fspath(path)
        handle = ctypes.c_void_p()
        params = _lib.tp_model_default_params()
        params.verify_checksums = 1 if verify else 0
        _check(_lib.tp_model_load(self.path.encode(), params, ctypes.byref(handle)))
        self._handle = handle
        self.action_window = _lib.tp_model_action_window(handle)
        self.action_dim = _lib.tp_model_action_dim(handle)
        self.proprio_dim = _lib.tp_model_proprio_dim(handle)
        self.image_size = _lib.tp_model_image_size(handle)
        self.vocab_size = _lib.tp_model_vocab_size(handle)
        self.max_kept_tokens = _lib.tp_model_max_kept_tokens(handle)

    def close(self):
        if self._handle:
            _lib.tp_model_free(self._handle)
            self._handle = None

    def __del__(self):
        self.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def meta(self, key):
        """A metadata value as text (strings as they are, numbers in decimal, arrays as JSON), None if absent."""
        return _snprintf_string(lambda b, n: _lib.tp_model_meta_string(self._handle, key.encode(), b, n))

    def meta_keys(self):
        n = _lib.tp_model_meta_count(self._handle)
        return [_snprintf_string(lambda b, s, i=i: _lib.tp_model_meta_key(self._handle, i, b, s)) for i in range(n)]

    def context(self, threads=1, image_size=0, steps=0, sampler=None):
        """A context: per-run buffers and a thread pool. Use one per thread. sampler: None (the model's Euler
        steps) or a spec as the C API takes it ("euler:N", "rk4:N", "cvode-bdf:RTOL[:ATOL]", docs/samplers.md)."""
        return Context(self, threads=threads, image_size=image_size, steps=steps, sampler=sampler)


class Result:
    """One observation's outcome: actions (act_window x action_dim float32, clamped), actions_preclamp, kept
    (dict: "union", "instruction", "proprio": int32 arrays of visual-token indices, static view first; the two
    branches are empty for a FLOWER-mode model), token_ids, proprio_ids, n_visual_tokens, n_encoder_tokens, nfe
    (velocity evaluations of the sampler) and timings_ms (dict: preprocess, vision, selector, encoder, action, total, sampler)."""

    def __init__(self, **fields):
        self.__dict__.update(fields)

    def __repr__(self):
        return "Result(actions=%r, kept=%d tokens, total=%.1f ms)" % (self.actions.tolist(), len(self.kept["union"]),
                                                                     self.timings_ms["total"])


def _image(arr, name, keep):
    """A tp_image over arr without copying when its rows are contiguous RGB triples (any row stride); a copy
    otherwise (negative or pixel strides). keep collects what must outlive the call."""
    if not isinstance(arr, np.ndarray):
        raise TypeError("%s: expected a numpy array, got %s" % (name, type(arr).__name__))
    if arr.dtype != np.uint8:
        raise TypeError("%s: expected dtype uint8, got %s" % (name, arr.dtype))
    if arr.ndim != 3 or arr.shape[2] != 3:
        raise ValueError("%s: expected an H x W x 3 (RGB) array, got shape %s" % (name, arr.shape))
    h, w = arr.shape[0], arr.shape[1]
    s = arr.strides
    if not (s[2] == 1 and s[1] == 3 and s[0] >= 3 * w):
        arr = np.ascontiguousarray(arr)
        s = arr.strides
    keep.append(arr)
    img = _Image()
    img.rgb = ctypes.cast(arr.ctypes.data, ctypes.POINTER(ctypes.c_uint8))
    img.width, img.height, img.channels, img.stride = w, h, 3, s[0]
    return img


class Context:
    def __init__(self, model, threads=1, image_size=0, steps=0, sampler=None):
        self._handle = None
        if sampler is not None and not isinstance(sampler, str):
            raise TypeError("sampler: expected a spec string, got %s" % type(sampler).__name__)
        self.model = model  # keeps the model alive as long as the context
        p = _lib.tp_context_default_params()
        p.n_threads, p.image_size, p.n_steps = int(threads), int(image_size), int(steps)
        self._sampler = sampler.encode() if sampler is not None else None  # tp_context_new copies it
        p.sampler = self._sampler
        handle = ctypes.c_void_p()
        _check(_lib.tp_context_new(model._handle, p, ctypes.byref(handle)))
        self._handle = handle

    def close(self):
        if self._handle:
            _lib.tp_context_free(self._handle)
            self._handle = None

    def __del__(self):
        self.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def _observation(self, static, gripper, instruction, proprio, noise, seed, keep):
        o = _Observation()
        o.static_view = _image(static, "static", keep)
        o.gripper_view = _image(gripper, "gripper", keep)
        if not isinstance(instruction, str):
            raise TypeError("instruction: expected str, got %s" % type(instruction).__name__)
        text = instruction.encode("utf-8")
        keep.append(text)
        o.instruction = text
        q = np.ascontiguousarray(np.asarray([] if proprio is None else proprio, dtype=np.float64).reshape(-1))
        keep.append(q)
        o.proprio = q.ctypes.data_as(ctypes.POINTER(ctypes.c_double))
        o.n_proprio = q.size
        if noise is not None:
            z = np.ascontiguousarray(np.asarray(noise, dtype=np.float32))
            n = self.model.action_window * self.model.action_dim
            if z.size != n:
                raise ValueError("noise: expected %d values (%d x %d), got shape %s" %
                                 (n, self.model.action_window, self.model.action_dim, z.shape))
            keep.append(z)
            o.noise = z.ctypes.data_as(_c_float_p)
        if seed < 0 or seed >= 2 ** 64:
            raise ValueError("seed: must be in [0, 2^64), got %d" % seed)
        o.seed = int(seed)
        return o

    def _result(self, index, actions):
        h = self._handle
        r = _Result()
        _check(_lib.tp_last_result(h, index, ctypes.byref(r)), h)
        pre = np.empty((self.model.action_window, self.model.action_dim), dtype=np.float32)
        _check(_lib.tp_last_actions_preclamp(h, index, pre.ctypes.data_as(_c_float_p), pre.size), h)

        def indices(which):
            n = ctypes.c_int()
            _check(_lib.tp_last_indices(h, index, _INDICES[which], None, 0, ctypes.byref(n)), h)
            out = np.empty(n.value, dtype=np.int32)
            _check(_lib.tp_last_indices(h, index, _INDICES[which], out.ctypes.data_as(_c_int_p), out.size,
                                        ctypes.byref(n)), h)
            return out

        return Result(actions=actions, actions_preclamp=pre,
                      kept={k: indices(k) for k in ("instruction", "proprio", "union")},
                      token_ids=indices("prompt_tokens"), proprio_ids=indices("proprio_tokens"),
                      n_visual_tokens=r.n_visual_tokens, n_encoder_tokens=r.n_encoder_tokens, nfe=r.nfe,
                      selector_fallback_rows=r.selector_fallback_rows,
                      timings_ms={"preprocess": r.ms_preprocess, "vision": r.ms_vision, "selector": r.ms_selector,
                                  "encoder": r.ms_encoder, "action": r.ms_action, "total": r.ms_total,
                                  "sampler": r.ms_sampler})

    def predict(self, static, gripper, instruction, proprio, noise=None, seed=0):
        """One observation -> Result. static, gripper: H x W x 3 uint8 arrays (square; any view whose pixels are
        RGB triples is passed without a copy); proprio: proprio_dim values; noise: the initial z at t = 1
        (act_window x action_dim), or None to draw it from seed with the documented generator."""
        return self.predict_batch([static], [gripper], [instruction], [proprio],
                                  None if noise is None else [noise], [seed])[0]

    def predict_batch(self, statics, grippers, instructions, proprios, noises=None, seeds=None):
        """Lists of observations (one tp_predict_batch call) -> list of Result, each the same as its own predict."""
        n = len(statics)
        if not (len(grippers) == len(instructions) == len(proprios) == n) or n == 0:
            raise ValueError("predict_batch: statics, grippers, instructions and proprios must be non-empty lists "
                             "of the same length (got %d, %d, %d, %d)" %
                             (n, len(grippers), len(instructions), len(proprios)))
        noises = [None] * n if noises is None else noises
        seeds = [0] * n if seeds is None else seeds
        if len(noises) != n or len(seeds) != n:
            raise ValueError("predict_batch: noises and seeds must have %d items" % n)
        keep = []
        obs = (_Observation * n)()
        for i in range(n):
            try:
                obs[i] = self._observation(statics[i], grippers[i], instructions[i], proprios[i], noises[i],
                                           seeds[i], keep)
            except (TypeError, ValueError) as e:
                raise type(e)(("observation %d: " % i if n > 1 else "") + str(e)) from None
        T, A = self.model.action_window, self.model.action_dim
        actions = np.empty((n, T, A), dtype=np.float32)
        _check(_lib.tp_predict_batch(self._handle, obs, n, actions.ctypes.data_as(_c_float_p), actions.size),
               self._handle)
        return [self._result(i, actions[i].copy()) for i in range(n)]


# ---- image files (the library takes pixels; these readers need nothing beyond numpy)

def read_image(path):
    """An H x W x 3 uint8 array from a binary PPM (P6, maxval 255) or a .npy file; PNG / JPEG through PIL
    (Debian's python3-pil) when it is installed."""
    path = os.fspath(path)
    if path.endswith(".npy"):
        a = np.load(path, allow_pickle=False)
        if a.dtype != np.uint8 or a.ndim != 3 or a.shape[2] != 3:
            raise ValueError("%s: expected an H x W x 3 uint8 array, got %s %s" % (path, a.dtype, a.shape))
        return a
    with open(path, "rb") as f:
        data = f.read()
    if data[:2] == b"P6":
        fields, pos = [], 2
        while len(fields) < 3:
            while pos < len(data) and (data[pos:pos + 1].isspace() or data[pos:pos + 1] == b"#"):
                if data[pos:pos + 1] == b"#":
                    end = data.find(b"\n", pos)
                    pos = len(data) if end < 0 else end
                pos += 1
            start = pos
            while pos < len(data) and data[pos:pos + 1].isdigit():
                pos += 1
            if start == pos:
                raise ValueError("%s: not a complete binary PPM (P6, 8-bit) header" % path)
            fields.append(int(data[start:pos]))
        w, h, maxval = fields
        pos += 1  # the one whitespace byte before the pixels
        if maxval != 255 or len(data) < pos + w * h * 3:
            raise ValueError("%s: not a complete binary PPM (P6, 8-bit)" % path)
        return np.frombuffer(data, dtype=np.uint8, count=w * h * 3, offset=pos).reshape(h, w, 3).copy()
    try:
        from PIL import Image
    except ImportError:
        raise ValueError("%s: not a PPM or .npy file; PNG / JPEG need PIL (python3-pil)" % path) from None
    with Image.open(path) as im:
        return np.asarray(im.convert("RGB"), dtype=np.uint8).copy()
