"""The pose Levenberg-Marquardt of ``pnp.refine_pose`` as one compiled loop (numba), for speed, and its
weighted least-squares finish with each marker's corners correlated (``pnp.refine_pose_gls``).

Huber-weighted (``mapper.solve.robust``) reprojection residuals of map points through the pinhole + OpenCV
distortion model (compiled once, in ``mapper.camera.undistort_kernel.project_one``), rotation updated on the
left, R <- exp(dr) R. Why compiled: a frame has a few dozen corners, so each numpy step is a few
microseconds of arithmetic under tens of microseconds of call overhead, about 1 ms a frame in all; the loop
takes a few hundredths of that. ``tests/oracles.py`` holds the numpy version it is tested against.
"""

from __future__ import annotations

import math

import numpy as np

from mapper.camera import undistort_kernel
from mapper.camera.undistort_kernel import project_one
from mapper import small_linalg
from mapper.jit import njit
from mapper.small_linalg import matmul, solve
from mapper.solve import robust
from mapper.solve.robust import huber_weight


def _residuals(R, t, obj, img, K, d, r, J):
    """Residuals r (n,2) and Jacobian J (n,2,6) over (left rotation increment, translation)."""
    uv = np.empty(2)
    Jp = np.empty((2, 3))
    q = np.empty(3)
    p = np.empty(3)
    for i in range(obj.shape[0]):
        for a in range(3):
            q[a] = R[a, 0] * obj[i, 0] + R[a, 1] * obj[i, 1] + R[a, 2] * obj[i, 2]
            p[a] = q[a] + t[a]
        project_one(p, K, d, uv, Jp)
        r[i, 0] = uv[0] - img[i, 0]
        r[i, 1] = uv[1] - img[i, 1]
        for row in range(2):
            # d p / d dr = -[q]x, so the rotation columns are Jp @ -[q]x
            J[i, row, 0] = Jp[row, 2] * q[1] - Jp[row, 1] * q[2]
            J[i, row, 1] = Jp[row, 0] * q[2] - Jp[row, 2] * q[0]
            J[i, row, 2] = Jp[row, 1] * q[0] - Jp[row, 0] * q[1]
            J[i, row, 3] = Jp[row, 0]
            J[i, row, 4] = Jp[row, 1]
            J[i, row, 5] = Jp[row, 2]


def _rodrigues(w):
    th = math.sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2])
    Kx = np.zeros((3, 3))
    if th < 1e-12:
        Kx[0, 1], Kx[0, 2], Kx[1, 2] = -w[2], w[1], -w[0]
        Kx[1, 0], Kx[2, 0], Kx[2, 1] = w[2], -w[1], w[0]
        return np.eye(3) + Kx
    k0, k1, k2 = w[0] / th, w[1] / th, w[2] / th
    Kx[0, 1], Kx[0, 2], Kx[1, 2] = -k2, k1, -k0
    Kx[1, 0], Kx[2, 0], Kx[2, 1] = k2, -k1, k0
    return np.eye(3) + math.sin(th) * Kx + (1.0 - math.cos(th)) * matmul(Kx, Kx)


def _trial(A, g, lam, R, t):
    """The Levenberg-damped Gauss-Newton step from (R, t) on normal equations (A, g): (R', t', step)."""
    D = A.copy()
    for a in range(6):
        D[a, a] += lam * A[a, a] + 1e-12
    step = -solve(D, g)
    return matmul(_rodrigues(step[:3]), R), t + step[3:], step


def _next_lambda(lam, accepted, step, tol):
    """The damping after a trial step, and whether to stop: the step was accepted and is under ``tol``, or
    the damping has grown past any use."""
    if accepted:
        return max(lam * 0.3, 1e-9), np.max(np.abs(step)) < tol
    return lam * 10.0, lam * 10.0 > 1e6


def _pose_lm(obj, img, wts, K, d, R0, t0, delta_px, iterations, tol):
    """Returns (R, t, J^T W J (6,6) at the solution with the points' weights ``wts`` (n,), residuals (n,2));
    see pnp.refine_pose. The Huber weight acts on each residual scaled by the square root of its weight."""
    n = obj.shape[0]
    R, t = R0.copy(), t0.copy()
    r, J = np.empty((n, 2)), np.empty((n, 2, 6))
    rn, Jn = np.empty((n, 2)), np.empty((n, 2, 6))
    w = np.empty(n)
    _residuals(R, t, obj, img, K, d, r, J)
    lam = 1e-3
    for _ in range(iterations):
        A = np.zeros((6, 6))
        g = np.zeros(6)
        cost = 0.0
        for i in range(n):
            nr = math.sqrt(wts[i] * (r[i, 0] * r[i, 0] + r[i, 1] * r[i, 1]))
            w[i] = wts[i] * huber_weight(nr, delta_px)
            cost += w[i] * (r[i, 0] * r[i, 0] + r[i, 1] * r[i, 1])
            for row in range(2):
                for a in range(6):
                    wa = w[i] * J[i, row, a]
                    g[a] += wa * r[i, row]
                    for b in range(6):
                        A[a, b] += wa * J[i, row, b]
        Rn, tn, step = _trial(A, g, lam, R, t)
        _residuals(Rn, tn, obj, img, K, d, rn, Jn)
        cn = 0.0
        for i in range(n):
            cn += w[i] * (rn[i, 0] * rn[i, 0] + rn[i, 1] * rn[i, 1])
        if cn < cost:
            R, t = Rn, tn
            r[:, :] = rn
            J[:, :, :] = Jn
        lam, stop = _next_lambda(lam, cn < cost, step, tol)
        if stop:
            break
    A = np.zeros((6, 6))
    for i in range(n):
        for row in range(2):
            for a in range(6):
                for b in range(6):
                    A[a, b] += wts[i] * J[i, row, a] * J[i, row, b]
    return R, t, A, r


def _pose_gls(obj, img, Wb, K, d, R0, t0, iterations, tol):
    """Gauss-Newton with Levenberg damping on every marker's four corners at once, weighted by Wb (M,8,8),
    each marker's inverse corner covariance (obj, img: 4 M points, four a marker in corner order; rows of a
    block x0 y0 x1 y1 ...). No robust weight: it refines a pose whose outliers are already out. Returns (R,
    t, J^T W J (6,6) at the solution, residuals (4M,2), r^T W r)."""
    n = obj.shape[0]
    M = n // 4
    R, t = R0.copy(), t0.copy()
    r, J = np.empty((n, 2)), np.empty((n, 2, 6))
    rn, Jn = np.empty((n, 2)), np.empty((n, 2, 6))
    _residuals(R, t, obj, img, K, d, r, J)
    cost = _block_cost(r, Wb, M)
    lam = 1e-6
    for _ in range(iterations):
        A, g = _block_normal(r, J, Wb, M)
        Rn, tn, step = _trial(A, g, lam, R, t)
        _residuals(Rn, tn, obj, img, K, d, rn, Jn)
        cn = _block_cost(rn, Wb, M)
        better = cn <= cost
        if better:
            R, t, cost = Rn, tn, cn
            r[:, :] = rn
            J[:, :, :] = Jn
        lam, stop = _next_lambda(lam, better, step, tol)
        if stop:
            break
    A, g = _block_normal(r, J, Wb, M)
    return R, t, A, r, cost


def _block_cost(r, Wb, M):
    """r^T W r over the markers' blocks."""
    c = 0.0
    for m in range(M):
        for a in range(8):
            ra = r[4 * m + a // 2, a % 2]
            for b in range(8):
                c += ra * Wb[m, a, b] * r[4 * m + b // 2, b % 2]
    return c


def _block_normal(r, J, Wb, M):
    """(J^T W J (6,6), J^T W r (6,)) over the markers' blocks."""
    A = np.zeros((6, 6))
    g = np.zeros(6)
    WJ = np.empty((8, 6))
    for m in range(M):
        for a in range(8):
            for k in range(6):
                acc = 0.0
                for b in range(8):
                    acc += Wb[m, a, b] * J[4 * m + b // 2, b % 2, k]
                WJ[a, k] = acc
        for a in range(8):
            ia, ra = 4 * m + a // 2, a % 2
            for k in range(6):
                g[k] += WJ[a, k] * r[ia, ra]
                for q in range(6):
                    A[k, q] += J[ia, ra, k] * WJ[a, q]
    return A, g


DEPS = (undistort_kernel, robust, small_linalg)
_residuals = njit(_residuals, deps=DEPS)
_rodrigues = njit(_rodrigues, deps=(small_linalg,))
_trial = njit(_trial, deps=(small_linalg,))
_next_lambda = njit(_next_lambda)
pose_kernel = njit(_pose_lm, deps=DEPS)
_block_cost = njit(_block_cost)
_block_normal = njit(_block_normal)
gls_kernel = njit(_pose_gls, deps=DEPS)
