"""The corner refiner's loops compiled (numba): the band selection, the edge-fit Levenberg-Marquardt and
the intensity levels it starts from.

Edge model: per edge, parameters (theta, rho, a, b, log sigma) and intensity
a + b Phi((cos theta x + sin theta y - rho)/sigma). Why compiled: the fit is a few thousand pixels per edge
and a handful of iterations; in numpy each step is dozens of small array operations whose overhead, not
arithmetic, sets the time (about 6 ms a frame). The loops do the same work in well under a millisecond.
``tests/oracles.py`` holds the numpy versions they are tested against.
"""

from __future__ import annotations

import math

import numpy as np

from mapper.jit import njit

INV_SQRT_2PI = 1.0 / math.sqrt(2.0 * math.pi)
INV_SQRT2 = 1.0 / math.sqrt(2.0)


def _normal_equations(x, y, v, s0, m, q, A, g):
    """Cost of parameters q over pixels s0..s0+m, and the Gauss-Newton normal equations (A, g) there."""
    c, s = math.cos(q[0]), math.sin(q[0])
    sig = math.exp(min(max(q[4], -6.0), 3.0))
    A[:, :] = 0.0
    g[:] = 0.0
    J = np.zeros(5)
    tot = 0.0
    for i in range(s0, s0 + m):
        z = (c * x[i] + s * y[i] - q[1]) / sig
        Phi = 0.5 * (1.0 + math.erf(z * INV_SQRT2))
        phi = INV_SQRT_2PI * math.exp(-0.5 * z * z)
        r = q[2] + q[3] * Phi - v[i]
        tot += r * r
        gg = q[3] * phi / sig
        J[0] = gg * (-s * x[i] + c * y[i])
        J[1] = -gg
        J[2] = 1.0
        J[3] = Phi
        J[4] = -q[3] * phi * z
        for a in range(5):
            g[a] += J[a] * r
            for b in range(a, 5):
                A[a, b] += J[a] * J[b]
    for a in range(5):
        for b in range(a):
            A[a, b] = A[b, a]
    return tot


def _kernel(x, y, v, starts, counts, P, iterations):
    """Per edge: LM from P[k]. Each trial point is visited once, for its cost and its normal equations
    together (kept when the step is taken), so an iteration costs one pass over the edge's pixels."""
    n = P.shape[0]
    cost_out = np.zeros(n)
    A, g = np.zeros((5, 5)), np.zeros(5)
    An, gn = np.zeros((5, 5)), np.zeros(5)
    D = np.zeros((5, 5))
    for k in range(n):
        s0, m = starts[k], counts[k]
        p = P[k].copy()
        lam = 1e-3
        C = _normal_equations(x, y, v, s0, m, p, A, g)
        for _ in range(iterations):
            D[:, :] = A
            for a in range(5):
                D[a, a] += lam * (A[a, a] + 1e-9)
            step = -np.linalg.solve(D, g)
            q = p + step
            Cn = _normal_equations(x, y, v, s0, m, q, An, gn)
            if Cn < C:
                p = q
                C = Cn
                A[:, :] = An
                g[:] = gn
                lam = max(lam * 0.3, 1e-12)
                if abs(step[1]) < 1e-5:
                    break
            else:
                lam *= 10.0
        P[k] = p
        cost_out[k] = C
    return P, cost_out


_normal_equations = njit(_normal_equations)
fit_kernel = njit(_kernel)


def _band_kernel(rx, ry, gray, fx, x0, x1, y0, y1, nx, ny, rho, pax, pay, ex, ey, inner, mod_across,
                 in_black, in_white, outward, end, out_x, out_y, out_v):
    """Pixels of one edge's band (see corners.EdgeRefiner._band), written into the out arrays; returns count."""
    m = inner.shape[0]
    L2 = ex * ex + ey * ey
    n = 0
    for r in range(y0, y1):
        for c in range(x0, x1):
            ux = rx[r, c] * fx
            uy = ry[r, c] * fx
            d = nx * ux + ny * uy - rho
            if d >= outward:
                continue
            t = ((ux - pax) * ex + (uy - pay) * ey) / L2
            if t <= end or t >= 1.0 - end:
                continue
            ci = int(t * m)
            ci = 0 if ci < 0 else (m - 1 if ci > m - 1 else ci)
            inward = (in_black if inner[ci] else in_white) * mod_across
            if d <= -inward:
                continue
            if n < out_x.shape[0]:
                out_x[n] = ux
                out_y[n] = uy
                out_v[n] = gray[r, c]
            n += 1
    return n


def _frame_band(rx, ry, gray, fx, corners, corners_u, lines, inner, ok, min_module, end_modules, out_modules,
                in_black, in_white, max_per_edge, min_per_edge, out_x, out_y, out_v, out_e):
    """Every marker's four bands in one call (see corners.EdgeRefiner._band, the reference): pixels written
    to the out arrays with edge index 4 i + k; a marker any of whose edges fails is dropped (ok[i] = False).
    Returns the number of pixels written."""
    H, W = gray.shape
    m = inner.shape[2]
    n_out = 0
    lengths = np.empty(4)
    for i in range(corners.shape[0]):
        if not ok[i]:
            continue
        first = n_out
        for k in range(4):
            kn = (k + 1) % 4
            lengths[k] = math.hypot(corners_u[i, kn, 0] - corners_u[i, k, 0],
                                    corners_u[i, kn, 1] - corners_u[i, k, 1])
        good = True
        for k in range(4):
            kn = (k + 1) % 4
            mod_across = 0.5 * (lengths[(k + 3) % 4] + lengths[kn]) / m
            mod_along = lengths[k] / m
            if mod_across < min_module or mod_along < min_module:
                good = False
                break
            ax, ay, bx, by = corners[i, k, 0], corners[i, k, 1], corners[i, kn, 0], corners[i, kn, 1]
            reach = 1.5 * mod_across + 2.0
            x0 = int(math.floor(min(ax, bx) - reach))
            x1 = int(math.ceil(max(ax, bx) + reach) + 1)
            y0 = int(math.floor(min(ay, by) - reach))
            y1 = int(math.ceil(max(ay, by) + reach) + 1)
            if x0 < 0 or y0 < 0 or x1 > W or y1 > H:
                good = False
                break
            cap = (x1 - x0) * (y1 - y0)
            bx_, by_, bv_ = np.empty(cap), np.empty(cap), np.empty(cap)
            cnt = _band_kernel(rx, ry, gray, fx, x0, x1, y0, y1, lines[i, k, 0], lines[i, k, 1], lines[i, k, 2],
                               corners_u[i, k, 0], corners_u[i, k, 1], corners_u[i, kn, 0] - corners_u[i, k, 0],
                               corners_u[i, kn, 1] - corners_u[i, k, 1], inner[i, k], mod_across, in_black, in_white,
                               out_modules * mod_across, end_modules / m, bx_, by_, bv_)
            if cnt < min_per_edge:
                good = False
                break
            take = min(cnt, max_per_edge)
            step = (cnt - 1) / (max_per_edge - 1)
            for j in range(take):
                # a regular subset of big bands, as np.linspace(0, cnt - 1, max_per_edge).astype(int)
                src = j if cnt <= max_per_edge else (cnt - 1 if j == take - 1 else int(j * step))
                out_x[n_out] = bx_[src]
                out_y[n_out] = by_[src]
                out_v[n_out] = bv_[src]
                out_e[n_out] = 4 * i + k
                n_out += 1
        if not good:
            ok[i] = False
            n_out = first
    return n_out


_band_kernel = njit(_band_kernel)
band_kernel = njit(_frame_band)


def _levels_kernel(v, starts, counts, lo_q, hi_q):
    """Per edge, the lo_q and hi_q quantiles of its pixels' intensities (nearest rank in sorted order).

    Grey levels from 8- or 16-bit images are integers: a counting pass finds the ranks without sorting."""
    n = starts.shape[0]
    lo = np.empty(n)
    hi = np.empty(n)
    for k in range(n):
        seg = v[starts[k]:starts[k] + counts[k]]
        vmin, vmax, integral = seg.min(), seg.max(), True
        for val in seg:
            if val != math.floor(val):
                integral = False
                break
        i_lo, i_hi = int(lo_q * counts[k]), int(hi_q * counts[k])
        if integral and vmax - vmin < 65536:
            hist = np.zeros(int(vmax - vmin) + 1, np.int64)
            for val in seg:
                hist[int(val - vmin)] += 1
            seen, got_lo = 0, False
            for b in range(hist.shape[0]):
                seen += hist[b]
                if not got_lo and seen > i_lo:
                    lo[k] = vmin + b
                    got_lo = True
                if seen > i_hi:
                    hi[k] = vmin + b
                    break
        else:
            srt = np.sort(seg)
            lo[k] = srt[i_lo]
            hi[k] = srt[i_hi]
    return lo, hi


levels_kernel = njit(_levels_kernel)
