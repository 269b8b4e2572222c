"""The edge-fit Levenberg-Marquardt as a compiled loop (numba), for speed.

Same model and steps as ``corners._fit_edges_numpy`` (the reference implementation, tested to agree): per
edge, parameters (theta, rho, a, b, log sigma) and intensity a + b Phi((cos theta x + sin theta y - rho)/sigma).
Why compiled: the fit is a few thousand pixels per edge and a handful of iterations; in numpy each step is
dozens of small array operations whose overhead, not arithmetic, sets the time (about 6 ms a frame). The
loop does the same work in well under a millisecond. Used when numba is installed.
"""

from __future__ import annotations

import math

import numpy as np

try:
    import numba
except ImportError:          # the numpy implementation in corners.py is used instead
    numba = None

INV_SQRT_2PI = 1.0 / math.sqrt(2.0 * math.pi)
INV_SQRT2 = 1.0 / math.sqrt(2.0)


def _kernel(x, y, v, starts, counts, P, iterations):
    n = P.shape[0]
    cost_out = np.zeros(n)
    for k in range(n):
        s0, m = starts[k], counts[k]
        p = P[k].copy()
        lam = 1e-3

        def cost_of(q):
            c, s = math.cos(q[0]), math.sin(q[0])
            sig = math.exp(min(max(q[4], -6.0), 3.0))
            tot = 0.0
            for i in range(s0, s0 + m):
                z = (c * x[i] + s * y[i] - q[1]) / sig
                r = q[2] + q[3] * 0.5 * (1.0 + math.erf(z * INV_SQRT2)) - v[i]
                tot += r * r
            return tot

        C = cost_of(p)
        for _ in range(iterations):
            c, s = math.cos(p[0]), math.sin(p[0])
            sig = math.exp(min(max(p[4], -6.0), 3.0))
            A = np.zeros((5, 5))
            g = np.zeros(5)
            J = np.zeros(5)
            for i in range(s0, s0 + m):
                z = (c * x[i] + s * y[i] - p[1]) / sig
                Phi = 0.5 * (1.0 + math.erf(z * INV_SQRT2))
                phi = INV_SQRT_2PI * math.exp(-0.5 * z * z)
                r = p[2] + p[3] * Phi - v[i]
                gg = p[3] * phi / sig
                J[0] = gg * (-s * x[i] + c * y[i])
                J[1] = -gg
                J[2] = 1.0
                J[3] = Phi
                J[4] = -p[3] * phi * z
                for a in range(5):
                    g[a] += J[a] * r
                    for b in range(a, 5):
                        A[a, b] += J[a] * J[b]
            for a in range(5):
                for b in range(a):
                    A[a, b] = A[b, a]
            for a in range(5):
                A[a, a] += lam * (A[a, a] + 1e-9)
            step = -np.linalg.solve(A, g)
            q = p + step
            Cn = cost_of(q)
            if Cn < C:
                p = q
                C = Cn
                lam = max(lam * 0.3, 1e-12)
                if abs(step[1]) < 1e-5:
                    break
            else:
                lam *= 10.0
        P[k] = p
        cost_out[k] = C
    return P, cost_out


fit_kernel = numba.njit(cache=True, fastmath=False)(_kernel) if numba is not None else None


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


band_kernel = numba.njit(cache=True)(_band_kernel) if numba is not None else None


def _levels_kernel(v, starts, counts, lo_q, hi_q):
    """Per edge, the lo_q and hi_q quantiles of its pixels' intensities (sorted slice, nearest rank)."""
    n = starts.shape[0]
    lo = np.empty(n)
    hi = np.empty(n)
    for k in range(n):
        s = np.sort(v[starts[k]:starts[k] + counts[k]])
        lo[k] = s[int(lo_q * counts[k])]
        hi[k] = s[int(hi_q * counts[k])]
    return lo, hi


levels_kernel = numba.njit(cache=True)(_levels_kernel) if numba is not None else None
