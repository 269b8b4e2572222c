"""A cluttered, seeded background: a room (cube map at infinity) looked up by world ray direction.

Looking it up by direction (not by pixel) makes the clutter move with the camera as a real scene would; a
cube map has no poles to pinch. The walls hold distractors a marker detector has to reject: dark squares,
quads with light interiors, lines.
"""

from __future__ import annotations

import numpy as np

from mapper.camera.rays import RayMap

FACE = 768                 # cube face side, texels


def environment_texture(rng: np.random.Generator) -> np.ndarray:
    """(FACE, 6 * FACE) float32 atlas in [0, 1] of the six walls (+x, -x, +y, -y, +z, -z)."""
    return np.hstack([_wall(rng) for _ in range(6)])


def _wall(rng: np.random.Generator) -> np.ndarray:
    """(FACE, FACE) float32: gradients, rectangles, lines and marker-like distractors."""
    import cv2

    yy, xx = np.mgrid[0:FACE, 0:FACE].astype(np.float32)
    img = 0.35 + 0.15 * np.sin(xx / FACE * 2 * np.pi * rng.integers(1, 4) + rng.uniform(0, 6)) \
        + 0.1 * (yy / FACE)
    img = img.astype(np.float32)
    for _ in range(25):      # furniture-like rectangles
        x, y = int(rng.integers(0, FACE)), int(rng.integers(0, FACE))
        w, h = int(rng.integers(20, 260)), int(rng.integers(20, 200))
        cv2.rectangle(img, (x, y), (x + w, y + h), float(rng.uniform(0.05, 0.85)), -1)
    for _ in range(15):      # cables, edges
        p = tuple(int(v) for v in rng.integers(0, [FACE, FACE]))
        q = tuple(int(v) for v in rng.integers(0, [FACE, FACE]))
        cv2.line(img, p, q, float(rng.uniform(0.0, 0.9)), int(rng.integers(1, 8)), cv2.LINE_AA)
    for _ in range(10):      # distractor quads: dark frames with light interiors, like marker borders
        c = rng.integers(0, [FACE, FACE]).astype(np.float32)
        s = float(rng.uniform(12, 60))
        a = float(rng.uniform(0, np.pi))
        quad = c + s * np.array([[np.cos(a + k * np.pi / 2), np.sin(a + k * np.pi / 2)] for k in range(4)])
        cv2.fillConvexPoly(img, quad.astype(np.int32), float(rng.uniform(0.0, 0.1)), cv2.LINE_AA)
        cv2.fillConvexPoly(img, (c + 0.55 * (quad - c)).astype(np.int32), float(rng.uniform(0.6, 0.95)), cv2.LINE_AA)
    noise = cv2.GaussianBlur(rng.normal(0, 0.06, (FACE, FACE)).astype(np.float32), (0, 0), 3)
    return np.clip(img + noise, 0.0, 1.0)


def background_image(rays: RayMap, texture: np.ndarray, R_world_cam: np.ndarray, *, step: int = 4) -> np.ndarray:
    """(H, W) float32 background seen by the camera with orientation ``R_world_cam``.

    Directions are computed on a grid every ``step`` pixels and interpolated: the background needs no
    sub-pixel accuracy.
    """
    import cv2

    H, W = rays.x.shape
    x = rays.x[::step, ::step]
    y = rays.y[::step, ::step]
    d = np.stack([x, y, np.ones_like(x)], axis=-1) @ R_world_cam.T
    a = np.abs(d)
    axis = np.argmax(a, axis=-1)
    major = np.take_along_axis(a, axis[..., None], axis=-1)[..., 0]
    sign = np.take_along_axis(d, axis[..., None], axis=-1)[..., 0] > 0
    face = 2 * axis + (~sign)                                  # 0:+x 1:-x 2:+y 3:-y 4:+z 5:-z
    u_comp = np.where(axis == 0, d[..., 1], d[..., 0])
    v_comp = np.where(axis == 2, d[..., 1], d[..., 2])
    u = 0.5 * (u_comp / major + 1.0) * (FACE - 1)
    v = 0.5 * (1.0 - v_comp / major) * (FACE - 1)
    mx = (u + face * FACE).astype(np.float32)
    my = v.astype(np.float32)
    small = cv2.remap(texture, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return cv2.resize(small, (W, H), interpolation=cv2.INTER_LINEAR)
