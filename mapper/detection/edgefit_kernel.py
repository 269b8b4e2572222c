"""The edge fit compiled (numba): each edge group's pixels fitted as a blurred step by Levenberg-Marquardt,
the intensity levels it starts from, and the precision of each fitted line.

Edge model: parameters (theta, rho, a, b, log sigma), intensity a + b Phi((cos theta x + sin theta y - rho)
/ sigma) in undistorted pixel coordinates, the normal (cos theta, sin theta) pointing to the white side.
Why compiled: a frame holds a dozen markers of ten to twenty edges, fitted by a handful of iterations over a
few hundred pixels each; in numpy each step is dozens of small array operations whose overhead, not
arithmetic, sets the time. ``tests/oracles.py`` holds the numpy version these are tested against.
"""

from __future__ import annotations

import math

import numpy as np

from mapper import small_linalg
from mapper.jit import njit
from mapper.small_linalg import inv

INV_SQRT_2PI = 1.0 / math.sqrt(2.0 * math.pi)
INV_SQRT2 = 1.0 / math.sqrt(2.0)


@njit(inline="always", fastmath=True)
def phi_Phi(z):
    """(the standard normal density at z, its distribution function), sharing one exponential:
    Abramowitz and Stegun 7.1.26 for erf (error under 1.5e-7, a millionth of the contrast: far below the
    noise), instead of libm's erf and a second exp (a third of the edge fit's time)."""
    e = math.exp(-0.5 * z * z)
    x = abs(z) * INV_SQRT2
    t = 1.0 / (1.0 + 0.3275911 * x)
    y = 1.0 - (((((1.061405429 * t - 1.453152027) * t) + 1.421413741) * t - 0.284496736) * t + 0.254829592) * t * e
    return INV_SQRT_2PI * e, 0.5 * (1.0 + (y if z >= 0 else -y))


@njit(fastmath=True)
def normal_equations(x, y, v, s0, n, q, A, g):
    """Cost of edge parameters q (theta, rho, a, b, log sigma) over pixels s0..s0+n, and the Gauss-Newton
    normal equations (A, g) there. Model: a + b Phi((cos theta x + sin theta y - rho) / sigma). Written with
    scalar accumulators so the loop vectorises (the refiner spends most of its time here)."""
    c, s = math.cos(q[0]), math.sin(q[0])
    sig = math.exp(min(max(q[4], -6.0), 3.0))
    isig = 1.0 / sig
    rho, a0, b0 = q[1], q[2], q[3]
    a00 = a01 = a02 = a03 = a04 = a11 = a12 = a13 = a14 = a22 = a23 = a24 = a33 = a34 = a44 = 0.0
    g0 = g1 = g2 = g3 = g4 = 0.0
    tot = 0.0
    for i in range(s0, s0 + n):
        z = (c * x[i] + s * y[i] - rho) * isig
        phi, Phi = phi_Phi(z)
        r = a0 + b0 * Phi - v[i]
        tot += r * r
        gg = b0 * phi * isig
        j0 = gg * (-s * x[i] + c * y[i])
        j1 = -gg
        j3 = Phi
        j4 = -b0 * phi * z
        g0 += j0 * r
        g1 += j1 * r
        g2 += r
        g3 += j3 * r
        g4 += j4 * r
        a00 += j0 * j0
        a01 += j0 * j1
        a02 += j0
        a03 += j0 * j3
        a04 += j0 * j4
        a11 += j1 * j1
        a12 += j1
        a13 += j1 * j3
        a14 += j1 * j4
        a22 += 1.0
        a23 += j3
        a24 += j4
        a33 += j3 * j3
        a34 += j3 * j4
        a44 += j4 * j4
    A[0, 0], A[0, 1], A[0, 2], A[0, 3], A[0, 4] = a00, a01, a02, a03, a04
    A[1, 1], A[1, 2], A[1, 3], A[1, 4] = a11, a12, a13, a14
    A[2, 2], A[2, 3], A[2, 4] = a22, a23, a24
    A[3, 3], A[3, 4] = a33, a34
    A[4, 4] = a44
    for i in range(5):
        for j in range(i):
            A[i, j] = A[j, i]
    g[0], g[1], g[2], g[3], g[4] = g0, g1, g2, g3, g4
    return tot


@njit(inline="always")
def _damped_step(A, g, lam, L, step):
    """step = -(A + lam diag(A)) ^-1 g for the 5x5 normal equations, by Cholesky (a LAPACK call per
    iteration cost as much as the pixels). Returns False when the damped matrix is not positive definite."""
    for i in range(5):
        for j in range(i + 1):
            s = A[i, j] + (lam * (A[i, i] + 1e-9) if i == j else 0.0)
            for k in range(j):
                s -= L[i, k] * L[j, k]
            if i == j:
                if s <= 0.0:
                    return False
                L[i, i] = math.sqrt(s)
            else:
                L[i, j] = s / L[j, j]
    for i in range(5):                      # L y = -g
        s = -g[i]
        for k in range(i):
            s -= L[i, k] * step[k]
        step[i] = s / L[i, i]
    for i in range(4, -1, -1):              # L^T x = y
        s = step[i]
        for k in range(i + 1, 5):
            s -= L[k, i] * step[k]
        step[i] = s / L[i, i]
    return True


@njit
def fit_edges(x, y, v, starts, counts, P, iterations, A_out):
    """Per edge group: Levenberg-Marquardt from P[k] (updated in place). Each trial point is visited once,
    for its cost and its normal equations together (kept when the step is taken). Returns the costs; the
    normal matrices at the solutions go to A_out (n,5,5)."""
    n = P.shape[0]
    cost_out = np.zeros(n)
    A, g = np.zeros((5, 5)), np.zeros(5)
    An, gn = np.zeros((5, 5)), np.zeros(5)
    L = np.zeros((5, 5))
    step = np.zeros(5)
    p = np.zeros(5)
    q = np.zeros(5)
    for k in range(n):
        s0, m = starts[k], counts[k]
        p[:] = P[k]
        lam = 1e-3
        C = normal_equations(x, y, v, s0, m, p, A, g)
        for _ in range(iterations):
            if not _damped_step(A, g, lam, L, step):
                lam *= 10.0
                continue
            for a in range(5):
                q[a] = p[a] + step[a]
            Cn = normal_equations(x, y, v, s0, m, q, An, gn)
            if Cn < C:
                p[:] = q
                C = Cn
                A[:, :] = An
                g[:] = gn
                lam = max(lam * 0.3, 1e-12)
                # settled in every parameter (a blur still moving would still move the edge: tone curves make
                # the profile asymmetric), each step far below what could move the edge by a thousandth of a
                # pixel; the corners' noise is tens of times that
                if (abs(step[1]) < 1e-3 and abs(step[0]) < 1e-5 and abs(step[4]) < 1e-3 and abs(step[2]) < 0.05
                        and abs(step[3]) < 0.05):
                    break
            else:
                lam *= 10.0
        P[k] = p
        cost_out[k] = C
        A_out[k] = A
    return cost_out


@njit
def levels(v, starts, counts, lo_q, hi_q):
    """Per group, the lo_q and hi_q quantiles of its pixels' intensities (nearest rank in sorted order).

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


@njit(deps=(small_linalg,))
def line_statistics(x, y, starts, counts, P, C, AA):
    """Per fitted group: the standard deviations of its line's distance at the centroid of its pixels and of
    its angle (from the fit's normal equations AA (G,5,5), scaled by the residual variance), and that
    centroid."""
    G = P.shape[0]
    sd_d = np.zeros(G)
    sd_t = np.zeros(G)
    cen = np.zeros((G, 2))
    for k in range(G):
        s0, n = starts[k], counts[k]
        A = AA[k].copy()
        for a in range(5):
            A[a, a] = A[a, a] * (1.0 + 1e-9) + 1e-6     # a degenerate fit (no slope left) stays invertible
        Ai = inv(A)
        s2 = C[k] / max(n - 5, 1)
        c, s = math.cos(P[k, 0]), math.sin(P[k, 0])
        mx = 0.0
        my = 0.0
        for i in range(s0, s0 + n):
            mx += x[i]
            my += y[i]
        mx /= n
        my /= n
        d = c * mx + s * my - P[k, 1]
        cen[k, 0] = mx - d * c
        cen[k, 1] = my - d * s
        dd = -s * cen[k, 0] + c * cen[k, 1]            # d(distance at the centroid) / d theta
        var_d = (Ai[1, 1] - 2.0 * dd * Ai[0, 1] + dd * dd * Ai[0, 0]) * s2
        sd_d[k] = math.sqrt(max(var_d, 0.0) + 0.005 ** 2)
        sd_t[k] = math.sqrt(max(Ai[0, 0] * s2, 0.0) + 1e-5 ** 2)
    return sd_d, sd_t, cen
