"""Measure the renderer against geometry: edge positions by area integration versus the exact projection.

With noise and blur off, the ink fraction summed along a pixel row across a marker's outer border is the
distance from the row's start to the edge. ``edge_errors`` returns measured minus projected position for
every usable row of the left and right borders. Used by the unit test and by ``bench/bench_render.py``.
"""

from __future__ import annotations

import math

import numpy as np

from ramdesign.dictionaries import resolve_dictionary
from ramdesign.geometry import marker_corners_local
from ramdesign.marker_image import marker_cells
from ramdesign.transforms import transform_points

from mapper.camera import Camera
from mapper.camera.rays import RayMap
from mapper.sim.render import Layer, render_layers
from mapper.sim.target import ALBEDO_INK, ALBEDO_PAPER, sticker_texture


def _edge_truth_u(cam: Camera, T: np.ndarray, p0: np.ndarray, p1: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """u where the projected 3D segment p0-p1 crosses each pixel row v (pixel centres)."""
    t = np.linspace(0, 1, 20001)[:, None]
    uv = cam.project(transform_points(T, p0 + t * (p1 - p0)))
    order = np.argsort(uv[:, 1])
    return np.interp(rows, uv[order, 1], uv[order, 0])


def edge_errors(cam: Camera, T_cam_marker: np.ndarray, *, marker_m: float = 0.088, tile_m: float = 0.107,
                point_samples: int | None = None, rays: RayMap | None = None) -> np.ndarray:
    """(n,) measured - true u (px) along the left and right borders of a rendered marker (id 3, MIP_36h12)."""
    rays = rays or RayMap.of(cam)
    d = resolve_dictionary("ARUCO_MIP_36h12")
    tex = sticker_texture(marker_cells(d, 3), marker_m, tile_m, under=0.0)
    value, _ = render_layers(rays, [Layer("m", np.eye(4), tex)], T_cam_marker, {}, point_samples=point_samples)
    c = marker_corners_local(marker_m)
    uv_c = cam.project(transform_points(T_cam_marker, c))
    module_px = np.min(np.linalg.norm(uv_c - np.roll(uv_c, -1, axis=0), axis=1)) / d.modules
    if module_px < 4:
        raise ValueError(f"marker modules are {module_px:.1f} px: too small to measure edges on")
    errors = []
    for a, b, ink_on_right in ((0, 3, True), (1, 2, False)):
        v_lo, v_hi = sorted((uv_c[a, 1], uv_c[b, 1]))
        rows = np.arange(math.ceil(v_lo + 1.5 * module_px), math.floor(v_hi - 1.5 * module_px))
        u_true = _edge_truth_u(cam, T_cam_marker, c[a], c[b], rows)
        w = int(0.6 * module_px)
        for v, ue in zip(rows, u_true):
            ua, ub = int(round(ue)) - w, int(round(ue)) + w
            ink = (ALBEDO_PAPER - value[v, ua:ub + 1]) / (ALBEDO_PAPER - ALBEDO_INK)
            if min(ink[0], 1 - ink[0]) > 1e-6 or min(ink[-1], 1 - ink[-1]) > 1e-6:
                raise ValueError(f"row {v}: the profile window does not end on pure paper and ink")
            paper_len = np.sum(1.0 - ink) if ink_on_right else np.sum(ink)
            errors.append((ua - 0.5) + paper_len - ue)
    return np.array(errors)
