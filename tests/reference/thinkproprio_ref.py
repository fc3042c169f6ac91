#!/usr/bin/env python3
"""Independent PyTorch reference implementation of ThinkProprio / FLOWER inference.

Written from docs/model-spec.md (sections 1-4, 9, 10) only.  Everything is computed in
float64 (torch.float64) except the numerics pinned by spec 9.10:
  * t_embedder frequency table computed in float32 (as torch does), then used in float64;
  * the frequency embedder's whole sinusoid (input 3.0, max period 1000) in float32;
  * RoPE cos/sin and Florence pos_idx_to_embed taken from the checkpoint buffers (computed in float32 as torch does
    when absent); every stored table is recomputed from its formula and must agree within TABLE_TOL, so a wrong
    table in a checkpoint (e.g. one written by our own synth) cannot hide;
  * proprio binning in double, in the written order;
  * selector argmax: lowest index on exact ties;
  * positions renumbered 0..N-1 after selection.

Run with Debian's python (torch 1.13):  /usr/bin/python3 tests/reference/thinkproprio_ref.py --help
"""
import argparse
import json
import math
import os
import struct
import sys
import warnings

import numpy as np
import torch
import torch.nn.functional as F

DT = torch.float64

CLIP_MEAN = (0.48145466, 0.4578275, 0.40821073)
CLIP_STD = (0.26862954, 0.26130258, 0.27577711)

PROMPT_TEMPLATE = ("Agent Type: 1-arm Franka Panda, Action Space: Delta End-Effector,  "
                   "Task Instruction: {instruction}")

# ---------------------------------------------------------------------------------------------
# configuration (spec 10.1): missing keys take the full Florence-2-large / FLOWER values
# ---------------------------------------------------------------------------------------------
FULL_DEFAULTS = {
    "davit_dims": [256, 512, 1024, 2048], "davit_depths": [1, 1, 9, 1],
    "davit_heads": [8, 16, 32, 64], "davit_groups": [8, 16, 32, 64],
    "window_size": 12, "patch_size": [7, 3, 3, 3], "patch_stride": [4, 2, 2, 2],
    "patch_padding": [3, 1, 1, 1], "patch_prenorm": [False, True, True, True],
    "mlp_ratio": 4.0, "pos_embed_rows": 50, "temporal_max": 100, "image_size": 224,
    "text_d": 1024, "text_layers": 12, "text_heads": 16, "text_ffn": 4096, "vocab_rows": 51290,
    "max_positions": 1024, "pos_offset": 2, "max_text_length": 77, "eps_ln": 1e-5,
    "dit_dim": 1024, "dit_layers": 18, "dit_heads": 16, "dit_head_dim": 64, "dit_mlp_hidden": 2816,
    "lora_dim": 256, "freq_emb_size": 256, "query_seq_len": 100, "rope_theta": 32.0,
    "act_window": 10, "action_dim": 7, "action_type": "eef_delta", "n_action_spaces": 3,
    "num_sampling_steps": 4, "frequency_value": 3.0, "eps_rms": 1e-6,
    "d_q": 15, "proprio_mean": None, "proprio_std": None, "q_min": -3.0, "q_max": 3.0,
    "n_bins": 256, "vocab_V": 51289, "flower_mode": False,
}
INFORMATIONAL_KEYS = {"name", "seed", "n_tensors", "n_values", "train_steps", "batch", "lr",
                      "train_minutes"}


def make_config(raw):
    cfg = dict(FULL_DEFAULTS)
    unknown = []
    for k, v in (raw or {}).items():
        if k in FULL_DEFAULTS:
            cfg[k] = v
        elif k not in INFORMATIONAL_KEYS:
            unknown.append(k)
    if unknown:
        warnings.warn("unknown config keys ignored: %s" % ", ".join(sorted(unknown)))
    if cfg["proprio_mean"] is None:
        cfg["proprio_mean"] = [0.0] * cfg["d_q"]
    if cfg["proprio_std"] is None:
        cfg["proprio_std"] = [1.0] * cfg["d_q"]
    return cfg


# ---------------------------------------------------------------------------------------------
# checkpoint loading
# ---------------------------------------------------------------------------------------------
def _read_safetensors(path):
    # Tensor by tensor straight from the file (np.fromfile), so the peak memory is the tensors themselves, not the
    # whole file plus copies.
    sizes = {"F32": 4, "F16": 2, "BF16": 2, "F64": 8}
    out = {}
    with open(path, "rb") as f:
        (hlen,) = struct.unpack("<Q", f.read(8))
        header = json.loads(f.read(hlen).decode("utf-8"))
        base = 8 + hlen
        meta = header.pop("__metadata__", None) or {}
        for name, info in header.items():
            dtype, shape, (b, e) = info["dtype"], info["shape"], info["data_offsets"]
            if dtype not in sizes:
                raise ValueError("unsupported safetensors dtype %s for %s" % (dtype, name))
            n = (e - b) // sizes[dtype]
            f.seek(base + b)
            if dtype == "F32":
                arr = np.fromfile(f, dtype="<f4", count=n)
            elif dtype == "F16":
                arr = np.fromfile(f, dtype="<f2", count=n).astype(np.float32)
            elif dtype == "BF16":
                u16 = np.fromfile(f, dtype="<u2", count=n).astype(np.uint32)
                arr = (u16 << 16).view(np.float32)
            else:
                arr = np.fromfile(f, dtype="<f8", count=n)
            if arr.size != n:
                raise ValueError("%s: tensor %s is cut short" % (path, name))
            out[name] = torch.from_numpy(arr.reshape(shape))
    return out, meta


def normalize_keys(sd):
    """Loader key fixes of spec 5 / 9.10."""
    out = {}
    for k, v in sd.items():
        nk = k
        if nk.startswith("agent."):
            nk = nk[len("agent."):]
        if nk.startswith("vlm.language_encoder."):
            nk = "vlm.language_model.model.encoder." + nk[len("vlm.language_encoder."):]
        for a, b in ((".mlp.c_fc1.", ".mlp.fc1."), (".mlp.c_fc2.", ".mlp.fc2."),
                     (".mlp.c_proj.", ".mlp.proj.")):
            nk = nk.replace(a, b)
        if nk in out:
            raise ValueError("duplicate key after normalisation: %s" % nk)
        out[nk] = v
    shared = "vlm.language_model.model.shared.weight"
    alias = "vlm.language_model.model.encoder.embed_tokens.weight"
    if shared not in out and alias in out:
        out[shared] = out[alias]
    return out


def load_checkpoint(path, config_path=None, use_ema=False):
    """Returns (state_dict (float32/whatever tensors, normalised keys), cfg dict)."""
    raw_cfg = None
    if config_path:
        with open(config_path) as f:
            raw_cfg = json.load(f)
    elif os.path.exists(path + ".config.json"):
        with open(path + ".config.json") as f:
            raw_cfg = json.load(f)
    if path.endswith(".safetensors"):
        sd, meta = _read_safetensors(path)
        if raw_cfg is None and "config" in meta:
            raw_cfg = json.loads(meta["config"])
    else:
        ck = torch.load(path, map_location="cpu")
        if isinstance(ck, dict) and "state_dict" in ck:
            sd = dict(ck["state_dict"])
            if raw_cfg is None and isinstance(ck.get("hyper_parameters"), dict):
                raw_cfg = dict(ck["hyper_parameters"])
            if use_ema:
                ema = ck.get("callbacks", {}).get("EMA", {}).get("ema_weights")
                if ema is None:
                    raise ValueError("--ema asked but checkpoint has no callbacks.EMA.ema_weights")
                keys = list(sd.keys())
                if len(ema) != len(keys):
                    raise ValueError("EMA list length %d != state_dict length %d" % (len(ema), len(keys)))
                for k, t in zip(keys, ema):
                    if tuple(t.shape) != tuple(sd[k].shape):
                        raise ValueError("EMA shape mismatch at %s" % k)
                    sd[k] = t
        else:
            sd = dict(ck)
    sd = normalize_keys(sd)
    return sd, make_config(raw_cfg)


def sha256_file(path):
    import hashlib
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


# ---------------------------------------------------------------------------------------------
# preprocessing
# ---------------------------------------------------------------------------------------------
def preprocess_u8(img_u8, dtype=DT):
    """uint8 HxWx3 (already at model size) -> normalised [3,H,W] tensor (spec 2)."""
    a = np.asarray(img_u8)
    assert a.dtype == np.uint8 and a.ndim == 3 and a.shape[2] == 3, a.shape
    x = torch.from_numpy(a.astype(np.float64)).permute(2, 0, 1) / 255.0
    mean = torch.tensor(CLIP_MEAN, dtype=torch.float64).view(3, 1, 1)
    std = torch.tensor(CLIP_STD, dtype=torch.float64).view(3, 1, 1)
    return ((x - mean) / std).to(dtype)


def tv_resize(img_chw, size):
    """torchvision.transforms.Resize(size, antialias=True) applied to a [3,H,W] tensor
    (uint8 or float); returns the same dtype (uint8 path rounds, as torchvision does)."""
    import torchvision.transforms as T
    return T.Resize(size, antialias=True)(img_chw)


def build_prompt(instruction, template=PROMPT_TEMPLATE):
    """Spec 2 "Text prompt": the template filled in, then as FLOWER's generate_policy_prompt does: the whole string
    stripped (str.strip(): every str.isspace() code point), split on "\n", every piece stripped, joined with " "."""
    prompt = template.replace("{instruction}", instruction, 1).strip()
    return " ".join(line.strip() for line in prompt.split("\n"))


def truncate_ids(ids, max_len=77):
    ids = list(ids)
    if len(ids) > max_len:
        ids = ids[:max_len - 1] + [ids[-1]]
    return ids


def proprio_bins(q, cfg):
    """Spec 9.2, in double precision and in exactly the written order."""
    q = np.asarray(q, dtype=np.float64)
    d_q = cfg["d_q"]
    if q.shape != (d_q,):
        raise ValueError("proprio vector has length %s, expected %d" % (q.shape, d_q))
    if not np.all(np.isfinite(q)):
        raise ValueError("proprio vector has NaN/inf")
    mean = np.asarray(cfg["proprio_mean"], dtype=np.float64)
    std = np.asarray(cfg["proprio_std"], dtype=np.float64)
    qmin, qmax, B = float(cfg["q_min"]), float(cfg["q_max"]), int(cfg["n_bins"])
    n = (q - mean) / std
    c = np.clip(n, qmin, qmax)
    u = (c - qmin) / (qmax - qmin) * (B - 1)
    b = np.floor(u).astype(np.int64)
    ids = int(cfg["vocab_V"]) - 1 - b
    return ids, b, u


# ---------------------------------------------------------------------------------------------
# basic ops
# ---------------------------------------------------------------------------------------------
def layer_norm(x, w, b, eps):
    return F.layer_norm(x, (x.shape[-1],), w, b, eps)


def rms_norm(x, w, eps):
    y = x * torch.rsqrt(x.pow(2).mean(-1, keepdim=True) + eps)
    return y * w if w is not None else y


def stateless_norm(x):
    mean = x.mean(-1, keepdim=True)
    var = x.var(-1, keepdim=True, unbiased=False)
    return (x - mean) / torch.sqrt(var + 1e-6)


def linear(x, w, b=None):
    return F.linear(x, w, b)


def softmax(x, dim=-1):
    return torch.softmax(x, dim=dim)


# ---------------------------------------------------------------------------------------------
# the model
# ---------------------------------------------------------------------------------------------
def temporal_table(T, C):
    """Florence's PositionalEmbeddingCosine1D buffer pos_idx_to_embed [T, C] (spec 1.3 item 2), float32 as torch
    computes it: even channels sin(p * exp(-ln(1e4) * 2i / C)), odd channels cos(same)."""
    den = torch.exp(-math.log(10000) * torch.arange(0, C, 2) / C)
    fr = torch.arange(0, T).reshape(T, 1) * den
    pe = torch.zeros((T, C))
    pe[:, 0::2] = torch.sin(fr)
    pe[:, 1::2] = torch.cos(fr)
    return pe


def rope_tables(n_pos, hd, theta):
    """FLOWER's self-attention RoPE buffers cos, sin [n_pos, hd/2] (spec 3.2 6a), float32 as torch computes them:
    angle(p, i) = p * theta^(-2i / hd)."""
    fr = float(theta) ** (-torch.arange(0, hd, 2).float() / hd)
    ang = torch.arange(n_pos).float().unsqueeze(1) * fr.unsqueeze(0)
    return ang.cos(), ang.sin()


# Two float32 evaluations of the same formula differ by rounding only: torch-written tables equal torch's exactly;
# synth's (float32 libm) differ by up to 3.8e-6 in the last rows, where the angle p * freq is largest. A wrong
# formula (frequency, layout, sin/cos order, interleaving) is off by O(0.1) somewhere.
TABLE_TOL = {torch.float32: 1e-5, torch.float16: 1e-3, torch.bfloat16: 8e-3}


def check_stored_table(sd, key, computed):
    """A buffer the checkpoint stores must be the formula's table (within TABLE_TOL in the buffer's dtype).
    Returns the max abs difference, or None when the checkpoint has no such buffer."""
    buf = sd.get(key)
    if buf is None:
        return None
    if tuple(buf.shape) != tuple(computed.shape):
        raise ValueError("%s has shape %s, its formula gives %s" % (key, tuple(buf.shape), tuple(computed.shape)))
    d = (buf.double() - computed.to(buf.dtype).double()).abs()
    m = d.max().item() if d.numel() else 0.0
    if not m <= TABLE_TOL.get(buf.dtype, 1e-5):  # also fails on NaN
        raise ValueError("%s differs from its formula: max abs %.3g at %s" % (
            key, m, tuple(int(i) for i in (d == d.max()).nonzero()[0])))
    return m


class ThinkProprioRef:
    def __init__(self, sd, cfg, dtype=DT):
        self.cfg = cfg
        self.dtype = dtype
        self.sd_raw = sd
        self.p = {k: v.to(dtype) if v.is_floating_point() else v for k, v in sd.items()}
        has_selector = any(k.startswith("selector.") for k in sd)
        self.flower_mode = bool(cfg.get("flower_mode")) or not has_selector
        if not has_selector and not cfg.get("flower_mode"):
            warnings.warn("checkpoint has no selector.* tensors: running FLOWER mode (spec 9.7)")
        if not self.flower_mode and "selector.ctx_proj.weight" not in sd:
            raise ValueError("ThinkProprio checkpoint needs selector.ctx_proj.weight")
        self._check_shapes()
        self._check_tables()

    def P(self, k):
        if k not in self.p:
            raise KeyError("missing tensor %s" % k)
        return self.p[k]

    def opt(self, k):
        return self.p.get(k)

    def _check_shapes(self):
        c = self.cfg
        D = c["text_d"]
        sh = self.P("vlm.language_model.model.shared.weight").shape
        if tuple(sh) != (c["vocab_rows"], D):
            raise ValueError("shared table %s contradicts config (%d,%d)" % (tuple(sh), c["vocab_rows"], D))
        ip = self.P("vlm.image_projection").shape
        if tuple(ip) != (c["davit_dims"][-1], D):
            raise ValueError("image_projection shape %s contradicts config" % (tuple(ip),))
        if tuple(self.P("cond_linear.weight").shape) != (c["dit_dim"], D):
            raise ValueError("cond_linear shape contradicts config")

    # ---------------- DaViT (spec 1.2) ----------------
    def _dwconv_res(self, x, H, W, pre):
        C = x.shape[-1]
        img = x.transpose(0, 1).reshape(1, C, H, W)
        y = F.conv2d(img, self.P(pre + ".fn.dw.weight"), self.P(pre + ".fn.dw.bias"),
                     stride=1, padding=1, groups=C)
        return x + y.reshape(C, H * W).transpose(0, 1)

    def _window_attn(self, x, H, W, pre, heads):
        ws = self.cfg["window_size"]
        C = x.shape[-1]
        hd = C // heads
        u = layer_norm(x, self.P(pre + ".norm.weight"), self.P(pre + ".norm.bias"), self.cfg["eps_ln"])
        u = u.reshape(H, W, C)
        pad_r = (ws - W % ws) % ws
        pad_b = (ws - H % ws) % ws
        u = F.pad(u, (0, 0, 0, pad_r, 0, pad_b))  # zeros AFTER the LayerNorm
        Hp, Wp = H + pad_b, W + pad_r
        nh, nw = Hp // ws, Wp // ws
        win = u.reshape(nh, ws, nw, ws, C).permute(0, 2, 1, 3, 4).reshape(nh * nw, ws * ws, C)
        qkv = linear(win, self.P(pre + ".fn.qkv.weight"), self.P(pre + ".fn.qkv.bias"))
        qkv = qkv.reshape(nh * nw, ws * ws, 3, heads, hd).permute(2, 0, 3, 1, 4)
        q, k, v = qkv[0], qkv[1], qkv[2]
        q = q * (hd ** -0.5)
        a = softmax(q @ k.transpose(-2, -1))  # no mask, no relative position bias
        o = (a @ v).transpose(1, 2).reshape(nh * nw, ws * ws, C)
        o = linear(o, self.P(pre + ".fn.proj.weight"), self.P(pre + ".fn.proj.bias"))
        o = o.reshape(nh, nw, ws, ws, C).permute(0, 2, 1, 3, 4).reshape(Hp, Wp, C)
        o = o[:H, :W, :].reshape(H * W, C)
        return x + o

    def _channel_attn(self, x, pre, groups):
        N, C = x.shape
        cg = C // groups
        u = layer_norm(x, self.P(pre + ".norm.weight"), self.P(pre + ".norm.bias"), self.cfg["eps_ln"])
        qkv = linear(u, self.P(pre + ".fn.qkv.weight"), self.P(pre + ".fn.qkv.bias"))
        qkv = qkv.reshape(N, 3, groups, cg).permute(1, 2, 0, 3)  # (3, G, N, cg)
        q, k, v = qkv[0], qkv[1], qkv[2]
        q = q * (float(N) ** -0.5)
        a = softmax(q.transpose(-1, -2) @ k)  # (G, cg, cg)
        o = (a @ v.transpose(-1, -2)).transpose(-1, -2)  # (G, N, cg)
        o = o.transpose(0, 1).reshape(N, C)
        o = linear(o, self.P(pre + ".fn.proj.weight"), self.P(pre + ".fn.proj.bias"))
        return x + o

    def _ffn(self, x, pre):
        u = layer_norm(x, self.P(pre + ".norm.weight"), self.P(pre + ".norm.bias"), self.cfg["eps_ln"])
        h = F.gelu(linear(u, self.P(pre + ".fn.net.fc1.weight"), self.P(pre + ".fn.net.fc1.bias")))
        return x + linear(h, self.P(pre + ".fn.net.fc2.weight"), self.P(pre + ".fn.net.fc2.bias"))

    def davit(self, pixel):
        """pixel [3,H,W] -> (tokens [h*w, C_last], h, w)."""
        c = self.cfg
        x = None
        H = W = None
        for i in range(len(c["davit_dims"])):
            pre = "vlm.vision_tower.convs.%d" % i
            k, s, p = c["patch_size"][i], c["patch_stride"][i], c["patch_padding"][i]
            nw_, nb_ = self.P(pre + ".norm.weight"), self.P(pre + ".norm.bias")
            if i == 0:
                img = pixel.unsqueeze(0)
            else:
                if c["patch_prenorm"][i]:
                    x = layer_norm(x, nw_, nb_, c["eps_ln"])
                img = x.transpose(0, 1).reshape(1, x.shape[1], H, W)
            y = F.conv2d(img, self.P(pre + ".proj.weight"), self.P(pre + ".proj.bias"), stride=s, padding=p)
            _, Cn, H, W = y.shape
            x = y.reshape(Cn, H * W).transpose(0, 1)
            if not c["patch_prenorm"][i]:  # post-norm (stage 0); a pre-norm never applies to the image input
                x = layer_norm(x, nw_, nb_, c["eps_ln"])
            for j in range(c["davit_depths"][i]):
                bp = "vlm.vision_tower.blocks.%d.%d" % (i, j)
                sb = bp + ".spatial_block"
                x = self._dwconv_res(x, H, W, sb + ".conv1")
                x = self._window_attn(x, H, W, sb + ".window_attn", c["davit_heads"][i])
                x = self._dwconv_res(x, H, W, sb + ".conv2")
                x = self._ffn(x, sb + ".ffn")
                cb = bp + ".channel_block"
                x = self._dwconv_res(x, H, W, cb + ".conv1")
                x = self._channel_attn(x, cb + ".channel_attn", c["davit_groups"][i])
                x = self._dwconv_res(x, H, W, cb + ".conv2")
                x = self._ffn(x, cb + ".ffn")
        return x, H, W

    def _check_tables(self):
        """Recompute every stored table from its formula (spec 1.3 item 2, 3.2 step 6a) and require agreement.
        self.stored_tables: {key: max abs difference} for the tables the checkpoint has."""
        c = self.cfg
        self.stored_tables = {}
        checks = [("vlm.visual_temporal_embed.pos_idx_to_embed",
                   temporal_table(c["temporal_max"], c["davit_dims"][-1]))]
        cos, sin = rope_tables(c["query_seq_len"], c["dit_dim"] // c["dit_heads"], c["rope_theta"])
        for i in range(c["dit_layers"]):
            checks += [("dit.%d.self_attn.cos" % i, cos), ("dit.%d.self_attn.sin" % i, sin)]
        for key, table in checks:
            m = check_stored_table(self.sd_raw, key, table)
            if m is not None:
                self.stored_tables[key] = m

    def _temporal_row0(self, C):
        buf = self.opt("vlm.visual_temporal_embed.pos_idx_to_embed")
        if buf is not None:  # agrees with the formula (checked in _check_tables)
            return buf[0]
        return temporal_table(self.cfg["temporal_max"], C)[0].to(self.dtype)

    def encode_image(self, pixel):
        """Florence _encode_image (spec 1.3): returns dict(davit=[hw,C], tokens=[1+hw, D])."""
        x, h, w = self.davit(pixel)
        assert h == w, "non-square feature map"
        C = x.shape[1]
        col = self.P("vlm.image_pos_embed.column_embeddings.weight")[:w]  # [w, C/2]
        row = self.P("vlm.image_pos_embed.row_embeddings.weight")[:h]
        pos = torch.cat([col.unsqueeze(0).expand(h, w, -1), row.unsqueeze(1).expand(h, w, -1)], dim=-1)
        y = x + pos.reshape(h * w, C)
        y = y + self._temporal_row0(C).unsqueeze(0)
        y = torch.cat([y.mean(dim=0, keepdim=True), y], dim=0)
        y = y @ self.P("vlm.image_projection")
        y = layer_norm(y, self.P("vlm.image_proj_norm.weight"), self.P("vlm.image_proj_norm.bias"),
                       self.cfg["eps_ln"])
        return {"davit": x, "tokens": y}

    # ---------------- selector (spec 9.4) ----------------
    def _srms(self, x, key):
        return rms_norm(x, self.opt(key), 1e-6)

    def selector(self, Hv, Hl, Hq):
        D = Hv.shape[1]
        Hv_t = self._srms(Hv, "selector.visual_norm.weight")
        out = {}
        masks = {}
        for br, G in (("lang", Hl), ("prop", Hq)):
            Gt = self._srms(G, "selector.%s.guide_norm.weight" % br)
            A = softmax(Hv_t @ Gt.transpose(0, 1) / math.sqrt(D))
            Q = A @ Gt
            S = self._srms(Q, "selector.%s.query_norm.weight" % br) @ Hv_t.transpose(0, 1) / math.sqrt(D)
            Sn = S.detach().cpu().numpy()
            z = np.argmax(Sn, axis=1).astype(np.int64)  # numpy: first occurrence on ties
            srt = np.sort(Sn, axis=1)
            margin = srt[:, -1] - srt[:, -2]
            m = np.zeros(Hv.shape[0], dtype=bool)
            m[z] = True
            out[br] = {"argmax": z, "mask": m, "margin": margin, "scores": Sn}
            masks[br] = m
        union = masks["lang"] | masks["prop"]
        out["union"] = union
        out["kept"] = np.nonzero(union)[0].astype(np.int64)
        out["counts"] = {
            "lang_only": int((masks["lang"] & ~masks["prop"]).sum()),
            "prop_only": int((masks["prop"] & ~masks["lang"]).sum()),
            "both": int((masks["lang"] & masks["prop"]).sum()),
            "union": int(union.sum()),
        }
        return out

    def ctx_token(self, Hv):
        b = self.opt("selector.ctx_proj.bias")
        return linear(Hv.mean(dim=0), self.P("selector.ctx_proj.weight"), b)

    def e_flow(self):
        pe = self.opt("prompt_embeds")
        if pe is not None:
            return pe.reshape(-1)
        return self.P("vlm.language_model.model.shared.weight")[51289]

    # ---------------- BART encoder (spec 1.4) ----------------
    def bart_encoder(self, x):
        c = self.cfg
        N, D = x.shape
        if N > c["max_positions"]:
            raise ValueError("encoder sequence %d longer than max_positions %d" % (N, c["max_positions"]))
        pre = "vlm.language_model.model.encoder"
        pos = self.P(pre + ".embed_positions.weight")[c["pos_offset"]:c["pos_offset"] + N]
        h = x + pos
        h = layer_norm(h, self.P(pre + ".layernorm_embedding.weight"), self.P(pre + ".layernorm_embedding.bias"),
                       c["eps_ln"])
        nh = c["text_heads"]
        hd = D // nh
        for l in range(c["text_layers"]):
            lp = "%s.layers.%d." % (pre, l)
            q = linear(h, self.P(lp + "self_attn.q_proj.weight"), self.P(lp + "self_attn.q_proj.bias")) * (hd ** -0.5)
            k = linear(h, self.P(lp + "self_attn.k_proj.weight"), self.P(lp + "self_attn.k_proj.bias"))
            v = linear(h, self.P(lp + "self_attn.v_proj.weight"), self.P(lp + "self_attn.v_proj.bias"))
            q = q.reshape(N, nh, hd).transpose(0, 1)
            k = k.reshape(N, nh, hd).transpose(0, 1)
            v = v.reshape(N, nh, hd).transpose(0, 1)
            a = softmax(q @ k.transpose(-1, -2))
            o = (a @ v).transpose(0, 1).reshape(N, D)
            o = linear(o, self.P(lp + "self_attn.out_proj.weight"), self.P(lp + "self_attn.out_proj.bias"))
            h = layer_norm(h + o, self.P(lp + "self_attn_layer_norm.weight"), self.P(lp + "self_attn_layer_norm.bias"),
                           c["eps_ln"])
            f = F.gelu(linear(h, self.P(lp + "fc1.weight"), self.P(lp + "fc1.bias")))
            f = linear(f, self.P(lp + "fc2.weight"), self.P(lp + "fc2.bias"))
            h = layer_norm(h + f, self.P(lp + "final_layer_norm.weight"), self.P(lp + "final_layer_norm.bias"),
                           c["eps_ln"])
        return h

    # ---------------- action head (spec 3) ----------------
    def _mlp2(self, x, pre):
        h = F.silu(linear(x, self.P(pre + ".mlp.0.weight"), self.P(pre + ".mlp.0.bias")))
        return linear(h, self.P(pre + ".mlp.2.weight"), self.P(pre + ".mlp.2.bias"))

    def t_sinusoid(self, t):
        half = self.cfg["freq_emb_size"] // 2
        # float32 table exactly as torch computes it (FLOWER TimestepEmbedder), then used in float64
        freqs32 = 1000 * torch.exp(-math.log(10000) * torch.arange(start=0, end=half) / half)
        assert freqs32.dtype == torch.float32
        args = torch.tensor([float(t)], dtype=self.dtype)[:, None] * freqs32.to(self.dtype)[None]
        return torch.cat([torch.cos(args), torch.sin(args)], dim=-1)[0]

    def freq_sinusoid(self):
        half = self.cfg["freq_emb_size"] // 2
        t = torch.tensor([float(self.cfg["frequency_value"])], dtype=torch.float32)
        freqs = torch.exp(-math.log(1000) * torch.arange(start=0, end=half, dtype=torch.float32) / half)
        args = t[:, None].float() * freqs[None]
        emb = torch.cat([torch.cos(args), torch.sin(args)], dim=-1)  # whole sinusoid float32
        return emb[0].to(self.dtype)

    def time_cond(self, t):
        te = self._mlp2(self.t_sinusoid(t), "t_embedder")
        fe = self._mlp2(self.freq_sinusoid(), "frequency_embedder")
        # proprio term: stateless_norm(0) = 0
        return stateless_norm(te) + stateless_norm(fe)

    def _rope(self, i, T, hd):
        cos = self.opt("dit.%d.self_attn.cos" % i)
        sin = self.opt("dit.%d.self_attn.sin" % i)
        if cos is None or sin is None:  # else they agree with the formula (checked in _check_tables)
            cos, sin = rope_tables(self.cfg["query_seq_len"], hd, self.cfg["rope_theta"])
            cos, sin = cos.to(self.dtype), sin.to(self.dtype)
        return cos[:T], sin[:T]

    @staticmethod
    def _apply_rope(x, cos, sin):
        x1, x2 = x.chunk(2, dim=-1)
        return torch.cat([x1 * cos - x2 * sin, x2 * cos + x1 * sin], dim=-1)

    def context(self, features):
        return linear(rms_norm(features, self.P("cond_norm.weight"), self.cfg["eps_rms"]),
                      self.P("cond_linear.weight"))

    def velocity(self, z, t, ctx):
        c = self.cfg
        eps = c["eps_rms"]
        at = c["action_type"]
        Dd = c["dit_dim"]
        nh = c["dit_heads"]
        hd = Dd // nh
        T = z.shape[0]
        x = linear(F.gelu(linear(z, self.P("action_encoders.%s.fc1.weight" % at),
                                 self.P("action_encoders.%s.fc1.bias" % at))),
                   self.P("action_encoders.%s.fc2.weight" % at), self.P("action_encoders.%s.fc2.bias" % at))
        cond = self.time_cond(t)
        g = linear(F.silu(cond), self.P("adaln.%s.modCX.1.weight" % at))
        n_chunks = g.shape[0] // Dd
        g = g.reshape(n_chunks, Dd)
        S = ctx.shape[0]
        causal = torch.triu(torch.ones(T, T, dtype=torch.bool), diagonal=1)
        for i in range(c["dit_layers"]):
            bp = "dit.%d." % i
            m = linear(F.silu(cond), self.P(bp + "adaLN_modulation.1.weight"), self.P(bp + "adaLN_modulation.1.bias"))
            m = linear(m, self.P(bp + "adaLN_modulation.2.weight"), self.P(bp + "adaLN_modulation.2.bias"))
            m = m.reshape(6, Dd) + g[:6]
            sh_msa, sc_msa, g_msa, sh_mlp, sc_mlp, g_mlp = m
            # a) causal self-attention with q/k RmsNorm and RoPE
            u = rms_norm(x, self.P(bp + "norm1.weight"), eps) * (1 + sc_msa) + sh_msa
            qkv = linear(u, self.P(bp + "self_attn.qkv.weight")).reshape(T, 3, nh, hd).permute(1, 2, 0, 3)
            q, k, v = qkv[0], qkv[1], qkv[2]
            q = rms_norm(q, self.P(bp + "self_attn.q_norm.weight"), eps)
            k = rms_norm(k, self.P(bp + "self_attn.k_norm.weight"), eps)
            cos, sin = self._rope(i, T, hd)
            q = self._apply_rope(q, cos, sin)
            k = self._apply_rope(k, cos, sin)
            s = (q @ k.transpose(-1, -2)) * (hd ** -0.5)
            s = s.masked_fill(causal, float("-inf"))
            o = (softmax(s) @ v).transpose(0, 1).reshape(T, Dd)
            o = linear(o, self.P(bp + "self_attn.proj.weight"))
            x = x + g_msa * o
            # b) cross-attention (no modulation, no gate)
            u = rms_norm(x, self.P(bp + "norm2.weight"), eps)
            q = linear(u, self.P(bp + "cross_attn.q_proj.weight")).reshape(T, nh, hd).transpose(0, 1)
            k = linear(ctx, self.P(bp + "cross_attn.k_proj.weight")).reshape(S, nh, hd).transpose(0, 1)
            v = linear(ctx, self.P(bp + "cross_attn.v_proj.weight")).reshape(S, nh, hd).transpose(0, 1)
            q = rms_norm(q, self.P(bp + "cross_attn.q_norm.weight"), eps)
            k = rms_norm(k, self.P(bp + "cross_attn.k_norm.weight"), eps)
            o = (softmax((q @ k.transpose(-1, -2)) * (hd ** -0.5)) @ v).transpose(0, 1).reshape(T, Dd)
            x = x + linear(o, self.P(bp + "cross_attn.proj.weight"))
            # c) SwiGLU MLP
            u = rms_norm(x, self.P(bp + "norm3.weight"), eps) * (1 + sc_mlp) + sh_mlp
            hdn = F.silu(linear(u, self.P(bp + "mlp.fc1.weight"))) * linear(u, self.P(bp + "mlp.fc2.weight"))
            x = x + g_mlp * linear(hdn, self.P(bp + "mlp.proj.weight"))
        v = linear(x, self.P("action_decoders.%s.weight" % at), self.P("action_decoders.%s.bias" % at))
        return v, cond

    # ---------------- full step ----------------
    def run(self, static_u8, gripper_u8, token_ids, proprio, noise, force_kept=None):
        """One control step; returns a dict of every intermediate.  force_kept (indices) overrides the
        selector's kept set (used only to measure float32-vs-float64 error downstream of the selector)."""
        c = self.cfg
        r = {}
        shared = self.P("vlm.language_model.model.shared.weight")
        px_s = preprocess_u8(static_u8, self.dtype)
        px_g = preprocess_u8(gripper_u8, self.dtype)
        r["pixel_static"] = px_s
        r["pixel_gripper"] = px_g
        es = self.encode_image(px_s)
        eg = self.encode_image(px_g)
        r["davit_static"] = es["davit"]
        r["davit_gripper"] = eg["davit"]
        Hv = torch.cat([es["tokens"], eg["tokens"]], dim=0)
        r["visual_tokens"] = Hv
        token_ids = truncate_ids(token_ids, c["max_text_length"])
        r["token_ids"] = token_ids
        Hl = shared[torch.tensor(token_ids, dtype=torch.long)]
        ef = self.e_flow()
        if self.flower_mode:
            seq = torch.cat([Hv, ef[None], Hl], dim=0)
            r["kept"] = None
        else:
            pids, _, u = proprio_bins(proprio, c)
            r["proprio_ids"] = pids
            r["proprio_bin_pos"] = u
            Hq = shared[torch.tensor(pids, dtype=torch.long)]
            sel = self.selector(Hv, Hl, Hq)
            r["selector"] = sel
            K = torch.tensor(sel["kept"] if force_kept is None else force_kept, dtype=torch.long)
            ctx_tok = self.ctx_token(Hv)
            r["context_token"] = ctx_tok
            seq = torch.cat([Hv[K], ctx_tok[None], ef[None], Hq, Hl], dim=0)
        r["encoder_input"] = seq
        feats = self.bart_encoder(seq)
        r["encoder_output"] = feats
        ctx = self.context(feats)
        r["context"] = ctx
        z = torch.as_tensor(np.asarray(noise), dtype=self.dtype).clone()
        steps = c["num_sampling_steps"]
        dt = 1.0 / steps
        vels, conds = [], []
        for i in range(steps, 0, -1):
            t = i / steps
            v, cond = self.velocity(z, t, ctx)
            vels.append(v)
            conds.append(cond)
            z = z - dt * v
        r["velocities"] = vels
        r["time_cond"] = torch.stack(conds)
        r["actions_preclamp"] = z
        r["actions"] = z.clamp(-1, 1)
        return r


# ---------------------------------------------------------------------------------------------
# tokenizer bridge (tests/reference/tokenizer/tokenize.mjs, written by another helper)
# ---------------------------------------------------------------------------------------------
def tokenize(strings, repo_root=None, max_length=77):
    import subprocess
    root = repo_root or os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    script = os.path.join(root, "tests", "reference", "tokenizer", "tokenize.mjs")
    if not os.path.exists(script):
        raise FileNotFoundError(script)
    out = subprocess.run(["node", script, "--max-length", str(max_length)], input=json.dumps(strings).encode(), stdout=subprocess.PIPE,
                         check=True, cwd=root).stdout
    return json.loads(out.decode())


def load_image(path):
    from PIL import Image
    return np.asarray(Image.open(path).convert("RGB"), dtype=np.uint8)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--ckpt", required=True, help=".ckpt/.pt/.safetensors")
    ap.add_argument("--config", help="configuration JSON (default: <ckpt>.config.json)")
    ap.add_argument("--ema", action="store_true", help="use checkpoint['callbacks']['EMA']['ema_weights']")
    ap.add_argument("--static", required=True, help="static view image (PNG, already at model size)")
    ap.add_argument("--gripper", required=True, help="gripper view image")
    ap.add_argument("--instruction", default="")
    ap.add_argument("--token-ids", help="comma-separated ids incl. <s> </s> (default: run the node tokenizer)")
    ap.add_argument("--proprio", default=None, help="comma-separated d_q floats (default zeros)")
    ap.add_argument("--noise-seed", type=int, default=0)
    ap.add_argument("--noise", help="noise .npy [act_window, action_dim] (overrides --noise-seed)")
    a = ap.parse_args(argv)
    sd, cfg = load_checkpoint(a.ckpt, a.config, a.ema)
    m = ThinkProprioRef(sd, cfg)
    if a.token_ids:
        ids = [int(s) for s in a.token_ids.split(",")]
    else:
        ids = tokenize([build_prompt(a.instruction)])[0]
    q = [float(s) for s in a.proprio.split(",")] if a.proprio else [0.0] * cfg["d_q"]
    if a.noise:
        noise = np.load(a.noise)
    else:
        noise = np.random.RandomState(a.noise_seed).standard_normal((cfg["act_window"], cfg["action_dim"])).astype(np.float32)
    r = m.run(load_image(a.static), load_image(a.gripper), ids, q, noise)
    info = {"flower_mode": m.flower_mode, "n_visual": int(r["visual_tokens"].shape[0]),
            "n_encoder_tokens": int(r["encoder_input"].shape[0])}
    if not m.flower_mode:
        info["counts"] = r["selector"]["counts"]
        info["kept"] = r["selector"]["kept"].tolist()
        info["proprio_ids"] = r["proprio_ids"].tolist()
    info["actions"] = r["actions"].tolist()
    print(json.dumps(info, indent=1))


if __name__ == "__main__":
    main()
