"""The safety shield from Python (docs/shield.md): collision-check an action chunk against a scene of convex
obstacles and a workspace box before a robot executes it, through the C API's tp_scene_load / tp_check_chunk.

    import thinkproprio, thinkproprio.shield as shield
    scene = shield.Scene("cell.json")                      # a bad file raises thinkproprio.Error naming the field
    v = scene.check(proprio, result.actions, policy="truncate", tool_shape="box", tool_size=(0.08, 0.02, 0.1))
    v.safe, v.first_unsafe_step            # True / False, None or the first unsafe step
    v.actions                              # the chunk to execute (truncate / stop rewrite an unsafe one)
    v.steps[4]["obstacle"], v.steps[4]["depth"], v.steps[4]["direction"]

The parameters are those of tp_shield_params (include/thinkproprio.h) as a dict, default_params(model=None);
Scene.check takes any of them as keyword arguments. action_dim comes from the chunk's shape. v.steps holds, per step,
the fields of check-path --json's "steps" (docs/shield.md section 7), with the same values.
"""
import ctypes
import os

import numpy as np

from . import Error, _bind, _check, _lib  # noqa: F401 (Error: what the calls raise)

__all__ = ["Scene", "Verdict", "default_params", "MAX_STEPS"]

MAX_STEPS = 64  # TP_SHIELD_MAX_STEPS
_POLICIES = ("report", "truncate", "stop")  # tp_shield_policy
_FRAMES = ("world", "tool")  # tp_action_frame
_TOOLS = ("sphere", "box", "capsule")  # tp_tool_shape
_COLLISION, _SWEPT_ONLY, _OUTSIDE_WORKSPACE = 1, 2, 4  # TP_STEP_*


# ---- the C structs (tests/python/test_shield.py checks their layout against the C compiler's)

class _ShieldParams(ctypes.Structure):
    _fields_ = [("position_index", ctypes.c_int * 3), ("orientation_index", ctypes.c_int * 3),
                ("translation_scale", ctypes.c_double), ("rotation_scale", ctypes.c_double),
                ("frame", ctypes.c_int), ("action_dim", ctypes.c_int), ("gripper_action_index", ctypes.c_int),
                ("gripper_state_index", ctypes.c_int), ("tool_shape", ctypes.c_int),
                ("tool_size", ctypes.c_double * 3), ("tool_offset", ctypes.c_double * 3),
                ("clearance", ctypes.c_double), ("check_swept", ctypes.c_int), ("policy", ctypes.c_int)]


class _ShieldStep(ctypes.Structure):
    _fields_ = [("flags", ctypes.c_int), ("obstacle", ctypes.c_int), ("n_obstacles", ctypes.c_int),
                ("depth", ctypes.c_double), ("direction", ctypes.c_double * 3),
                ("workspace_excess", ctypes.c_double), ("position", ctypes.c_double * 3),
                ("orientation", ctypes.c_double * 3)]


class _ShieldResult(ctypes.Structure):
    _fields_ = [("n_steps", ctypes.c_int), ("safe", ctypes.c_int), ("first_unsafe_step", ctypes.c_int),
                ("modified", ctypes.c_int), ("steps", _ShieldStep * MAX_STEPS)]


_bind("tp_scene_load", ctypes.c_int, ctypes.c_char_p, ctypes.POINTER(ctypes.c_void_p))
_bind("tp_scene_free", None, ctypes.c_void_p)
_bind("tp_scene_n_obstacles", ctypes.c_int, ctypes.c_void_p)
_bind("tp_scene_obstacle_name", ctypes.c_char_p, ctypes.c_void_p, ctypes.c_int)
_bind("tp_shield_default_params", _ShieldParams)
_bind("tp_model_shield_params", ctypes.c_int, ctypes.c_void_p, ctypes.POINTER(_ShieldParams))
_bind("tp_check_chunk", ctypes.c_int, ctypes.c_void_p, ctypes.POINTER(ctypes.c_double), ctypes.c_int,
      ctypes.POINTER(ctypes.c_float), ctypes.c_size_t, _ShieldParams, ctypes.POINTER(_ShieldResult))


# ---- parameters: tp_shield_params <-> a dict (None where the C struct says -1 / none)

def _index_or_none(i):
    return None if i < 0 else int(i)


def _to_dict(c):
    orientation = tuple(c.orientation_index)
    return {
        "position_index": tuple(c.position_index),
        "orientation_index": None if orientation == (-1, -1, -1) else orientation,
        "translation_scale": c.translation_scale, "rotation_scale": c.rotation_scale, "frame": _FRAMES[c.frame],
        "gripper_action_index": _index_or_none(c.gripper_action_index),
        "gripper_state_index": _index_or_none(c.gripper_state_index),
        "tool_shape": _TOOLS[c.tool_shape], "tool_size": tuple(c.tool_size), "tool_offset": tuple(c.tool_offset),
        "clearance": c.clearance, "check_swept": bool(c.check_swept), "policy": _POLICIES[c.policy],
    }


def _choice(name, value, options):
    if value not in options:
        raise ValueError("%s: %r is not one of %s" % (name, value, ", ".join(options)))
    return options.index(value)


def _triple(name, value, kind):
    v = tuple(value)
    if len(v) != 3:
        raise ValueError("%s: expected 3 values, got %d" % (name, len(v)))
    return (kind * 3)(*v)


def _from_dict(p, action_dim):
    c = _ShieldParams()
    c.position_index = _triple("position_index", p["position_index"], ctypes.c_int)
    o = p["orientation_index"]
    c.orientation_index = _triple("orientation_index", (-1, -1, -1) if o is None else o, ctypes.c_int)
    c.translation_scale, c.rotation_scale = float(p["translation_scale"]), float(p["rotation_scale"])
    c.frame = _choice("frame", p["frame"], _FRAMES)
    c.action_dim = int(action_dim)
    c.gripper_action_index = -1 if p["gripper_action_index"] is None else int(p["gripper_action_index"])
    c.gripper_state_index = -1 if p["gripper_state_index"] is None else int(p["gripper_state_index"])
    c.tool_shape = _choice("tool_shape", p["tool_shape"], _TOOLS)
    size = tuple(p["tool_size"])
    if not 1 <= len(size) <= 3:
        raise ValueError("tool_size: expected 1 to 3 values (sphere: radius; box: x, y, z; capsule: radius, "
                         "length), got %d" % len(size))
    c.tool_size = _triple("tool_size", size + (0.0,) * (3 - len(size)), ctypes.c_double)
    c.tool_offset = _triple("tool_offset", p["tool_offset"], ctypes.c_double)
    c.clearance = float(p["clearance"])
    c.check_swept = 1 if p["check_swept"] else 0
    c.policy = _choice("policy", p["policy"], _POLICIES)
    return c


def default_params(model=None):
    """tp_shield_default_params() as a dict (CALVIN's motion model, a 5 cm sphere at the TCP, policy "report"); with
    a thinkproprio.Model, the motion fields come from its metadata (tp_model_shield_params)."""
    c = _lib.tp_shield_default_params()
    if model is not None:
        _check(_lib.tp_model_shield_params(model._handle, ctypes.byref(c)))
    return _to_dict(c)


# ---- the API

class Verdict:
    """The outcome of Scene.check: safe, first_unsafe_step (None when safe), modified (the policy rewrote the
    chunk), actions (the chunk to execute, n_steps x action_dim float32) and steps (one dict per step with the fields
    of check-path --json's steps: step, safe, position, orientation, collision, obstacle (name or None), n_obstacles,
    depth, direction, swept_only, outside_workspace, workspace_excess)."""

    def __init__(self, **fields):
        self.__dict__.update(fields)

    def __repr__(self):
        return "Verdict(safe=%r, first_unsafe_step=%r, modified=%r)" % (self.safe, self.first_unsafe_step,
                                                                       self.modified)


class Scene:
    """A scene file (docs/shield.md section 6), loaded and checked; read-only, shareable between threads."""

    def __init__(self, path):
        self._handle = None
        self.path = os.fspath(path)
        handle = ctypes.c_void_p()
        _check(_lib.tp_scene_load(self.path.encode(), ctypes.byref(handle)))
        self._handle = handle
        self.obstacle_names = [_lib.tp_scene_obstacle_name(handle, i).decode()
                               for i in range(_lib.tp_scene_n_obstacles(handle))]

    def close(self):
        if self._handle:
            _lib.tp_scene_free(self._handle)
            self._handle = None

    def __del__(self):
        self.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def check(self, proprio, actions, model=None, **params):
        """Checks one chunk from the robot state proprio (the raw vector run --proprio takes). actions: n_steps x
        action_dim (a model's Result.actions); it is not modified. model: take the motion model from its metadata.
        params: any field of default_params(), overriding. Raises ValueError / TypeError for a bad argument and
        thinkproprio.Error for what the C API refuses (NaN / Inf, an index outside proprio, a bad tool size)."""
        if not self._handle:
            raise ValueError("check: the scene is closed")
        p = default_params(model)
        unknown = sorted(set(params) - set(p))
        if unknown:
            raise TypeError("check: unknown parameter %s (the fields are %s)" % (", ".join(unknown), ", ".join(p)))
        p.update(params)
        a = np.array(actions, dtype=np.float32, order="C")  # a copy: the C call rewrites it under truncate / stop
        if a.ndim != 2 or not 1 <= a.shape[0] <= MAX_STEPS or a.shape[1] < 6:
            raise ValueError("actions: expected an n_steps x action_dim array (1 <= n_steps <= %d, action_dim >= 6), "
                             "got shape %s" % (MAX_STEPS, a.shape))
        q = np.ascontiguousarray(np.asarray(proprio, dtype=np.float64).reshape(-1))
        c = _from_dict(p, a.shape[1])
        r = _ShieldResult()
        _check(_lib.tp_check_chunk(self._handle, q.ctypes.data_as(ctypes.POINTER(ctypes.c_double)), q.size,
                                   a.ctypes.data_as(ctypes.POINTER(ctypes.c_float)), a.size, c, ctypes.byref(r)))
        steps = []
        for t in range(r.n_steps):
            s = r.steps[t]
            steps.append({
                "step": t, "safe": s.flags == 0, "position": list(s.position), "orientation": list(s.orientation),
                "collision": bool(s.flags & _COLLISION),
                "obstacle": self.obstacle_names[s.obstacle] if s.flags & _COLLISION else None,
                "n_obstacles": s.n_obstacles, "depth": s.depth, "direction": list(s.direction),
                "swept_only": bool(s.flags & _SWEPT_ONLY), "outside_workspace": bool(s.flags & _OUTSIDE_WORKSPACE),
                "workspace_excess": s.workspace_excess})
        return Verdict(safe=bool(r.safe), first_unsafe_step=None if r.first_unsafe_step < 0 else r.first_unsafe_step,
                       modified=bool(r.modified), actions=a, steps=steps, policy=p["policy"])
