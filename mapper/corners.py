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
All edges of a frame are fitted together; the loops run compiled (``edgefit_kernel.py``) when numba is
installed, in numpy otherwise.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ramdesign.dictionaries import MarkerDictionary
from ramdesign.marker_image import marker_cells

from .camera import Camera
from .edgefit_kernel import band_kernel
from .rays import LazyRays, undistort_pixels
from .render import RayMap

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

    def _cells(self, marker_id: int) -> np.ndarray:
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
        if band_kernel is not None:
            return self._band_compiled(gray, ids, corners, corners_u, lines, ok)
        xs, ys, vals, eidx = [], [], [], []
        for i in range(len(corners)):
            if not ok[i]:
                continue
            c = corners[i]
            cu = corners_u[i]
            lengths = np.linalg.norm(np.roll(cu, -1, axis=0) - cu, axis=1)   # edge k: corner k -> k+1
            inner = self._inner(int(ids[i]))
            rows = []
            for k in range(4):
                # the band's width is set by the module size across this edge: the adjacent edges' length
                mod_across = 0.5 * (lengths[k - 1] + lengths[(k + 1) % 4]) / m
                mod_along = lengths[k] / m
                if mod_across < MIN_MODULE_PX or mod_along < MIN_MODULE_PX:
                    break
                a, b = c[k], c[(k + 1) % 4]
                reach = 1.5 * mod_across + 2.0
                x0 = int(np.floor(min(a[0], b[0]) - reach))
                x1 = int(np.ceil(max(a[0], b[0]) + reach) + 1)
                y0 = int(np.floor(min(a[1], b[1]) - reach))
                y1 = int(np.ceil(max(a[1], b[1]) + reach) + 1)
                if x0 < 0 or y0 < 0 or x1 > W or y1 > H:
                    break                                            # the image border cuts the band
                nx, ny, rho = lines[i, k]
                pa, e = cu[k], cu[(k + 1) % 4] - cu[k]
                end = END_MODULES / m
                outward = OUT_MODULES * mod_across
                ux = self.rays.x[y0:y1, x0:x1] * fx
                uy = self.rays.y[y0:y1, x0:x1] * fx
                d = nx * ux + ny * uy - rho                          # undistorted px, + outward
                t = ((ux - pa[0]) * e[0] + (uy - pa[1]) * e[1]) / (lengths[k] ** 2)
                cell_idx = np.clip((t * m).astype(int), 0, m - 1)
                # a symmetric window: half a module each side of the edge
                inward = np.where(inner[k][cell_idx], IN_BLACK_MODULES, IN_WHITE_MODULES) * mod_across
                sel = (t > end) & (t < 1 - end) & (d < outward) & (d > -inward)
                ux_s, uy_s, v_s = ux[sel], uy[sel], gray[y0:y1, x0:x1][sel].astype(float)
                if len(v_s) < MIN_PIXELS_PER_EDGE:
                    break
                if len(v_s) > MAX_PIXELS_PER_EDGE:      # big markers: a regular subset is plenty
                    idx = np.linspace(0, len(v_s) - 1, MAX_PIXELS_PER_EDGE).astype(int)
                    ux_s, uy_s, v_s = ux_s[idx], uy_s[idx], v_s[idx]
                rows.append((ux_s, uy_s, v_s, np.full(len(v_s), 4 * i + k)))
            if len(rows) < 4:
                ok[i] = False
                continue
            for ux_, uy_, v_, e_ in rows:
                xs.append(ux_)
                ys.append(uy_)
                vals.append(v_)
                eidx.append(e_)
        if not xs:
            return None
        return {"x": np.concatenate(xs), "y": np.concatenate(ys), "v": np.concatenate(vals),
                "e": np.concatenate(eidx), "n_edges": 4 * len(corners), "ok_marker": ok}

    def _inner(self, marker_id: int) -> np.ndarray:
        """(4,m) bool: the cells just inside each border edge (TL-TR, TR-BR, BR-BL, BL-TL), in edge order."""
        cache = self.__dict__.setdefault("_inner_cache", {})
        if marker_id not in cache:
            cells, m = self._cells(marker_id), self.dictionary.modules
            cache[marker_id] = np.stack([cells[1, :], cells[:, m - 2], cells[m - 2, ::-1], cells[::-1, 1]])
        return cache[marker_id]

    def _band_compiled(self, gray, ids, corners, corners_u, lines, ok):
        """``_band`` in one compiled call over all markers (tested equal to the loop above)."""
        n = len(corners)
        inner = np.stack([self._inner(int(i)) for i in ids])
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
    """Fit every edge: the compiled kernel when numba is there, else the numpy reference."""
    from .edgefit_kernel import fit_kernel

    if fit_kernel is None:
        return _fit_edges_numpy(band, lines0, iterations)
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
    from .edgefit_kernel import levels_kernel

    if levels_kernel is not None:
        lo, hi = levels_kernel(v, starts.astype(np.int64), counts.astype(np.int64), 0.15, 0.85)
    else:
        order = np.lexsort((v, e))
        vs = v[order]
        lo = vs[starts + (0.15 * counts).astype(int)]
        hi = vs[starts + (0.85 * counts).astype(int)]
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


def _fit_edges_numpy(band: dict, lines0: np.ndarray, iterations: int = 4):
    """Batched LM over all edges in numpy: the reference the compiled kernel is tested against.

    Pixels arrive grouped by edge (``band["e"]`` non-decreasing), so per-edge sums are one ``reduceat``.
    """
    from scipy.special import ndtr   # imported here: the compiled path (the usual one) does not need scipy

    x, y, v, e_full = band["x"], band["y"], band["v"], band["e"]
    present_ids, starts = np.unique(e_full, return_index=True)
    e = np.searchsorted(present_ids, e_full)                 # compact edge index per pixel
    n = len(present_ids)
    counts = np.diff(np.r_[starts, len(v)])
    P = _initial_parameters(v, e, starts, counts, lines0[present_ids])
    lam = np.full(n, 1e-3)
    pairs = [(i, j) for i in range(5) for j in range(i, 5)]
    pi = np.array([p[0] for p in pairs])
    pj = np.array([p[1] for p in pairs])

    def evaluate(P):
        th, rh, aa, bb, ls = (P[e, j] for j in range(5))
        c, s_ = np.cos(th), np.sin(th)
        sig = np.exp(np.clip(ls, -6, 3))
        z = (c * x + s_ * y - rh) / sig
        Phi = ndtr(z)
        r = aa + bb * Phi - v
        return r, (z, Phi, sig, c, s_, bb)

    def cost(r):
        return np.add.reduceat(r * r, starts)

    r, aux = evaluate(P)
    C = cost(r)
    for _ in range(iterations):
        z, Phi, sig, c, s_, bb = aux
        phi = INV_SQRT_2PI * np.exp(-0.5 * z * z)
        g = bb * phi / sig
        J = np.stack([g * (-s_ * x + c * y), -g, np.ones_like(z), Phi, -bb * phi * z], axis=1)
        sums = np.add.reduceat(np.concatenate([J[:, pi] * J[:, pj], J * r[:, None]], axis=1), starts)
        JTJ = np.zeros((n, 5, 5))
        JTJ[:, pi, pj] = sums[:, :15]
        JTJ[:, pj, pi] = sums[:, :15]
        JTr = sums[:, 15:]
        diag = np.einsum("eii->ei", JTJ)
        A = JTJ + (lam[:, None] * (diag + 1e-9))[:, :, None] * np.eye(5)[None]
        step = -np.linalg.solve(A, JTr[..., None])[..., 0]
        Pn = P + step
        rn, auxn = evaluate(Pn)
        Cn = cost(rn)
        better = Cn < C
        lam = np.where(better, lam * 0.3, lam * 10.0)
        if not better.any():
            break
        P = np.where(better[:, None], Pn, P)
        bp = better[e]
        r = np.where(bp, rn, r)
        aux = tuple(np.where(bp, an, ao) for an, ao in zip(auxn, aux))
        C = np.where(better, Cn, C)
        if np.all(np.abs(step[:, 1]) < 1e-5):
            break
    return _finish(P, C, counts, present_ids, lines0)
