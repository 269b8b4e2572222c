"""numpy references of the compiled kernels, the oracles ``test_kernels.py`` checks them against.

They are written for clarity, array at a time, and follow the kernels' steps exactly, so a kernel and its
oracle agree to rounding.
"""

from __future__ import annotations

import numpy as np
from scipy.special import ndtr

from mapper.camera.projection import project, undistort_normalized, pixels_to_normalized
from mapper.detection import corners
from mapper.detection.corners import (END_MODULES, IN_BLACK_MODULES, IN_WHITE_MODULES, MAX_PIXELS_PER_EDGE,
                                      MIN_MODULE_PX, MIN_PIXELS_PER_EDGE, OUT_MODULES)
from ramdesign.transforms import R_from_r, skew

INV_SQRT_2PI = 1.0 / np.sqrt(2.0 * np.pi)


def band(refiner, gray, ids, corners, corners_u, lines, ok):
    """``EdgeRefiner._band_compiled``: the pixels near each border edge, edge by edge."""
    H, W = gray.shape
    m = refiner.dictionary.modules
    fx = refiner.camera.K[0, 0]
    xs, ys, vals, eidx = [], [], [], []
    for i in range(len(corners)):
        if not ok[i]:
            continue
        c = corners[i]
        cu = corners_u[i]
        lengths = np.linalg.norm(np.roll(cu, -1, axis=0) - cu, axis=1)   # edge k: corner k -> k+1
        inner = refiner.inner_cells(int(ids[i]))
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
            ux = refiner.rays.x[y0:y1, x0:x1] * fx
            uy = refiner.rays.y[y0:y1, x0:x1] * fx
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



def initial_parameters(v, e, starts, counts, lines):
    """``corners._initial_parameters`` with the levels by sorting."""
    order = np.lexsort((v, e))
    vs = v[order]
    lo = vs[starts + (0.15 * counts).astype(int)]
    hi = vs[starts + (0.85 * counts).astype(int)]
    theta = np.arctan2(lines[:, 1], lines[:, 0])
    return np.stack([theta, lines[:, 2].copy(), lo, hi - lo, np.zeros(len(lines))], axis=1)


def fit_edges(band: dict, lines0: np.ndarray, iterations: int = 4):
    """``corners._fit_edges`` as a batched LM over all edges in numpy.

    Pixels arrive grouped by edge (``band["e"]`` non-decreasing), so per-edge sums are one ``reduceat``.
    """
    x, y, v, e_full = band["x"], band["y"], band["v"], band["e"]
    present_ids, starts = np.unique(e_full, return_index=True)
    e = np.searchsorted(present_ids, e_full)                 # compact edge index per pixel
    n = len(present_ids)
    counts = np.diff(np.r_[starts, len(v)])
    P = initial_parameters(v, e, starts, counts, lines0[present_ids])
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
    return corners._finish(P, C, counts, present_ids, lines0)


def undistort_pixels(camera, uv: np.ndarray) -> np.ndarray:
    """``camera.rays.undistort_pixels`` by the numpy Newton of ``projection.undistort_normalized``."""
    return undistort_normalized(pixels_to_normalized(uv, camera.K), camera.dist14)


def huber_weights(norms: np.ndarray, delta: float) -> np.ndarray:
    return np.where(norms <= delta, 1.0, delta / np.maximum(norms, 1e-12))


def _pose_residuals(T, obj, img, K, dist):
    q = obj @ T[:3, :3].T                       # R X
    uv, Jp = project(q + T[:3, 3], K, dist, jacobian=True)
    J = np.concatenate([np.einsum("nab,nbc->nac", Jp, -skew(q)), Jp], axis=-1)      # (n,2,6)
    return uv - img, J


def refine_pose(obj, img, camera, T0, *, delta_px: float = 1.0, iterations: int = 20, tol: float = 1e-7):
    """``estimator.pnp.refine_pose``: Huber-weighted LM, left rotation increments."""
    from ramdesign.transforms import nearest_rotation

    K, dist = camera.K, camera.dist14
    T = T0.copy()
    T[:3, :3] = nearest_rotation(T[:3, :3])
    lam = 1e-3
    r, J = _pose_residuals(T, obj, img, K, dist)
    for _ in range(iterations):
        w = huber_weights(np.linalg.norm(r, axis=1), delta_px)
        Jw = J * w[:, None, None]
        A = np.einsum("nri,nrj->ij", Jw, J)
        g = np.einsum("nri,nr->i", Jw, r)
        cost = float(np.sum(w[:, None] * r * r))
        step = -np.linalg.solve(A + lam * np.diag(np.diag(A)) + 1e-12 * np.eye(6), g)
        Tn = T.copy()
        Tn[:3, :3] = R_from_r(step[:3]) @ T[:3, :3]
        Tn[:3, 3] = T[:3, 3] + step[3:]
        rn, Jn = _pose_residuals(Tn, obj, img, K, dist)
        if float(np.sum(w[:, None] * rn * rn)) < cost:
            T, r, J = Tn, rn, Jn
            lam = max(lam * 0.3, 1e-9)
            if np.max(np.abs(step)) < tol:
                break
        else:
            lam *= 10
            if lam > 1e6:
                break
    A = np.einsum("nri,nrj->ij", J, J)
    return T, A, r
