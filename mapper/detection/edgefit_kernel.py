"""The edge fit compiled (numba): each edge group's pixels fitted as a blurred step by Levenberg-Marquardt,
the intensity levels it starts from, and the precision of each fitted line.

Edge model: parameters (theta, rho, a, b, log sigma, three more log sigmas), intensity a + b Phi((cos theta x
+ sin theta y - rho) / sigma_c) in undistorted pixel coordinates, the normal (cos theta, sin theta) pointing
to the white side, sigma_c the blur of the pixel's site c in a 2 x 2 colour mosaic
(``edge_groups.blur_class``): tied to the camera's site variances as sigma_c^2 = sigma^2 + n' V_c n
(``site_blur``; V_c = 0 for a camera not measured), or free, one log sigma per site, for measuring V_c.
Through a camera's unsharp mask of amount k and blur s (``sharpening``) the step is (1 + k) Phi(u / sigma_c)
- k Phi(u / sqrt(sigma_c^2 + s^2)): a Gaussian mask on a straight edge acts along its normal alone.
Why compiled: a frame holds a dozen markers of ten to twenty edges, fitted by a handful of iterations over a
few hundred pixels each; in numpy each step is dozens of small array operations whose overhead, not
arithmetic, sets the time. ``tests/oracles.py`` holds the numpy version these are tested against.
"""

from __future__ import annotations

import math

import numpy as np

from mapper import small_linalg
from mapper.detection import edge_groups
from mapper.detection.edge_groups import N_BLUR
from mapper.jit import njit
from mapper.small_linalg import inv

INV_SQRT_2PI = 1.0 / math.sqrt(2.0 * math.pi)
INV_SQRT2 = 1.0 / math.sqrt(2.0)
EXP_MID = math.exp(-0.5625)
NP = 4 + N_BLUR         # parameters of an edge: theta, rho, a, b, log sigma of each blur class
MIN_SITE_VAR = 0.05     # a tied site's blur variance is at least this share of its edge's sigma^2 (a webcam's
                        # green sites need 0.2: at 0.25 its worst station moved 0.19 -> 0.22 mm)
BLUR_RIDGE = 0.01       # x b^2: the ridge on each blur's normal equation (a pixel gives at most 0.06 b^2)


@njit(inline="always", fastmath=True)
def gauss(z):
    """exp(-z^2 / 2) without a libm call, so that the pixel loops calling it vectorise (libm's exp is a
    scalar call: the loop ran one pixel at a time): exp(-w) for w = z^2 / 32 in [0, 1.125] by its Taylor
    series about the middle, 0.5625, to degree 12, then squared four times (relative error under 2e-12).
    |z| is capped at 6, where the density is 1.5e-8 of its peak: the step is flat there."""
    d = min(z * z, 36.0) * (1.0 / 32.0) - 0.5625
    p = ((((((((((((d * (1.0 / 479001600.0) - 1.0 / 39916800.0) * d + 1.0 / 3628800.0) * d - 1.0 / 362880.0) * d
                  + 1.0 / 40320.0) * d - 1.0 / 5040.0) * d + 1.0 / 720.0) * d - 1.0 / 120.0) * d + 1.0 / 24.0) * d
             - 1.0 / 6.0) * d + 0.5) * d - 1.0) * d + 1.0)
    e = EXP_MID * p
    e = e * e
    e = e * e
    e = e * e
    return e * e


@njit(inline="always", fastmath=True)
def phi_Phi(z):
    """(the standard normal density at z, its distribution function), sharing one exponential:
    Abramowitz and Stegun 7.1.26 for erf (error under 1.5e-7, a millionth of the contrast: far below the
    noise), instead of libm's erf and a second exp (a third of the edge fit's time)."""
    e = gauss(z)
    x = abs(z) * INV_SQRT2
    t = 1.0 / (1.0 + 0.3275911 * x)
    y = 1.0 - (((((1.061405429 * t - 1.453152027) * t) + 1.421413741) * t - 0.284496736) * t + 0.254829592) * t * e
    return INV_SQRT_2PI * e, 0.5 * (1.0 + (y if z >= 0 else -y))


@njit(fastmath=True, error_model="numpy", deps=(edge_groups,))
def normal_equations(x, y, v, sw, st, ct, q, A, g, blur_var, usm):
    """Cost of edge parameters q (theta, rho, a, b, log sigma, then three more log sigmas) over one group's
    pixels, those of blur class c at st[c]..st[c]+ct[c], and the Gauss-Newton normal equations (A, g)
    there. Model: a + b Phi((cos theta x + sin theta y - rho) / sigma_c), or with ``usm`` = (k, s^2) not zero
    that step through an unsharp mask (module docstring; a second Phi a pixel). With ``blur_var`` (N_BLUR,3) the
    classes' blurs are tied: sigma_c^2 = sigma^2 + n' V_c n, V_c = [[Vxx, Vxy], [Vxy, Vyy]] from blur_var[c]
    and n the edge's normal, and q[5:] stay put; with an empty blur_var each class has its own sigma_c =
    exp(q[4 + c]). Each pixel's residual and Jacobian row are scaled by sw[i], the square root of its weight
    (a tone curve undone stretches the noise of some levels: ``tone_curve``). Written with scalar
    accumulators, one loop per class from index 0 over a slice (numba's negative-index wrap-around drops
    out), no libm call (``gauss``) and numpy's error model (no zero-division check, which is an early exit),
    so that LLVM vectorises the loops, four pixels at a time: the refinement kernel went from 5.35 to 4.3 ms
    a call on the webcam orbit's frames."""
    c, s = math.cos(q[0]), math.sin(q[0])
    rho, a0, b0 = q[1], q[2], q[3]
    tied = blur_var.shape[0] == N_BLUR
    usm_k, usm_v = usm[0], usm[1]
    sharpened = usm_k != 0.0
    k1 = 1.0 + usm_k
    sig2 = math.exp(2.0 * min(max(q[4], -6.0), 3.0))
    a00 = a01 = a02 = a03 = a11 = a12 = a13 = a22 = a23 = a33 = 0.0
    g0 = g1 = g2 = g3 = 0.0
    tot = 0.0
    A[:, :] = 0.0
    g[:] = 0.0
    for k in range(N_BLUR):
        if tied:
            var = sig2 + c * c * blur_var[k, 0] + 2.0 * c * s * blur_var[k, 1] + s * s * blur_var[k, 2]
            w4 = sig2 / var                         # d sigma_c / d log sigma = sigma^2 / sigma_c
            if var < MIN_SITE_VAR * sig2:
                # a sharp (or sharpened) edge cannot lose more than this to a site's offset: near zero the
                # step turns hard and the fit jumps between pixels
                var, w4 = MIN_SITE_VAR * sig2, 1.0
            sig, col = math.sqrt(var), 4
        else:
            sig, w4, col = math.exp(min(max(q[4 + k], -6.0), 3.0)), 1.0, 4 + k
        isig = 1.0 / sig
        isig2 = 1.0 / math.sqrt(sig * sig + usm_v) if sharpened else isig   # the mask's blur on top of sigma_c
        ratio = sig * sig * isig2 * isig2                   # d log sigma2 / d log sigma_c
        a04 = a14 = a24 = a34 = a44 = g4 = 0.0
        lo, hi = st[k], st[k] + ct[k]
        xk, yk, vk, wk = x[lo:hi], y[lo:hi], v[lo:hi], sw[lo:hi]
        for i in range(ct[k]):
            u = c * xk[i] + s * yk[i] - rho
            z = u * isig
            phi, Phi = phi_Phi(z)
            prof, slope, spread = Phi, phi * isig, phi * z      # the step, d/du, -sigma_c d/d sigma_c
            if sharpened:
                z2 = u * isig2
                phi2, Phi2 = phi_Phi(z2)
                prof = k1 * Phi - usm_k * Phi2
                slope = k1 * slope - usm_k * phi2 * isig2
                spread = k1 * spread - usm_k * phi2 * z2 * ratio
            w = wk[i]
            r = (a0 + b0 * prof - vk[i]) * w
            tot += r * r
            gg = b0 * slope * w
            j0 = gg * (-s * xk[i] + c * yk[i])
            j1 = -gg
            j2 = w
            j3 = prof * w
            j4 = -b0 * spread * w4 * w
            g0 += j0 * r
            g1 += j1 * r
            g2 += j2 * r
            g3 += j3 * r
            g4 += j4 * r
            a00 += j0 * j0
            a01 += j0 * j1
            a02 += j0 * j2
            a03 += j0 * j3
            a04 += j0 * j4
            a11 += j1 * j1
            a12 += j1 * j2
            a13 += j1 * j3
            a14 += j1 * j4
            a22 += j2 * j2
            a23 += j2 * j3
            a24 += j2 * j4
            a33 += j3 * j3
            a34 += j3 * j4
            a44 += j4 * j4
        A[0, col] += a04
        A[1, col] += a14
        A[2, col] += a24
        A[3, col] += a34
        A[col, col] += a44
        g[col] += g4
    # a class with few pixels on the slope barely constrains its blur (and a tied fit's q[5:] not at all): a
    # ridge worth a sixth of one pixel's information keeps the step finite (it damps; the cost, and so the
    # solution, are unchanged)
    for k in range(N_BLUR):
        A[4 + k, 4 + k] += BLUR_RIDGE * b0 * b0
    A[0, 0], A[0, 1], A[0, 2], A[0, 3] = a00, a01, a02, a03
    A[1, 1], A[1, 2], A[1, 3] = a11, a12, a13
    A[2, 2], A[2, 3] = a22, a23
    A[3, 3] = a33
    for i in range(NP):
        for j in range(i):
            A[i, j] = A[j, i]
    g[0], g[1], g[2], g[3] = g0, g1, g2, g3
    return tot


@njit(inline="always", deps=(edge_groups,))
def _damped_step(A, g, lam, L, step):
    """step = -(A + lam diag(A)) ^-1 g for the NP x NP normal equations, by Cholesky (a LAPACK call per
    iteration cost as much as the pixels). Returns False when the damped matrix is not positive definite."""
    for i in range(NP):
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
    for i in range(NP):                     # L y = -g
        s = -g[i]
        for k in range(i):
            s -= L[i, k] * step[k]
        step[i] = s / L[i, i]
    for i in range(NP - 1, -1, -1):         # L^T x = y
        s = step[i]
        for k in range(i + 1, NP):
            s -= L[k, i] * step[k]
        step[i] = s / L[i, i]
    return True


@njit(deps=(edge_groups,))
def settled(step):
    """Settled in every parameter (a blur still moving would still move the edge: tone curves make the
    profile asymmetric), each step far below what could move the edge by a thousandth of a pixel; the
    corners' noise is tens of times that."""
    if not (abs(step[1]) < 1e-3 and abs(step[0]) < 1e-5 and abs(step[2]) < 0.05 and abs(step[3]) < 0.05):
        return False
    for k in range(N_BLUR):
        if not abs(step[4 + k]) < 1e-3:
            return False
    return True


@njit(deps=(edge_groups,))
def fit_edges(x, y, v, sw, starts, counts, P, iterations, A_out, blur_var, usm):
    """Per edge group k: Levenberg-Marquardt from P[k] (NP parameters, updated in place), its pixels of
    blur class c at starts[k, c]..+counts[k, c], weighted by sw^2 (``normal_equations``). Each trial point
    is visited once, for its cost and its normal equations together (kept when the step is taken). Returns
    the costs; the normal matrices at the solutions go to A_out (n,NP,NP)."""
    n = P.shape[0]
    cost_out = np.zeros(n)
    A, g = np.zeros((NP, NP)), np.zeros(NP)
    An, gn = np.zeros((NP, NP)), np.zeros(NP)
    L = np.zeros((NP, NP))
    step = np.zeros(NP)
    p = np.zeros(NP)
    q = np.zeros(NP)
    for k in range(n):
        st, ct = starts[k], counts[k]
        p[:] = P[k]
        lam = 1e-3
        C = normal_equations(x, y, v, sw, st, ct, p, A, g, blur_var, usm)
        for _ in range(iterations):
            if not _damped_step(A, g, lam, L, step):
                lam *= 10.0
                continue
            if settled(step):       # settled where it stands: the trial point, a step this small, is not
                break               # worth its pass over the pixels (5 % of the refinement)
            for a in range(NP):
                q[a] = p[a] + step[a]
            Cn = normal_equations(x, y, v, sw, st, ct, q, An, gn, blur_var, usm)
            if Cn < C:
                p[:] = q
                C = Cn
                A[:, :] = An
                g[:] = gn
                lam = max(lam * 0.3, 1e-12)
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


@njit(deps=(small_linalg, edge_groups))
def line_statistics(x, y, starts, counts, P, C, AA):
    """Per fitted group: the standard deviations of its line's distance at the centroid of its pixels and of
    its angle (from the fit's normal equations AA (G,NP,NP), scaled by the residual variance), that
    centroid, and the standard deviations of its two levels a and b (G,2)."""
    G = P.shape[0]
    sd_d = np.zeros(G)
    sd_t = np.zeros(G)
    sd_lv = np.zeros((G, 2))
    cen = np.zeros((G, 2))
    for k in range(G):
        s0, n = starts[k], counts[k]
        A = AA[k].copy()
        for a in range(NP):
            A[a, a] = A[a, a] * (1.0 + 1e-9) + 1e-6     # a degenerate fit (no slope left) stays invertible
        Ai = inv(A)
        s2 = C[k] / max(n - NP, 1)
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
        sd_lv[k, 0] = math.sqrt(max(Ai[2, 2] * s2, 0.0))
        sd_lv[k, 1] = math.sqrt(max(Ai[3, 3] * s2, 0.0))
    return sd_d, sd_t, cen, sd_lv
