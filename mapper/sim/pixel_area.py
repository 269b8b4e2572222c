"""Exact pixel-area integration of piecewise-constant planar textures (the renderer's antialiasing core).

A pixel is the unit square of offsets (s, t) in [-1/2, 1/2]^2 around its centre. Near the pixel, the map
from pixel offsets to texture-plane coordinates is affine, q = q0 + A (s, t) (A from the homography and the
lens distortion's Jacobian), so a straight texture edge is a straight line in (s, t) and the covered area is
computed in closed form (one edge) or by clipping the square (two or more edges).

Why not plain supersampling: an N x N sample grid quantises the coverage of an axis-aligned edge to 1/N^2 of
a pixel, a bias of up to 1/(2N) px along the whole edge (0.17 px for N = 3). The mapper has to be tested at
0.05 px and the renderer must be ten times better than that: the closed form has no such bias.
"""

from __future__ import annotations

import numpy as np


def halfplane_fraction(a: np.ndarray, b: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Area of {(s,t) in the unit pixel square : a s + b t <= d}, elementwise.

    The sum of two centred uniforms scaled by |a| and |b| has a trapezoidal density; this is its CDF.
    """
    al = np.abs(a)
    be = np.abs(b)
    hi = np.maximum(al, be)
    lo = np.minimum(al, be)
    L = 0.5 * (hi + lo)
    M = 0.5 * (hi - lo)
    with np.errstate(divide="ignore", invalid="ignore"):
        tri = 2.0 * hi * lo
        f_low = np.where(tri > 0, (d + L) ** 2 / tri, 0.0)
        f_mid = np.where(hi > 0, lo / (2.0 * hi) + (d + M) / hi, 0.5)
        f_high = np.where(tri > 0, 1.0 - (L - d) ** 2 / tri, 1.0)
    out = np.where(d <= -L, 0.0, np.where(d >= L, 1.0,
                   np.where(d < -M, f_low, np.where(d <= M, f_mid, f_high))))
    # a = b = 0: the line does not depend on the offset: all or nothing
    return np.where(hi > 0, out, (d >= 0).astype(float))


def clip_square_area(n: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Area of the unit pixel square clipped by k half-planes n_j . (s,t) <= d_j.

    n: (M,k,2), d: (M,k). Vectorised Sutherland-Hodgman with a fixed number of vertex slots: an edge that
    lies wholly outside emits points on the clip line, which add zero-area spikes, so the signed shoelace
    area stays exact.
    """
    M, k = d.shape
    poly = np.broadcast_to(np.array([[-0.5, -0.5], [0.5, -0.5], [0.5, 0.5], [-0.5, 0.5]]), (M, 4, 2)).copy()
    for j in range(k):
        nj = n[:, j, None, :]                      # (M,1,2)
        dj = d[:, j, None]                         # (M,1)
        p = poly
        q = np.roll(poly, -1, axis=1)
        sp = np.sum(p * nj, axis=2) - dj           # > 0 outside
        sq = np.sum(q * nj, axis=2) - dj
        pin, qin = sp <= 0, sq <= 0
        with np.errstate(divide="ignore", invalid="ignore"):
            tcut = np.where(sp != sq, sp / (sp - sq), 0.0)
        inter = p + (q - p) * tcut[..., None]
        # a point on the clip line for edges wholly outside (q projected onto the line)
        nn = np.sum(nj * nj, axis=2, keepdims=True)
        online = q - nj * (sq[..., None] / np.where(nn > 0, nn, 1.0))
        first = np.where((pin & qin)[..., None], q, np.where((pin | qin)[..., None], inter, online))
        second = np.where(qin[..., None], q, np.where(pin[..., None], inter, online))
        poly = np.stack([first, second], axis=2).reshape(M, -1, 2)
    x, y = poly[..., 0], poly[..., 1]
    return 0.5 * np.abs(np.sum(x * np.roll(y, -1, axis=1) - np.roll(x, -1, axis=1) * y, axis=1))


def grid_integral(q: np.ndarray, A: np.ndarray, bx: np.ndarray, by: np.ndarray, tables: list[np.ndarray],
                  *, fallback_samples: int = 8, point_samples: int | None = None) -> list[np.ndarray]:
    """Integrate axis-aligned piecewise-constant textures over pixel footprints.

    q: (M,2) texture coordinates of the pixel centres; A: (M,2,2) d q / d (s,t).
    bx (nx,), by (ny,): sorted breakpoints; region (i, j) is bx[i-1] <= x < bx[i], by[j-1] <= y < by[j].
    tables: each (nx+1, ny+1): the texture's value per region.
    Returns one (M,) array per table: the mean of the texture over each pixel footprint.

    A footprint that crosses at most one x and one y breakpoint is integrated exactly; one that crosses
    more (grazing views, cells under a pixel wide) falls back to fallback_samples^2 point samples.
    ``point_samples`` = N point-samples every pixel on an N x N grid instead (classic supersampling, kept
    as the benchmark's baseline).
    """
    if point_samples:
        return _sampled(q, A, bx, by, tables, np.arange(len(q)), point_samples, [np.zeros(len(q)) for _ in tables])
    ix = np.searchsorted(bx, q[:, 0], side="right")
    iy = np.searchsorted(by, q[:, 1], side="right")
    ex = 0.5 * (np.abs(A[:, 0, 0]) + np.abs(A[:, 0, 1]))
    ey = 0.5 * (np.abs(A[:, 1, 0]) + np.abs(A[:, 1, 1]))
    bxp = np.r_[-np.inf, bx, np.inf]
    byp = np.r_[-np.inf, by, np.inf]
    # nearest breakpoint on each side: left = bxp[ix], right = bxp[ix + 1]
    dl, dr = q[:, 0] - bxp[ix], bxp[ix + 1] - q[:, 0]
    use_left = dl < dr
    gx = np.where(use_left, bxp[ix], bxp[ix + 1])
    far_x = np.where(use_left, dr, dl)
    db, dt = q[:, 1] - byp[iy], byp[iy + 1] - q[:, 1]
    use_low = db < dt
    gy = np.where(use_low, byp[iy], byp[iy + 1])
    far_y = np.where(use_low, dt, db)
    cx = np.abs(q[:, 0] - gx) < ex
    cy = np.abs(q[:, 1] - gy) < ey
    complex_ = (far_x < ex) | (far_y < ey) | ~np.isfinite(ex) | ~np.isfinite(ey)
    # regions below / above the chosen breakpoint
    ixl = np.where(use_left, ix - 1, ix)
    iyl = np.where(use_low, iy - 1, iy)
    ixl_c = np.clip(ixl, 0, len(bx))
    ixh_c = np.clip(ixl + 1, 0, len(bx))
    iyl_c = np.clip(iyl, 0, len(by))
    iyh_c = np.clip(iyl + 1, 0, len(by))
    fx = np.where(q[:, 0] < gx, 1.0, 0.0)
    fy = np.where(q[:, 1] < gy, 1.0, 0.0)
    i = np.flatnonzero(cx)
    fx[i] = halfplane_fraction(A[i, 0, 0], A[i, 0, 1], gx[i] - q[i, 0])
    i = np.flatnonzero(cy)
    fy[i] = halfplane_fraction(A[i, 1, 0], A[i, 1, 1], gy[i] - q[i, 1])
    both = cx & cy & ~complex_
    f00 = fx * fy
    if np.any(both):
        idx = np.flatnonzero(both)
        n = np.stack([A[idx, 0, :], A[idx, 1, :]], axis=1)
        d = np.stack([gx[idx] - q[idx, 0], gy[idx] - q[idx, 1]], axis=1)
        f00[idx] = clip_square_area(n, d)
    f01 = fx - f00          # x below, y above
    f10 = fy - f00          # x above, y below
    f11 = 1.0 - fx - fy + f00
    out = []
    for tab in tables:
        v = (f00 * tab[ixl_c, iyl_c] + f01 * tab[ixl_c, iyh_c] + f10 * tab[ixh_c, iyl_c] + f11 * tab[ixh_c, iyh_c])
        out.append(v)
    if np.any(complex_):
        out = _sampled(q, A, bx, by, tables, np.flatnonzero(complex_), fallback_samples, out)
    return out


def _sampled(q, A, bx, by, tables, idx, S, out):
    """Point-sample pixels ``idx`` on an S x S grid of their footprints; write the means into ``out``."""
    o = (np.arange(S) + 0.5) / S - 0.5
    ss, tt = np.meshgrid(o, o)
    st = np.stack([ss.ravel(), tt.ravel()], axis=1)           # (S*S, 2)
    qs = q[idx, None, :] + np.einsum("mij,sj->msi", A[idx], st)
    jx = np.searchsorted(bx, qs[..., 0], side="right")
    jy = np.searchsorted(by, qs[..., 1], side="right")
    for v, tab in zip(out, tables):
        v[idx] = np.mean(tab[jx, jy], axis=1)
    return out


def polygon_coverage(q: np.ndarray, A: np.ndarray, normals: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """Fraction of each pixel footprint inside the convex polygon {x : normals_j . x <= offsets_j}.

    q (M,2), A (M,2,2), normals (k,2) unit, offsets (k,). Exact under the affine footprint.
    """
    dist = offsets[None, :] - q @ normals.T                    # (M,k) > 0 inside
    nA = np.einsum("kj,mji->mki", normals, A)                  # (M,k,2): normal in offset space
    ext = 0.5 * (np.abs(nA[..., 0]) + np.abs(nA[..., 1]))
    inside = np.all(dist >= ext, axis=1)
    outside = np.any(dist <= -ext, axis=1)
    cov = inside.astype(float)
    part = ~inside & ~outside
    if np.any(part):
        idx = np.flatnonzero(part)
        cov[idx] = clip_square_area(nA[idx], dist[idx])
    return cov
