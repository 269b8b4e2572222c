"""Marker corners to a few hundredths of a pixel: each outer border edge fitted as a blurred step, in
undistorted coordinates, then the corners as intersections of the four lines.

Why not OpenCV's sub-pixel refinement: ``cornerSubPix`` looks at a small window round each corner, where
the two edges meet the code cells, and on oblique markers lands 0.2-0.6 px off, biased inwards, which
shrinks every marker's perimeter by about 0.3 % and so scales the whole map. Fitting the whole length of
each border edge uses hundreds of pixels per edge and no corner neighbourhood.

Model, per edge: a pixel at undistorted position x (in "undistorted pixels", the normalized coordinates
times fx) has intensity ``a + b * Phi((n . x - rho) / sigma)``, n = (cos theta, sin theta) pointing out of
the marker, so a is the black border's level and a + b the quiet zone's. Only pixels within half a module
(measured across this edge) of the border take part, on both sides: the window must be symmetric, because
the blurred-step model is not the exact pixel-integrated profile and an asymmetric window turns that
mismatch into a bias (measured: +-300 ppm of perimeter with a 0.5/1.5-module window). Half a module keeps
the fit off the code cells (they start one module inside) and inside the quiet zone (at least 3/4 module).
All edges of a frame are fitted together; the loops run compiled (``edgefit_kernel.py``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ramdesign.dictionaries import MarkerDictionary
from ramdesign.marker_image import marker_cells

from mapper.camera import Camera
from mapper.detection.edgefit_kernel import band_kernel, fit_kernel, levels_kernel
from mapper.camera.rays import LazyRays, RayMap, undistort_pixels

INV_SQRT_2PI = 1.0 / np.sqrt(2.0 * np.pi)
OUT_MODULES = 0.5          # window half-widths, in modules across the edge (see the docstring: keep them
IN_WHITE_MODULES = 0.5     # equal); the inner one may depend on whether the data cell next to the border
IN_BLACK_MODULES = 0.5     # is white or black
END_MODULES = 1.15      # leave out this much of each edge next to the corners
MAX_PIXELS_PER_EDGE = 600
MIN_PIXELS_PER_EDGE = 20
MIN_MODULE_PX = 4.0      # below this, blur and pixels leave too little border to fit


@dataclass
class EdgeRefiner:
    """Refines detected marker corners in one camera's images (holds the camera's ray map)."""

    camera: Camera
    rays: RayMap | LazyRays
    dictionary: MarkerDictionary

    @classmethod
    def for_camera(cls, camera: Camera, dictionary: MarkerDictionary,
                   rays: RayMap | LazyRays | None = None) -> "EdgeRefiner":
        """``rays``: a renderer's full ray map to share; by default the rays are undistorted as bands need them."""
        return cls(camera, rays or LazyRays(camera), dictionary)

    def cells(self, marker_id: int) -> np.ndarray:
        """(m,m) bool, True for black: the marker's cells, border included (cached)."""
        cache = self.__dict__.setdefault("_cell_cache", {})
        if marker_id not in cache:
            cache[marker_id] = marker_cells(self.dictionary, marker_id)
        return cache[marker_id]

    def refine(self, gray: np.ndarray, ids: np.ndarray, corners_px: np.ndarray, *, passes: int = 1):
        """Refine (n,4,2) pixel corners of markers ``ids`` in ``gray``.

        Returns (corners (n,4,2) float64, ok (n,) bool). A marker whose edges cannot be fitted (too small,
        too blurred, cut by the image border, low contrast) is returned unchanged with ok False.
        """
        corners = np.asarray(corners_px, float).reshape(-1, 4, 2).copy()
        n = len(corners)
        ok = np.ones(n, bool)
        if n == 0:
            return corners, ok
        fx = self.camera.K[0, 0]
        # undistorted-pixel coordinates of the corners
        lines = None
        for _ in range(passes):
            xu = undistort_pixels(self.camera, corners.reshape(-1, 2)).reshape(n, 4, 2) * fx     # (n,4,2)
            if lines is None:
                p0, p1 = xu, np.roll(xu, -1, axis=1)
                lines = _line_through(p0, p1)                            # (n,4,3): nx, ny, rho; n outward
            band = self._band(gray, ids, corners, xu, lines, ok)
            if band is None:
                break
            lines, ok_edges = _fit_edges(band, lines.reshape(-1, 3))
            lines = lines.reshape(n, 4, 3)
            ok &= ok_edges.reshape(n, 4).all(axis=1)
            new_u = _intersections(lines)                                 # (n,4,2) undistorted pixels
            moved = np.linalg.norm(new_u - xu, axis=2).max(axis=1)
            ok &= np.isfinite(moved) & (moved < 3.0)
            new = corners.copy()
            new[ok] = self.camera.project(np.concatenate([new_u[ok] / fx, np.ones(new_u[ok].shape[:-1] + (1,))],
                                                         axis=-1))
            corners = new
        return corners, ok

    def _band(self, gray, ids, corners, corners_u, lines, ok):
        """Pixels near each border edge: returns dict of flat arrays with an edge index per pixel."""
        H, W = gray.shape
        m = self.dictionary.modules
        fx = self.camera.K[0, 0]
        # every band lies within its marker's box grown by the widest reach (1.5 modules + 2 px)
        lo, hi = corners.min(axis=1), corners.max(axis=1)
        grow = 1.5 * np.linalg.norm(np.roll(corners_u, -1, axis=1) - corners_u, axis=2).max(axis=1) / m + 3.0
        self.rays.ensure([(np.floor(lo[i, 0] - grow[i]), np.ceil(hi[i, 0] + grow[i]) + 2,
                           np.floor(lo[i, 1] - grow[i]), np.ceil(hi[i, 1] + grow[i]) + 2)
                          for i in range(len(corners)) if ok[i] and np.isfinite(grow[i])])
        return self._band_compiled(gray, ids, corners, corners_u, lines, ok)

    def inner_cells(self, marker_id: int) -> np.ndarray:
        """(4,m) bool: the cells just inside each border edge (TL-TR, TR-BR, BR-BL, BL-TL), in edge order."""
        cache = self.__dict__.setdefault("_inner_cache", {})
        if marker_id not in cache:
            cells, m = self.cells(marker_id), self.dictionary.modules
            cache[marker_id] = np.stack([cells[1, :], cells[:, m - 2], cells[m - 2, ::-1], cells[::-1, 1]])
        return cache[marker_id]

    def _band_compiled(self, gray, ids, corners, corners_u, lines, ok):
        """The bands of all markers in one compiled call (``tests/oracles.py`` holds the numpy reference)."""
        n = len(corners)
        inner = np.stack([self.inner_cells(int(i)) for i in ids])
        cap = 4 * n * MAX_PIXELS_PER_EDGE
        x, y, v, e = np.empty(cap), np.empty(cap), np.empty(cap), np.empty(cap, np.int64)
        cnt = band_kernel(self.rays.x, self.rays.y, np.ascontiguousarray(gray), float(self.camera.K[0, 0]),
                          np.ascontiguousarray(corners, float), np.ascontiguousarray(corners_u, float),
                          np.ascontiguousarray(lines, float), inner, ok, MIN_MODULE_PX, END_MODULES, OUT_MODULES,
                          IN_BLACK_MODULES, IN_WHITE_MODULES, MAX_PIXELS_PER_EDGE, MIN_PIXELS_PER_EDGE, x, y, v, e)
        if cnt == 0:
            return None
        return {"x": x[:cnt], "y": y[:cnt], "v": v[:cnt], "e": e[:cnt], "n_edges": 4 * n, "ok_marker": ok}


def _line_through(p0: np.ndarray, p1: np.ndarray) -> np.ndarray:
    """Lines through p0->p1 (...,2) with the normal pointing to the left of the direction of travel.

    Corners run clockwise on screen (image y down), so "left" of TL->TR is up: out of the marker.
    """
    d = p1 - p0
    d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    n = np.stack([d[..., 1], -d[..., 0]], axis=-1)
    rho = np.sum(n * p0, axis=-1)
    return np.concatenate([n, rho[..., None]], axis=-1)


def _intersections(lines: np.ndarray) -> np.ndarray:
    """Corner k is where edge k-1 (ending at it) meets edge k (starting at it)."""
    prev = np.roll(lines, 1, axis=1)
    A = np.stack([prev[..., :2], lines[..., :2]], axis=-2)            # (n,4,2,2)
    r = np.stack([prev[..., 2], lines[..., 2]], axis=-1)              # (n,4,2)
    with np.errstate(all="ignore"):
        return np.linalg.solve(A, r[..., None])[..., 0]


def _fit_edges(band: dict, lines0: np.ndarray, iterations: int = 4):
    """Fit every edge (the compiled kernel; ``tests/oracles.py`` holds its numpy reference)."""
    x, y, v, e_full = band["x"], band["y"], band["v"], band["e"]
    present_ids, starts = np.unique(e_full, return_index=True)
    counts = np.diff(np.r_[starts, len(v)])
    e = np.searchsorted(present_ids, e_full)
    P0 = _initial_parameters(v, e, starts, counts, lines0[present_ids])
    P, C = fit_kernel(x, y, v, starts.astype(np.int64), counts.astype(np.int64), P0, iterations)
    return _finish(P, C, counts, present_ids, lines0)


def _initial_parameters(v, e, starts, counts, lines):
    """(n,5) start: the given lines, levels from each edge's 15th and 85th intensity percentiles (the band is
    half dark, half light), sigma 1."""
    lo, hi = levels_kernel(v, starts.astype(np.int64), counts.astype(np.int64), 0.15, 0.85)
    theta = np.arctan2(lines[:, 1], lines[:, 0])
    return np.stack([theta, lines[:, 2].copy(), lo, hi - lo, np.zeros(len(lines))], axis=1)


def _finish(P, C, counts, present_ids, lines0):
    """Lines (E,3) and per-edge success: enough contrast, a plausible blur, residuals small against it."""
    th, rh, aa, bb_, ls = P.T
    rms = np.sqrt(C / np.maximum(counts, 1))
    ok_p = (bb_ > 8.0) & (np.exp(ls) < 4.0) & (rms < 0.25 * np.abs(bb_)) & np.isfinite(rh)
    lines = np.array(lines0, float).copy()
    lines[present_ids] = np.stack([np.cos(th), np.sin(th), rh], axis=1)
    ok = np.zeros(len(lines0), bool)
    ok[present_ids] = ok_p
    return lines, ok
