"""The metrological renderer: planar textured layers seen through a distorted camera, area-integrated.

Every pixel looks up its own undistorted ray and the ray's Jacobian (``camera.rays.RayMap``, computed once per camera),
so lens distortion is applied exactly; each planar layer (a body face, a sticker) maps rays to its plane by a
homography, and ``coverage`` integrates the layer's piecewise-constant texture over the pixel's footprint in
closed form. Back faces are culled; the body is convex, so front layers never overlap except a sticker lying
on its face, which is drawn on top of it.

Radiometry is linear: layer values are albedo x shade in [0, 1]; ``render`` returns the value image and the
coverage of the target (1 - coverage is where the background shows).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mapper.camera import Camera
from mapper.camera.rays import RayMap
from mapper.sim.pixel_area import grid_integral, polygon_coverage


@dataclass(frozen=True)
class GridTexture:
    """Axis-aligned piecewise-constant texture: ``value``/``cover`` (nx+1, ny+1) over breakpoints bx, by (m).

    ``value`` is added to the image (albedo, or albedo change for a sticker over its face); ``cover`` is how
    much of the background it hides (1 for a body face, 0 for a sticker lying on one).
    """

    bx: np.ndarray
    by: np.ndarray
    value: np.ndarray
    cover: np.ndarray

    def outline(self) -> np.ndarray:
        x0, x1, y0, y1 = self.bx[0], self.bx[-1], self.by[0], self.by[-1]
        return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])


@dataclass(frozen=True)
class PolygonTexture:
    """A uniform convex polygon (k,2) in plane coordinates (m), counter-clockwise."""

    vertices: np.ndarray
    value: float

    def outline(self) -> np.ndarray:
        return self.vertices

    def halfplanes(self) -> tuple[np.ndarray, np.ndarray]:
        v = self.vertices
        e = np.roll(v, -1, axis=0) - v
        n = np.stack([e[:, 1], -e[:, 0]], axis=1)       # outward for CCW
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        return n, np.sum(n * v, axis=1)


@dataclass(frozen=True)
class Layer:
    """A planar layer: its pose in the RAM frame (plane = its x-y plane, +z out of the body) and texture."""

    name: str
    T_ram_layer: np.ndarray
    texture: GridTexture | PolygonTexture


def _bbox(camera: Camera, T_cam_layer: np.ndarray, outline: np.ndarray, margin: int = 2):
    """Pixel bounding box (x0, x1, y0, y1) of a layer's outline, edges densely sampled for distortion."""
    k = len(outline)
    t = np.linspace(0.0, 1.0, 17)[:-1]
    pts = np.concatenate([outline[i] + t[:, None] * (outline[(i + 1) % k] - outline[i]) for i in range(k)])
    p = np.c_[pts, np.zeros(len(pts))] @ T_cam_layer[:3, :3].T + T_cam_layer[:3, 3]
    if np.any(p[:, 2] <= 1e-6):
        return None
    uv = camera.project(p)
    x0 = max(int(np.floor(uv[:, 0].min())) - margin, 0)
    x1 = min(int(np.ceil(uv[:, 0].max())) + margin + 1, camera.width)
    y0 = max(int(np.floor(uv[:, 1].min())) - margin, 0)
    y1 = min(int(np.ceil(uv[:, 1].max())) + margin + 1, camera.height)
    if x0 >= x1 or y0 >= y1:
        return None
    return x0, x1, y0, y1


def _faces_camera(T_cam_layer: np.ndarray) -> bool:
    """The layer's front (+z) faces the camera: a back face, with the camera behind its plane, is not drawn."""
    return bool(T_cam_layer[:3, 2] @ T_cam_layer[:3, 3] < 0)


def _union(boxes) -> tuple[int, int, int, int] | None:
    boxes = [b for b in boxes if b is not None]
    if not boxes:
        return None
    return (min(b[0] for b in boxes), max(b[1] for b in boxes), min(b[2] for b in boxes), max(b[3] for b in boxes))


def _layer_box(cam: Camera, layer: Layer, T_cam_ram: np.ndarray, row_poses: np.ndarray | None):
    """A layer's pixel box (x0, x1, y0, y1), or None; with a rolling shutter, over its first, middle and last
    rows' poses too."""
    outline = layer.texture.outline()
    box = _bbox(cam, T_cam_ram @ layer.T_ram_layer, outline)
    if row_poses is None:
        return box
    return _union([box, *(_bbox(cam, row_poses[r] @ layer.T_ram_layer, outline)
                          for r in (0, len(row_poses) // 2, -1))])


def layers_box(cam: Camera, layers: list[Layer], T_cam_ram: np.ndarray,
               row_poses: np.ndarray | None = None) -> tuple[int, int, int, int] | None:
    """The pixel box (x0, x1, y0, y1) holding every front-facing layer ``render_layers`` would draw, or None."""
    boxes = []
    for layer in layers:
        if _faces_camera(T_cam_ram @ layer.T_ram_layer):
            boxes.append(_layer_box(cam, layer, T_cam_ram, row_poses))
    return _union(boxes)


def render_layers(rays: RayMap, layers: list[Layer], T_cam_ram: np.ndarray, shade: dict[str, float], *,
                  point_samples: int | None = None,
                  row_poses: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Integrate every front-facing layer over every pixel.

    shade: layer name -> radiometric factor (lighting) multiplied into its value.
    point_samples: None integrates in closed form; N point-samples N x N per pixel (the benchmark's
        baseline; polygons stay exact).
    row_poses: (H,4,4) T_cam_ram of each image row (a rolling shutter: rows exposed at different times);
        each row is then rendered exactly through its own pose. ``T_cam_ram`` decides the culling.
    Returns (value (H,W), cover (H,W)) float64.
    """
    cam = rays.camera
    value = np.zeros((cam.height, cam.width))
    cover = np.zeros((cam.height, cam.width))
    for layer in layers:
        T = T_cam_ram @ layer.T_ram_layer
        if not _faces_camera(T):
            continue
        o_cam = T[:3, 3]
        tex = layer.texture
        box = _layer_box(cam, layer, T_cam_ram, row_poses)
        if box is None:
            continue
        x0, x1, y0, y1 = box
        sl = (slice(y0, y1), slice(x0, x1))
        x, y = rays.x[sl], rays.y[sl]
        # plane (qx, qy, 1) -> ray * depth is H = [r1 r2 t]; rays -> plane is its inverse (one per row with a
        # rolling shutter: its entries are then (rows, 1) columns that broadcast along the row)
        if row_poses is None:
            a = np.linalg.inv(np.column_stack([T[:3, 0], T[:3, 1], o_cam]))
        else:
            Tr = row_poses[y0:y1] @ layer.T_ram_layer
            a = np.linalg.inv(np.stack([Tr[:, :3, 0], Tr[:, :3, 1], Tr[:, :3, 3]], axis=-1))[:, None]
            a = np.moveaxis(a, (2, 3), (0, 1))        # a[i, j] is then a (rows, 1) column
        h3 = a[2, 0] * x + a[2, 1] * y + a[2, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / h3
            q1 = (a[0, 0] * x + a[0, 1] * y + a[0, 2]) * inv
            q2 = (a[1, 0] * x + a[1, 1] * y + a[1, 2]) * inv
            d1x, d1y = (a[0, 0] - q1 * a[2, 0]) * inv, (a[0, 1] - q1 * a[2, 1]) * inv
            d2x, d2y = (a[1, 0] - q2 * a[2, 0]) * inv, (a[1, 1] - q2 * a[2, 1]) * inv
        J00, J01, J10, J11 = (c[sl] for c in rays.J)
        A00 = d1x * J00 + d1y * J10
        A01 = d1x * J01 + d1y * J11
        A10 = d2x * J00 + d2y * J10
        A11 = d2x * J01 + d2y * J11
        ex = 0.5 * (np.abs(A00) + np.abs(A01))
        ey = 0.5 * (np.abs(A10) + np.abs(A11))
        lo, hi = tex.outline().min(axis=0), tex.outline().max(axis=0)
        near = ((h3 > 0) & (q1 > lo[0] - ex) & (q1 < hi[0] + ex) & (q2 > lo[1] - ey) & (q2 < hi[1] + ey)
                & np.isfinite(ex) & np.isfinite(ey))
        idx = np.flatnonzero(near)
        if len(idx) == 0:
            continue
        q = np.stack([q1.ravel()[idx], q2.ravel()[idx]], axis=1)
        A = np.stack([A00.ravel()[idx], A01.ravel()[idx], A10.ravel()[idx], A11.ravel()[idx]], axis=1).reshape(-1, 2, 2)
        if isinstance(tex, GridTexture):
            val, cov = grid_integral(q, A, tex.bx, tex.by, [tex.value, tex.cover], point_samples=point_samples)
        else:
            n, d = tex.halfplanes()
            cov = polygon_coverage(q, A, n, d)
            val = cov * tex.value
        s = shade.get(layer.name, 1.0)
        flat_v = np.zeros(near.size)
        flat_c = np.zeros(near.size)
        flat_v[idx] = val * s
        flat_c[idx] = cov
        value[sl] += flat_v.reshape(near.shape)
        cover[sl] += flat_c.reshape(near.shape)
    return value, np.clip(cover, 0.0, 1.0)
