"""Sparse bundle adjustment of marker poses, frame poses and (optionally) intrinsics.

Functional core: ``corner_residuals`` gives residuals and analytic Jacobians for every observation (one
marker in one frame: four corners, eight residuals); ``solve`` runs Levenberg-Marquardt with the frame
poses eliminated by the Schur complement (each frame is a 6x6 block), robust (Huber) weights per corner, the
gauge fixed by one marker and the scale by the known marker size.

Written here rather than with scipy's least_squares because the Schur complement makes each iteration a
small dense solve (6 x markers + intrinsics unknowns) whatever the number of frames, which is what keeps
450 frames under a second; ``tests/test_bundle.py`` checks the Jacobians against finite differences. Each
iteration's normal equations and residuals are compiled (``bundle_kernel``, tested against the numpy
Jacobians here).

Each marker observation is weighed by its corners' joint 8 x 8 information (``Problem.joint`` times the
observation's weight, ``corner_information``), not by one sigma a marker nor by four independent corners: a
marker seen obliquely is precise across its foreshortened direction and poor along it (on the webcam orbit,
corners of markers with 2.5-3.5 px modules across: 0.03-0.04 px RMS across, 0.10 px along, as the refiner's
covariance reports: 0.03 and 0.08 px), and two corners on one side share that side's line. Each corner by its
own 2 x 2 block brought 17 of 22 maps closer to the truth than one sigma a marker (10 % on the geometric
mean); the joint information 15 of 20 closer again (8 %; the phone's orbit 0.0082 -> 0.0064 mm, held-out
seed 36 0.0061 -> 0.0047 mm; the worst loss 2 %, random camera 22's 0.0039 -> 0.0040 mm;
``mapping.MapperConfig.information``, docs/benchmarks.md). A corner's own block (``Problem.shape``) still
judges its residual alone: the robust weights and the outlier test are per corner.

Pose updates are left-multiplicative: R <- Exp(w) R, t <- t + v, so every state is a valid pose.
Frames: a marker's pose is ``T_map_marker`` (R_m, t_m), a frame's is ``T_cam_map`` (R_f, t_f).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ramdesign.transforms import R_from_r, skew

from mapper import corner_information
from mapper.camera.projection import distort, project
from mapper.solve import robust

INTRINSICS = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3")


@dataclass
class Problem:
    """Observations: obs_f (O,), obs_m (O,) indices; uv (O,4,2) observed corners, px; X (4,3) marker corners
    in the marker frame (m); weight (O,) each observation's relative weight (1/sigma^2, about 1 for a
    typical refined marker: Huber thresholds apply to residuals scaled by its square root); shape (O,4,3)
    each corner's information matrix (xx, xy, yy) over its weight, the direction of its noise (identity:
    isotropic), by which one corner's residual is judged (robust weights, outliers); joint (O,36) the four
    corners' joint information over its weight, packed (``corner_information``), which the normal equations
    take (None: the corners independent, by ``shape``). State: R_m (M,3,3), t_m (M,3), R_f (F,3,3), t_f (F,3),
    K (3,3), dist (14,)."""

    obs_f: np.ndarray
    obs_m: np.ndarray
    uv: np.ndarray
    X: np.ndarray
    R_m: np.ndarray
    t_m: np.ndarray
    R_f: np.ndarray
    t_f: np.ndarray
    K: np.ndarray
    dist: np.ndarray
    root: int = 0
    refine_intrinsics: bool = False
    active: np.ndarray = field(default=None)   # (O,) bool: observations in use
    weight: np.ndarray = field(default=None)   # (O,) relative weights (None: all 1)
    shape: np.ndarray = field(default=None)    # (O,4,3) each corner's information shape (None: isotropic)
    joint: np.ndarray = field(default=None)    # (O,36) the corners' joint information shape (None: from shape)

    def __post_init__(self):
        if self.active is None:
            self.active = np.ones(len(self.obs_f), bool)
        if self.weight is None:
            self.weight = np.ones(len(self.obs_f))
        if self.shape is None:
            self.shape = corner_information.isotropic_shape(len(self.obs_f))
        if self.joint is None:
            self.joint = corner_information.joint_of_shapes(self.shape)

    def scaled_residuals(self, r: np.ndarray) -> np.ndarray:
        """(O,4) corner residual norms in their information's metric, each scaled by sqrt(weight): in units
        of a typical refined corner."""
        return np.sqrt(np.maximum(_quadratic(self.shape, r), 0.0) * self.weight[:, None])

    def whitened(self, w: np.ndarray, r: np.ndarray) -> np.ndarray:
        """(O,4,2): each observation's information times its residuals r (O,4,2), its corners' weights w (O,4)
        applied as in the normal equations (D^1/2 joint D^1/2, D the weights)."""
        sw = np.sqrt(np.repeat(np.maximum(w, 0.0), 2, axis=1))                     # (O,8)
        L = corner_information.unpack(self.joint) * sw[:, :, None] * sw[:, None, :]
        return np.einsum("oij,oj->oi", L, r.reshape(len(r), 8)).reshape(r.shape)


def corner_residuals(P: Problem, *, jacobians: bool = True):
    """Residuals r (O,4,2) = projected - observed, and Jacobians d r / d state:
    J_f (O,4,2,6) for the frame pose, J_m (O,4,2,6) for the marker pose, J_i (O,4,2,9) for the intrinsics
    (fx fy cx cy k1 k2 p1 p2 k3), each in the (w, v) left-perturbation of its pose. Residuals alone are
    compiled (``bundle_kernel.residuals``, tested against these), with no temporaries."""
    if not jacobians:
        from mapper.solve import bundle_kernel

        out = np.empty((len(P.obs_f), 4, 2))
        bundle_kernel.residuals(*_state(P), out)
        return out
    Rm, tm = P.R_m[P.obs_m], P.t_m[P.obs_m]
    Rf, tf = P.R_f[P.obs_f], P.t_f[P.obs_f]
    q = np.matmul(P.X, Rm.transpose(0, 2, 1))                 # R_m X   (O,4,3)
    pm = q + tm[:, None, :]
    pc = np.matmul(pm, Rf.transpose(0, 2, 1)) + tf[:, None, :]
    if not jacobians:
        return project(pc, P.K, P.dist) - P.uv
    uv, Jp = project(pc, P.K, P.dist, jacobian=True)          # (O,4,2), (O,4,2,3)
    r = uv - P.uv
    # R_f <- Exp(w) R_f moves R_f p_m (not the translation): d p_c / d w = -[R_f p_m]x
    Jf = np.concatenate([np.matmul(Jp, -skew(pc - tf[:, None, :])), Jp], axis=-1)
    JpR = np.matmul(Jp.reshape(len(Rf), 8, 3), Rf).reshape(Jp.shape)
    Jm = np.concatenate([np.matmul(JpR, -skew(q)), JpR], axis=-1)
    Ji = _intrinsics_jacobian(pc, P.K, P.dist) if P.refine_intrinsics else None
    return r, Jf, Jm, Ji


def _intrinsics_jacobian(pc: np.ndarray, K: np.ndarray, dist: np.ndarray) -> np.ndarray:
    xy = pc[..., :2] / pc[..., 2:3]
    xd = distort(xy, dist)
    x, y = xy[..., 0], xy[..., 1]
    r2 = x * x + y * y
    k4, k5, k6 = dist[5:8]
    b = 1.0 + r2 * (k4 + r2 * (k5 + r2 * k6))
    fx, fy = K[0, 0], K[1, 1]
    J = np.zeros(pc.shape[:-1] + (2, 9))
    J[..., 0, 0] = xd[..., 0]
    J[..., 1, 1] = xd[..., 1]
    J[..., 0, 2] = 1.0
    J[..., 1, 3] = 1.0
    for col, (gx, gy) in zip((4, 5, 8), ((x * r2, y * r2), (x * r2 ** 2, y * r2 ** 2), (x * r2 ** 3, y * r2 ** 3))):
        J[..., 0, col] = fx * gx / b
        J[..., 1, col] = fy * gy / b
    J[..., 0, 6] = fx * 2 * x * y
    J[..., 1, 6] = fy * (r2 + 2 * y * y)
    J[..., 0, 7] = fx * (r2 + 2 * x * x)
    J[..., 1, 7] = fy * 2 * x * y
    return J


def apply_step(P: Problem, d_frames: np.ndarray, d_markers: np.ndarray, d_intr: np.ndarray | None) -> Problem:
    """A new problem with the state moved by the steps (F,6), (M,6), (9,)."""
    K, dist = P.K.copy(), P.dist.copy()
    if d_intr is not None:
        K[0, 0] += d_intr[0]
        K[1, 1] += d_intr[1]
        K[0, 2] += d_intr[2]
        K[1, 2] += d_intr[3]
        dist[[0, 1, 2, 3, 4]] += d_intr[[4, 5, 6, 7, 8]]
    return Problem(P.obs_f, P.obs_m, P.uv, P.X,
                   np.einsum("mij,mjk->mik", R_from_r(d_markers[:, :3]), P.R_m), P.t_m + d_markers[:, 3:],
                   np.einsum("fij,fjk->fik", R_from_r(d_frames[:, :3]), P.R_f), P.t_f + d_frames[:, 3:],
                   K, dist, P.root, P.refine_intrinsics, P.active, P.weight, P.shape, P.joint)


def _quadratic(shape: np.ndarray, r: np.ndarray) -> np.ndarray:
    """(O,4): r^T S r of each corner's residual r (O,4,2) in its shape S (O,4,3: xx, xy, yy)."""
    x, y = r[..., 0], r[..., 1]
    return shape[..., 0] * x * x + 2.0 * shape[..., 1] * x * y + shape[..., 2] * y * y


def huber_weights(P: Problem, r: np.ndarray, delta: float) -> np.ndarray:
    """(O,4) IRLS weights: each observation's own weight times Huber's (``robust.huber_weight``) on the
    scaled per-corner residual norms."""
    return P.weight[:, None] * robust.huber_weights(P.scaled_residuals(r), delta)


@dataclass
class Normal:
    """The normal equations, frames eliminated: S (G,G), rhs (G,), plus what back-substitution needs: Uinv
    (F,6,6), bf (F,6), and the frame-global coupling W held as each observation's block Wo (O,6,6) (its
    marker's six unknowns by its frame's six; obs_f (O,) its frame, cols (O,6) its global columns, G for the
    root's, which has none) and the intrinsics' blocks Wi (F,nI,6). Per observation, not as a dense
    (F,G,6): a frame sees a few of the markers, so most of that is zero, and at 10000 frames it was 35 MiB
    of the mapping's peak memory (Wo: 13 MiB)."""

    S: np.ndarray
    rhs: np.ndarray
    Uinv: np.ndarray
    bf: np.ndarray
    cost: float
    Wo: np.ndarray
    obs_f: np.ndarray
    cols: np.ndarray
    Wi: np.ndarray

    def coupling_T(self, dg: np.ndarray) -> np.ndarray:
        """(F,6): W_f^T dg for every frame f, dg (G,) a step of the global unknowns."""
        F, G, nI = len(self.bf), len(dg), self.Wi.shape[1]
        per_obs = np.einsum("oaj,oa->oj", self.Wo, np.append(dg, 0.0)[self.cols])
        out = np.zeros((F, 6))
        _add_at(out, self.obs_f[:, None] * 6 + np.arange(6), per_obs)
        if nI:
            out += np.einsum("fkj,k->fj", self.Wi, dg[G - nI:])
        return out

    def coupling(self, x: np.ndarray) -> np.ndarray:
        """(F,G): W_f x_f for every frame f, x (F,6) per frame."""
        F, G, nI = len(self.bf), len(self.S), self.Wi.shape[1]
        per_obs = np.einsum("oaj,oj->oa", self.Wo, x[self.obs_f])
        out = np.zeros((F, G + 1))
        _add_at(out, self.obs_f[:, None] * (G + 1) + self.cols, per_obs)
        out = out[:, :G]
        if nI:
            out[:, G - nI:] += np.einsum("fkj,fj->fk", self.Wi, x)
        return out


def global_columns(P: Problem) -> tuple[np.ndarray, int, int]:
    """Where each observation's marker pose sits among the global unknowns (markers but the root, then the
    intrinsics): cols (O,6) (the root's columns point at a dummy slot G), G, and the number of intrinsics."""
    M = len(P.R_m)
    nI = 9 if P.refine_intrinsics else 0
    G = 6 * (M - 1) + nI
    col0 = np.full(M, G, int)
    others = [m for m in range(M) if m != P.root]
    col0[others] = 6 * np.arange(len(others))
    cols = col0[P.obs_m][:, None] + np.arange(6)[None, :]
    cols[P.obs_m == P.root] = G
    return cols, G, nI


OBS_CHUNK = 4096     # observations whose numpy Jacobians are held at once (``cluster_covariance``)


def _score(J: np.ndarray, wr: np.ndarray) -> np.ndarray:
    """(O,p): per observation, J[o]^T wr[o] over its corners and axes."""
    return np.matmul(wr.reshape(len(wr), 1, 8), J.reshape(len(J), 8, -1))[:, 0]


def _rows(P: Problem, sl: slice) -> Problem:
    """The observations ``sl`` of ``P`` with its whole state (a view for accumulating in chunks)."""
    return Problem(P.obs_f[sl], P.obs_m[sl], P.uv[sl], P.X, P.R_m, P.t_m, P.R_f, P.t_f, P.K, P.dist, P.root,
                   P.refine_intrinsics, P.active[sl], P.weight[sl], P.shape[sl], P.joint[sl])


def _add_at(A: np.ndarray, flat: np.ndarray, values: np.ndarray) -> None:
    """``np.add.at(A.ravel(), flat, values)`` (repeated indices summed) by a bincount: 3.5 times faster for
    per-frame blocks, where the indices are dense in A."""
    A.reshape(-1)[:] += np.bincount(flat.ravel(), weights=values.ravel(), minlength=A.size)


def normal_equations(P: Problem, w: np.ndarray, lam: float) -> Normal:
    """The Schur-reduced normal equations, compiled (``bundle_kernel``: every observation's blocks, then
    each frame eliminated over the markers it sees); w (O,4) the corners' weights."""
    from mapper.solve import bundle_kernel

    F, O = len(P.R_f), len(P.obs_f)
    cols, G, nI = global_columns(P)
    U, bf = np.zeros((F, 6, 6)), np.zeros((F, 6))
    V, bg = np.zeros((G, G)), np.zeros(G)
    Wo = np.empty((O, 6, 6))                                   # each observation's marker-frame block
    Wi = np.zeros((F, nI, 6))                                  # the intrinsics-frame blocks
    a = np.ascontiguousarray(P.active[:, None] * w, float)
    cost = bundle_kernel.accumulate(*_state(P), a, np.ascontiguousarray(P.joint, np.float32), cols, G, nI, U, bf,
                                    V, bg, Wo, Wi)
    Ud = U + lam * np.einsum("fii->fi", U)[:, :, None] * np.eye(6)[None] + 1e-12 * np.eye(6)[None]
    Uinv = np.linalg.inv(Ud)
    S = V + lam * np.diag(np.diag(V)) + 1e-12 * np.eye(G)
    rhs = bg.copy()
    order = np.argsort(P.obs_f, kind="stable")
    starts = np.searchsorted(P.obs_f[order], np.arange(F + 1))
    bundle_kernel.reduce_frames(S, rhs, Uinv, bf, Wo, cols, Wi, order, starts, G, nI)
    return Normal(S, rhs, Uinv, bf, float(cost), Wo, P.obs_f, cols, Wi)


def _state(P: Problem) -> tuple:
    """The problem's observations and state as the compiled kernels take them."""
    c = np.ascontiguousarray
    return (c(P.obs_f, np.int64), c(P.obs_m, np.int64), c(P.uv, float), c(P.X, float), c(P.R_m, float),
            c(P.t_m, float), c(P.R_f, float), c(P.t_f, float), c(P.K, float), c(P.dist, float))


def weighted_cost(P: Problem, w: np.ndarray) -> float:
    """The cost the normal equations' (``bundle_kernel.accumulate``) of the residuals at P's state."""
    from mapper.solve import bundle_kernel

    r = corner_residuals(P, jacobians=False)
    a = np.ascontiguousarray(P.active[:, None] * w, float)
    return float(bundle_kernel.weighted_cost(r, a, np.ascontiguousarray(P.joint, np.float32)))


def solve(P: Problem, *, delta_px: float = 1.0, iterations: int = 50, tol: float = 1e-9, progress=None):
    """Levenberg-Marquardt on Huber-weighted residuals. Returns (problem, info).

    The weights are set from the residuals at the start and held during the solve (one IRLS step per
    call): re-weighting inside LM changes the objective under it and slows it to a crawl. Callers re-weight
    by calling again, as ``mapping.build_map`` does between its outlier-rejection rounds.
    """
    lam = 1e-4
    r = corner_residuals(P, jacobians=False)
    w = huber_weights(P, r, delta_px)
    history = []
    for it in range(iterations):
        ne = None                 # let the last iteration's blocks go first (2 x 16 MiB at 10000 frames)
        ne = normal_equations(P, w, lam)
        try:
            dg = -np.linalg.solve(ne.S, ne.rhs)
        except np.linalg.LinAlgError:
            lam *= 10
            continue
        df = -np.einsum("fij,fj->fi", ne.Uinv, ne.bf + ne.coupling_T(dg))
        M = len(P.R_m)
        dm = np.zeros((M, 6))
        others = [m for m in range(M) if m != P.root]
        dm[others] = dg[: 6 * (M - 1)].reshape(-1, 6)
        di = dg[6 * (M - 1):] if P.refine_intrinsics else None
        cand = apply_step(P, df, dm, di)
        new_cost = weighted_cost(cand, w)
        if new_cost < ne.cost:
            rel = (ne.cost - new_cost) / max(ne.cost, 1e-300)
            P = cand
            lam = max(lam * 0.3, 1e-9)
            history.append(new_cost)
            if progress:
                progress(it, new_cost)
            if rel < tol:
                break
        else:
            lam *= 10
            if lam > 1e8:
                break
    return P, {"iterations": len(history), "cost": history[-1] if history else None}


def marker_covariance(P: Problem, w: np.ndarray) -> tuple[np.ndarray, float]:
    """Covariance (G,G) of the global parameters (markers but the root, then intrinsics), frames
    marginalised, scaled by the residual variance; and that variance (px^2)."""
    ne = normal_equations(P, w, 0.0)
    n_res = int(8 * P.active.sum())
    n_par = 6 * len(P.R_f) + ne.S.shape[0]
    sigma2 = ne.cost / max(n_res - n_par, 1)
    return np.linalg.pinv(ne.S) * sigma2, sigma2


def cluster_covariance(P: Problem, w: np.ndarray, clusters: np.ndarray) -> np.ndarray:
    """Cluster-robust (sandwich) covariance of the global parameters, frames marginalised.

    clusters: (F,) group label per frame (for example contiguous stretches of the video). Errors that are
    correlated within a cluster (the same view biasing a marker's corners in neighbouring frames) are
    counted once per cluster rather than once per frame, which the textbook inverse-Hessian covariance
    does not do. Cov = S^-1 (sum_c s_c s_c^T) S^-1 * C / (C - 1), s_c the reduced score of cluster c.
    """
    ne = normal_equations(P, w, 0.0)
    F = len(P.R_f)
    cols_all, G, nI = global_columns(P)
    bgf = np.zeros((F, G + 1))
    for o0 in range(0, len(P.obs_f), OBS_CHUNK):             # the Jacobians a chunk at a time
        sl = slice(o0, o0 + OBS_CHUNK)
        Q = _rows(P, sl)
        r, _, Jm, Ji = corner_residuals(Q)
        wr = Q.whitened(Q.active.astype(float)[:, None] * w[sl], r)
        np.add.at(bgf, (Q.obs_f[:, None], cols_all[sl]), _score(Jm, wr))
        if nI:
            np.add.at(bgf, (Q.obs_f[:, None], np.arange(G - nI, G)[None, :]), _score(Ji, wr))
    bgf = bgf[:, :G]
    s_f = bgf - ne.coupling(np.matmul(ne.Uinv, ne.bf[:, :, None])[..., 0])      # reduced score per frame
    labels = np.unique(clusters)
    s_c = np.array([s_f[clusters == c].sum(axis=0) for c in labels])
    C = len(labels)
    meat = s_c.T @ s_c * (C / max(C - 1, 1))
    Sinv = np.linalg.pinv(ne.S)
    return Sinv @ meat @ Sinv
