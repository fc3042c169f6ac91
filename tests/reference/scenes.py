#!/usr/bin/env python3
"""Tiny deterministic tabletop scene renderer (numpy only).

A scene is a light table, three coloured square blocks (red, blue, pink) and a grey disc gripper,
all in world coordinates [0,1]^2 seen from above.  render_views(seed, size) returns
(static, gripper) uint8 HxWx3 images: the static view shows the whole table, the gripper view is a
zoomed crop (zoom 2.5) centred on the gripper.  Everything is a pure function of the seed.
"""
import numpy as np

COLOURS = {
    "red": (200, 40, 40),
    "blue": (40, 70, 200),
    "pink": (235, 120, 190),
}
GRIPPER_GREY = (120, 120, 125)
GRIPPER_DARK = (70, 70, 75)


def make_scene(seed):
    rs = np.random.RandomState(seed)
    blocks = []
    placed = []
    for name in ("red", "blue", "pink"):
        for _ in range(100):
            c = rs.uniform(0.15, 0.85, size=2)
            if all(np.hypot(*(c - p)) > 0.2 for p in placed):
                break
        placed.append(c)
        blocks.append({"colour": name, "centre": c, "half": rs.uniform(0.05, 0.075),
                       "angle": rs.uniform(0, np.pi / 2)})
    for _ in range(100):
        g = rs.uniform(0.15, 0.85, size=2)
        if all(np.hypot(*(g - p)) > 0.12 for p in placed):
            break
    table = np.array([rs.uniform(215, 235), rs.uniform(205, 225), rs.uniform(185, 205)])
    return {"blocks": blocks, "gripper": g, "gripper_r": rs.uniform(0.05, 0.065),
            "table": table, "light": rs.uniform(-0.08, 0.08, size=2)}


def _render(scene, size, centre, extent, ss=3):
    """Render the window of width `extent` (world units) centred at `centre`."""
    n = size * ss
    t = (np.arange(n) + 0.5) / n - 0.5
    wx = centre[0] + t[None, :] * extent  # x grows to the right (columns)
    wy = centre[1] + t[:, None] * extent  # y grows downwards (rows)
    wx = np.broadcast_to(wx, (n, n))
    wy = np.broadcast_to(wy, (n, n))
    # table with a smooth lighting gradient; outside the table: dark floor
    shade = 1.0 + scene["light"][0] * (wx - 0.5) + scene["light"][1] * (wy - 0.5)
    img = scene["table"][None, None, :] * shade[..., None]
    outside = (wx < 0) | (wx > 1) | (wy < 0) | (wy > 1)
    img = np.where(outside[..., None], np.array([60.0, 55.0, 50.0]), img)
    # blocks (rotated squares) with a darker rim
    for b in scene["blocks"]:
        dx, dy = wx - b["centre"][0], wy - b["centre"][1]
        ca, sa = np.cos(b["angle"]), np.sin(b["angle"])
        u, v = ca * dx + sa * dy, -sa * dx + ca * dy
        d = np.maximum(np.abs(u), np.abs(v))
        col = np.array(COLOURS[b["colour"]], dtype=np.float64)
        img = np.where((d <= b["half"])[..., None], col, img)
        img = np.where(((d <= b["half"]) & (d > b["half"] * 0.85))[..., None], col * 0.75, img)
    # gripper: grey disc with a dark ring and two finger pads
    g, r = scene["gripper"], scene["gripper_r"]
    rr = np.hypot(wx - g[0], wy - g[1])
    img = np.where((rr <= r)[..., None], np.array(GRIPPER_GREY, dtype=np.float64), img)
    img = np.where(((rr <= r) & (rr > 0.8 * r))[..., None], np.array(GRIPPER_DARK, dtype=np.float64), img)
    for sgn in (-1, 1):
        pad = (np.abs(wx - (g[0] + sgn * 0.45 * r)) < 0.12 * r) & (np.abs(wy - g[1]) < 0.35 * r)
        img = np.where(pad[..., None], np.array(GRIPPER_DARK, dtype=np.float64), img)
    img = img.reshape(size, ss, size, ss, 3).mean(axis=(1, 3))
    return np.clip(np.round(img), 0, 255).astype(np.uint8)


def render_views(seed, size=224, zoom=2.5):
    scene = make_scene(seed)
    static = _render(scene, size, (0.5, 0.5), 1.0)
    gripper = _render(scene, size, scene["gripper"], 1.0 / zoom)
    return static, gripper, scene


def describe(scene):
    return {"blocks": [{"colour": b["colour"], "centre": [float(x) for x in b["centre"]]} for b in scene["blocks"]],
            "gripper": [float(x) for x in scene["gripper"]]}


if __name__ == "__main__":
    import sys
    from PIL import Image
    seed = int(sys.argv[1]) if len(sys.argv) > 1 else 0
    size = int(sys.argv[2]) if len(sys.argv) > 2 else 224
    s, g, _ = render_views(seed, size)
    Image.fromarray(s).save("/tmp/scene_static_%d_%d.png" % (seed, size))
    Image.fromarray(g).save("/tmp/scene_gripper_%d_%d.png" % (seed, size))
    print("/tmp/scene_static_%d_%d.png" % (seed, size))
