"""The bundle adjustment's work in each iteration compiled (numba): every observation's residuals and
Jacobians accumulated straight into the blocks of the normal equations, the frames' elimination (the Schur
complement) over only the markers each frame sees, and the residuals alone.

Why compiled: in numpy an iteration built each chunk's Jacobians (O,4,2,6), their batched products and a
dense frame-global coupling (F,G,6) for the reduction: 4.4 ms an iteration on the 450-frame orbit (2000
observations), 45 iterations a map, 0.2 s of ``build_map``'s 0.45. Here an observation's eight residuals and
their Jacobians live in registers and go straight into the sums, and a frame's reduction is a 6 x 6 product
for each pair of the markers it sees. The numpy version (``bundle.corner_residuals``, whose Jacobians are
checked against finite differences, with the products in ``tests/oracles.py``) is the reference these are
tested against; ``bundle.corner_residuals`` also serves the map's covariance, computed once.

Conventions as in ``bundle``: a marker's pose is T_map_marker (R_m, t_m), a frame's T_cam_map (R_f, t_f),
both perturbed on the left (R <- Exp(w) R, t <- t + v); the global unknowns are the markers but the root
(six columns each, ``cols``; the root's point at the dummy column G) and then nI = 0 or 9 intrinsics (fx fy
cx cy k1 k2 p1 p2 k3).
"""

from __future__ import annotations

import numpy as np

from mapper import corner_information
from mapper.camera import undistort_kernel
from mapper.camera.undistort_kernel import distort_one, project_one
from mapper.corner_information import JOINT_INDEX
from mapper.jit import njit

DEPS = (undistort_kernel, corner_information)


@njit(inline="always", deps=DEPS)
def _corner(o, k, obs_f, obs_m, uv, X, R_m, t_m, R_f, t_f, K, d, q, v, pc, uvp, Jp):
    """Corner k of observation o: q = R_m X_k, v = R_f (q + t_m), pc = v + t_f, its pixel uvp and d uvp / d pc
    (Jp); returns its residual (projected - observed)."""
    f, m = obs_f[o], obs_m[o]
    for a in range(3):
        q[a] = R_m[m, a, 0] * X[k, 0] + R_m[m, a, 1] * X[k, 1] + R_m[m, a, 2] * X[k, 2]
    for a in range(3):
        v[a] = (R_f[f, a, 0] * (q[0] + t_m[m, 0]) + R_f[f, a, 1] * (q[1] + t_m[m, 1])
                + R_f[f, a, 2] * (q[2] + t_m[m, 2]))
        pc[a] = v[a] + t_f[f, a]
    project_one(pc, K, d, uvp, Jp)
    return uvp[0] - uv[o, k, 0], uvp[1] - uv[o, k, 1]


@njit(deps=DEPS)
def residuals(obs_f, obs_m, uv, X, R_m, t_m, R_f, t_f, K, d, out):
    """out (O,4,2) <- every corner's residual, px (``bundle.corner_residuals`` without Jacobians)."""
    q, v, pc, uvp, Jp = np.empty(3), np.empty(3), np.empty(3), np.empty(2), np.empty((2, 3))
    for o in range(obs_f.shape[0]):
        for k in range(4):
            out[o, k, 0], out[o, k, 1] = _corner(o, k, obs_f, obs_m, uv, X, R_m, t_m, R_f, t_f, K, d, q, v, pc,
                                                 uvp, Jp)


@njit(inline="always", deps=DEPS)
def _intrinsics_rows(pc, K, d, Ji):
    """Ji (2,9) <- d pixel / d (fx fy cx cy k1 k2 p1 p2 k3) at camera-frame point pc, as
    ``bundle._intrinsics_jacobian``."""
    x, y = pc[0] / pc[2], pc[1] / pc[2]
    xd, yd, _, _, _, _ = distort_one(x, y, d)
    r2 = x * x + y * y
    b = 1.0 + r2 * (d[5] + r2 * (d[6] + r2 * d[7]))
    fx, fy = K[0, 0], K[1, 1]
    Ji[:, :] = 0.0
    Ji[0, 0], Ji[1, 1], Ji[0, 2], Ji[1, 3] = xd, yd, 1.0, 1.0
    rn = r2
    for col in (4, 5, 8):
        Ji[0, col] = fx * x * rn / b
        Ji[1, col] = fy * y * rn / b
        rn *= r2
    Ji[0, 6] = fx * 2.0 * x * y
    Ji[1, 6] = fy * (r2 + 2.0 * y * y)
    Ji[0, 7] = fx * (r2 + 2.0 * x * x)
    Ji[1, 7] = fy * 2.0 * x * y


@njit(inline="always", deps=DEPS)
def _information(o, a, joint, sw, L):
    """Observation o's information L (8,8) <- D^1/2 joint[o] D^1/2, D its corners' weights a[o] (each for x and
    y; ``corner_information``'s packed shape), sw (8,) <- their square roots; returns the corners in use."""
    n_on = 0
    for k in range(4):
        w = a[o, k]
        sw[2 * k] = sw[2 * k + 1] = np.sqrt(w) if w > 0.0 else 0.0
        if w > 0.0:
            n_on += 1
    for i in range(8):
        for j in range(i, 8):
            L[i, j] = L[j, i] = sw[i] * sw[j] * joint[o, JOINT_INDEX[i, j]]
    return n_on


@njit(deps=DEPS)
def accumulate(obs_f, obs_m, uv, X, R_m, t_m, R_f, t_f, K, d, a, joint, cols, G, nI, U, bf, V, bg, Wo, Wi):
    """The normal equations' blocks of every observation, added in: a (O,4) each corner's weight (zero where
    not in use), joint (O,36) the shape of the four corners' joint information (``corner_information``: the
    observation's information is D^1/2 shape D^1/2, D its corners' weights); U (F,6,6), bf (F,6) each frame's;
    V (G,G), bg (G,) the global unknowns'; Wo (O,6,6) each observation's marker-frame coupling (set, not
    added); Wi (F,nI,6) the intrinsics-frame coupling. Returns the weighted cost, sum of r^T L r. An
    observation's eight residuals and Jacobian rows are made first, then its information times them (the
    corners' rows are coupled), then the sums."""
    q, v, pc, uvp, Jp = np.empty(3), np.empty(3), np.empty(3), np.empty(2), np.empty((2, 3))
    Jf, Jm, JpR, Ji = np.zeros((8, 6)), np.zeros((8, 6)), np.empty((2, 3)), np.zeros((8, 9))
    Ji2 = np.empty((2, 9))
    LJf, LJm, LJi = np.empty((8, 6)), np.empty((8, 6)), np.empty((8, 9))
    r, Lr, sw, L = np.zeros(8), np.empty(8), np.empty(8), np.empty((8, 8))
    cost = 0.0
    for o in range(obs_f.shape[0]):
        f = obs_f[o]
        Wo[o, :, :] = 0.0
        root = cols[o, 0] == G
        if _information(o, a, joint, sw, L) == 0:
            continue
        for k in range(4):
            if a[o, k] == 0.0:             # out of use: its rows stay zero, nothing to project
                for row in range(2 * k, 2 * k + 2):
                    r[row] = 0.0
                    for c in range(6):
                        Jf[row, c] = 0.0
                        Jm[row, c] = 0.0
                    for c in range(nI):
                        Ji[row, c] = 0.0
                continue
            r[2 * k], r[2 * k + 1] = _corner(o, k, obs_f, obs_m, uv, X, R_m, t_m, R_f, t_f, K, d, q, v, pc, uvp, Jp)
            for row in range(2):
                R = 2 * k + row
                # d pc / d w_f = -[v]x, d pc / d w_m = R_f (-[q]x), d pc / d t_m = R_f
                Jf[R, 0] = Jp[row, 2] * v[1] - Jp[row, 1] * v[2]
                Jf[R, 1] = Jp[row, 0] * v[2] - Jp[row, 2] * v[0]
                Jf[R, 2] = Jp[row, 1] * v[0] - Jp[row, 0] * v[1]
                for c in range(3):
                    Jf[R, 3 + c] = Jp[row, c]
                    JpR[row, c] = Jp[row, 0] * R_f[f, 0, c] + Jp[row, 1] * R_f[f, 1, c] + Jp[row, 2] * R_f[f, 2, c]
                Jm[R, 0] = JpR[row, 2] * q[1] - JpR[row, 1] * q[2]
                Jm[R, 1] = JpR[row, 0] * q[2] - JpR[row, 2] * q[0]
                Jm[R, 2] = JpR[row, 1] * q[0] - JpR[row, 0] * q[1]
                for c in range(3):
                    Jm[R, 3 + c] = JpR[row, c]
            if nI:
                _intrinsics_rows(pc, K, d, Ji2)
                for c in range(nI):
                    Ji[2 * k, c], Ji[2 * k + 1, c] = Ji2[0, c], Ji2[1, c]
        for i in range(8):
            s = 0.0
            for j in range(8):
                s += L[i, j] * r[j]
            Lr[i] = s
            cost += r[i] * s
            for c in range(6):
                sf, sm = 0.0, 0.0
                for j in range(8):
                    sf += L[i, j] * Jf[j, c]
                    sm += L[i, j] * Jm[j, c]
                LJf[i, c], LJm[i, c] = sf, sm
            for c in range(nI):
                si = 0.0
                for j in range(8):
                    si += L[i, j] * Ji[j, c]
                LJi[i, c] = si
        for i in range(6):
            sb, sg = 0.0, 0.0
            for row in range(8):
                sb += Jf[row, i] * Lr[row]
                sg += Jm[row, i] * Lr[row]
            bf[f, i] += sb
            for j in range(6):
                su, sw_ = 0.0, 0.0
                for row in range(8):
                    su += Jf[row, i] * LJf[row, j]
                    sw_ += Jm[row, i] * LJf[row, j]
                U[f, i, j] += su
                Wo[o, i, j] = sw_
            if not root:
                ci = cols[o, i]
                bg[ci] += sg
                for j in range(6):
                    sv = 0.0
                    for row in range(8):
                        sv += Jm[row, i] * LJm[row, j]
                    V[ci, cols[o, j]] += sv
        for i in range(nI):
            gi = G - nI + i
            sb = 0.0
            for row in range(8):
                sb += Ji[row, i] * Lr[row]
            bg[gi] += sb
            for j in range(nI):
                sv = 0.0
                for row in range(8):
                    sv += Ji[row, i] * LJi[row, j]
                V[gi, G - nI + j] += sv
            for j in range(6):
                sv = 0.0
                for row in range(8):
                    sv += Ji[row, i] * LJf[row, j]
                Wi[f, i, j] += sv
            if not root:
                for j in range(6):
                    sv = 0.0
                    for row in range(8):
                        sv += Ji[row, i] * LJm[row, j]
                    V[gi, cols[o, j]] += sv
                    V[cols[o, j], gi] += sv
    return cost


@njit(deps=DEPS)
def weighted_cost(r, a, joint):
    """sum over observations of r^T L r, r (O,4,2) the residuals, L the information of ``accumulate``."""
    sw, L = np.empty(8), np.empty((8, 8))
    cost = 0.0
    for o in range(r.shape[0]):
        if _information(o, a, joint, sw, L) == 0:
            continue
        for i in range(8):
            if sw[i] == 0.0:               # a corner out of use: its residual may not even be finite
                continue
            ri = r[o, i // 2, i % 2]
            for j in range(8):
                if sw[j] != 0.0:
                    cost += ri * L[i, j] * r[o, j // 2, j % 2]
    return cost


@njit(deps=DEPS)
def reduce_frames(S, rhs, Uinv, bf, Wo, cols, Wi, order, starts, G, nI):
    """S (G,G) -= W_f U_f^-1 W_f^T and rhs (G,) -= W_f U_f^-1 bf_f for every frame f, W_f its coupling to the
    global unknowns: its observations' blocks Wo (at their markers' columns ``cols``) and its intrinsics'
    Wi[f]. order (O,) the observations by frame, those of frame f at order[starts[f]:starts[f+1]]."""
    A = np.empty((6, 6))                   # Wo_i U^-1 of one observation
    B = np.empty((max(nI, 1), 6))          # Wi_f U^-1
    most = 0
    for f in range(starts.shape[0] - 1):
        most = max(most, starts[f + 1] - starts[f])
    AO = np.empty(most, np.int64)          # the frame's observations of markers other than the root
    for f in range(starts.shape[0] - 1):
        n = 0
        for t in range(starts[f], starts[f + 1]):
            o = order[t]
            if cols[o, 0] != G:
                AO[n] = o
                n += 1
        Ui = Uinv[f]
        if nI:
            for i in range(nI):
                for j in range(6):
                    s = 0.0
                    for c in range(6):
                        s += Wi[f, i, c] * Ui[c, j]
                    B[i, j] = s
            for i in range(nI):
                s = 0.0
                for c in range(6):
                    s += B[i, c] * bf[f, c]
                rhs[G - nI + i] -= s
                for j in range(nI):
                    s = 0.0
                    for c in range(6):
                        s += B[i, c] * Wi[f, j, c]
                    S[G - nI + i, G - nI + j] -= s
        for u in range(n):
            oa = AO[u]
            for i in range(6):
                for j in range(6):
                    s = 0.0
                    for c in range(6):
                        s += Wo[oa, i, c] * Ui[c, j]
                    A[i, j] = s
            for i in range(6):
                ci = cols[oa, i]
                s = 0.0
                for c in range(6):
                    s += A[i, c] * bf[f, c]
                rhs[ci] -= s
                for z in range(n):
                    ob = AO[z]
                    for j in range(6):
                        s = 0.0
                        for c in range(6):
                            s += A[i, c] * Wo[ob, j, c]
                        S[ci, cols[ob, j]] -= s
                for j in range(nI):
                    s = 0.0
                    for c in range(6):
                        s += A[i, c] * Wi[f, j, c]
                    S[ci, G - nI + j] -= s
                    S[G - nI + j, ci] -= s
