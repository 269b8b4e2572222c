"""A marker's homography and the tone bias of its four sides from its fitted edge lines, compiled (numba), and
the covariance of the corners that follow from it (see ``corners.py`` for why this removes a tone curve's
bias; ``tests/test_kernels.py`` checks the solve against scipy's least squares).

Each fitted line (normal towards white, the centroid of its pixels, the standard deviations of its distance
there and of its angle) must be the image under H of its marker line (``edge_groups.marker_line``), moved
towards black by its side's bias: a Gauss-Newton over H's 8 parameters and 4 biases, residuals normalised
by each line's own precision; a side without an inner line has its bias tied to the other sides' mean.
"""

from __future__ import annotations

import math

import numpy as np

from mapper import small_linalg
from mapper.detection import edge_groups
from mapper.detection.edge_groups import marker_line
from mapper.jit import njit
from mapper.small_linalg import gram, inv, inv3, matmul, solve, tmatvec

DEPS = (edge_groups, small_linalg)


@njit(deps=DEPS)
def _H_of(q):
    H = np.empty((3, 3))
    H[0, 0], H[0, 1], H[0, 2] = q[0], q[1], q[2]
    H[1, 0], H[1, 1], H[1, 2] = q[3], q[4], q[5]
    H[2, 0], H[2, 1], H[2, 2] = q[6], q[7], 1.0
    return H


@njit(deps=DEPS)
def _borrows_own(has_inner, borrow_sd):
    """Whether the sides without an inner edge have a bias parameter of their own, tied to the others' mean:
    a borrowing spread is given and some side has an inner edge to take the mean of."""
    return borrow_sd > 0.0 and has_inner.sum() > 0


@njit(deps=DEPS)
def line_residuals(q, nrm, cen, sd_d, sd_t, use, gside, gk, m, has_inner, borrow_sd, out):
    """Normalised residuals of fitted lines against the marker lines imaged by H = H(q[:8]) and moved by the
    tone bias q[8 + side] towards the dark side: per used group, its centroid's distance and its angle.
    A side without an inner edge borrows the mean bias of the sides with one: as its own bias, tied to that
    mean with standard deviation borrow_sd px (one more residual; 0: the mean itself, known exactly).
    Returns the count written."""
    Hi = inv3(_H_of(q))
    dmean = 0.0
    cnt = 0.0
    for t in range(4):
        if has_inner[t] > 0:
            dmean += q[8 + t]
            cnt += 1.0
    dmean = dmean / cnt if cnt > 0 else 0.0
    own = _borrows_own(has_inner, borrow_sd)
    n = 0
    for g in range(nrm.shape[0]):
        if not use[g]:
            continue
        s, k = gside[g], gk[g]
        L0, L1, L2 = marker_line(s, k, m)
        l0 = Hi[0, 0] * L0 + Hi[1, 0] * L1 + Hi[2, 0] * L2
        l1 = Hi[0, 1] * L0 + Hi[1, 1] * L1 + Hi[2, 1] * L2
        l2 = Hi[0, 2] * L0 + Hi[1, 2] * L1 + Hi[2, 2] * L2
        nn = math.sqrt(l0 * l0 + l1 * l1)
        d = q[8 + s] if (has_inner[s] > 0 or own) else dmean
        out[n] = ((l0 * cen[g, 0] + l1 * cen[g, 1] + l2) / nn + d) / sd_d[g]
        out[n + 1] = (nrm[g, 0] * l1 - nrm[g, 1] * l0) / nn / sd_t[g]
        n += 2
    if own:
        for t in range(4):
            if has_inner[t] == 0:
                out[n] = (q[8 + t] - dmean) / borrow_sd
                n += 1
    return n


@njit(deps=DEPS)
def homography_solve(nrm, cen, sd_d, sd_t, good, gside, gk, m, H0, iterations, reject, borrow_sd):
    """Gauss-Newton for H (8 parameters, marker modules -> undistorted px) and the tone bias of each side (4)
    from the fitted lines whose fits were ``good``, a side without an inner edge borrowing the others' mean
    bias to within ``borrow_sd`` px (``line_residuals``); inner lines whose normalised residual exceeds
    ``reject`` are dropped one at a time (worst first) and the solve repeated. Returns (H, bias (4,), used
    (G,), chi2 per residual, JtJ (12,12)). A line whose fit failed must not count as its side's inner edge:
    it would leave that side's bias free with nothing to measure it (a held-out camera's far marker came
    out 2.9 px off that way, its chi2 small)."""
    G = nrm.shape[0]
    use = good.copy()
    q = np.zeros(12)
    q[0], q[1], q[2] = H0[0, 0], H0[0, 1], H0[0, 2]
    q[3], q[4], q[5] = H0[1, 0], H0[1, 1], H0[1, 2]
    q[6], q[7] = H0[2, 0], H0[2, 1]
    r = np.zeros(2 * G + 4)
    rn = np.zeros(2 * G + 4)
    J = np.zeros((2 * G + 4, 12))
    A = np.zeros((12, 12))
    nres = 0
    for _round in range(G):
        has_inner = np.zeros(4)
        for g in range(G):
            if use[g] and gk[g] > 0:
                has_inner[gside[g]] = 1.0
        free = _borrows_own(has_inner, borrow_sd)      # the borrowing sides' biases have a residual
        nres = line_residuals(q, nrm, cen, sd_d, sd_t, use, gside, gk, m, has_inner, borrow_sd, r)
        for _ in range(iterations):
            for p in range(12):
                h = 1e-7 * max(1.0, abs(q[p])) if p < 6 else (1e-10 if p < 8 else 1e-7)
                q2 = q.copy()
                q2[p] += h
                line_residuals(q2, nrm, cen, sd_d, sd_t, use, gside, gk, m, has_inner, borrow_sd, rn)
                for i in range(nres):
                    J[i, p] = (rn[i] - r[i]) / h
            A = gram(J, nres)
            gv = tmatvec(J, r, nres)
            for p in range(12):
                A[p, p] += 1e-12 * (1.0 + A[p, p])
                if p >= 8 and has_inner[p - 8] == 0 and not free:
                    A[p, p] += 1.0                     # that side's bias is the others' mean: no parameter
            step = solve(A, -gv)
            q = q + step
            nres = line_residuals(q, nrm, cen, sd_d, sd_t, use, gside, gk, m, has_inner, borrow_sd, r)
            if np.max(np.abs(step[:6])) < 1e-6 and np.max(np.abs(step[8:])) < 1e-6:
                break
        worst, wv, n = -1, reject, 0
        for g in range(G):
            if not use[g]:
                continue
            e = max(abs(r[n]), abs(r[n + 1]))
            if gk[g] > 0 and e > wv:        # outer edges stay: the corners are theirs
                worst, wv = g, e
            n += 2
        if worst < 0:
            break
        use[worst] = False
    chi2 = 0.0
    for i in range(nres):
        chi2 += r[i] * r[i]
    return _H_of(q), q[8:12].copy(), use, chi2 / max(nres, 1), A


@njit(deps=DEPS)
def corners_of(H, m, out):
    for i in range(4):
        u = m * 1.0 if (i == 1 or i == 2) else 0.0
        v = m * 1.0 if (i == 2 or i == 3) else 0.0
        w = H[2, 0] * u + H[2, 1] * v + H[2, 2]
        out[i, 0] = (H[0, 0] * u + H[0, 1] * v + H[0, 2]) / w
        out[i, 1] = (H[1, 0] * u + H[1, 1] * v + H[1, 2]) / w


@njit(deps=DEPS)
def corner_covariance(H, JtJ, chi2, m):
    """(8,8) covariance of the four corners' coordinates (undistorted px; x0 y0 x1 y1 ... in corner order)
    from the homography's part of the solve's normal equations, scaled up by the residuals when they exceed
    their model (chi2 > 1). The corners of one marker are correlated (they come from one homography): on
    the webcam orbit the spread of a marker's size (the mean of its corners' outward errors) is 0.62 of
    what independent corners would give, the spread of its turn (the mean of their tangential errors) 1.42."""
    cov_q = inv(JtJ)[:8, :8] * max(chi2, 1.0)
    base = np.zeros((4, 2))
    corners_of(H, m, base)
    Jc = np.zeros((8, 8))
    q = np.array([H[0, 0], H[0, 1], H[0, 2], H[1, 0], H[1, 1], H[1, 2], H[2, 0], H[2, 1]])
    moved = np.zeros((4, 2))
    for p in range(8):
        h = 1e-7 * max(1.0, abs(q[p])) if p < 6 else 1e-10
        q2 = q.copy()
        q2[p] += h
        H2 = np.empty((3, 3))
        H2[0, 0], H2[0, 1], H2[0, 2] = q2[0], q2[1], q2[2]
        H2[1, 0], H2[1, 1], H2[1, 2] = q2[3], q2[4], q2[5]
        H2[2, 0], H2[2, 1], H2[2, 2] = q2[6], q2[7], 1.0
        corners_of(H2, m, moved)
        for i in range(4):
            Jc[2 * i, p] = (moved[i, 0] - base[i, 0]) / h
            Jc[2 * i + 1, p] = (moved[i, 1] - base[i, 1]) / h
    return matmul(matmul(Jc, cov_q), Jc.T.copy())
