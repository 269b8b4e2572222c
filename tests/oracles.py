"""numpy references of the compiled kernels, the oracles ``test_kernels.py`` checks them against.

They are written for clarity, array at a time, and follow the kernels' steps, so a kernel and its oracle
agree to rounding (the edge fit's oracle uses scipy's exact normal distribution where the kernel uses a
1.5e-7 approximation).
"""

from __future__ import annotations

import numpy as np
from scipy.special import ndtr

from mapper.camera.projection import pixels_to_normalized, project, undistort_normalized
from mapper.detection.edgefit_kernel import MIN_SITE_VAR
from ramdesign.transforms import R_from_r, nearest_rotation, skew

INV_SQRT_2PI = 1.0 / np.sqrt(2.0 * np.pi)


def classify(u, v, dep, m, end, half, junction, union=False):
    """``edge_groups.classify`` over arrays of marker points (modules): the group of each, -1 for none, -1
    (or -2 with ``union``) for a point in two groups."""
    u, v = np.asarray(u, float), np.asarray(v, float)
    found = np.full(u.shape, -1, np.int64)
    nfound = np.zeros(u.shape, np.int64)
    for s in range(4):
        a, b = [(v, u), (m - u, v), (m - v, m - u), (u, m - v)][s]
        outer = (a > -half) & (a < half)
        hit = outer & (b > end) & (b < m - end)
        found = np.where(hit, s * (m - 1), found)
        nfound += hit
        jf = b - 1.0
        inside = ~outer & (jf >= 0) & (jf < m - 2)
        j = np.clip(np.floor(jf).astype(int), 0, m - 3)
        k = dep[s][j]
        fb = jf - j
        prev_differs = (j == 0) | (dep[s][np.maximum(j - 1, 0)] != k)
        next_differs = (j == m - 3) | (dep[s][np.minimum(j + 1, m - 3)] != k)
        hit = (inside & (k < m) & (a > k - half) & (a < k + half) & ~(prev_differs & (fb < junction))
               & ~(next_differs & (fb > 1.0 - junction)))
        found = np.where(hit, s * (m - 1) + k, found)
        nfound += hit
    return np.where(nfound > 1, -2 if union else -1, found)


def select(rx, ry, gray, fx, H, box, dep, m, end, half, junction) -> dict[int, np.ndarray]:
    """The pixels of a box in each edge group through H (marker modules -> undistorted px), unthinned:
    group -> (n,4) rows (x, y, grey, blur class), in scan order."""
    x0, x1, y0, y1 = box
    ux, uy = rx[y0:y1, x0:x1] * fx, ry[y0:y1, x0:x1] * fx
    Hi = np.linalg.inv(H)
    w = Hi[2, 0] * ux + Hi[2, 1] * uy + Hi[2, 2]
    u = (Hi[0, 0] * ux + Hi[0, 1] * uy + Hi[0, 2]) / w
    v = (Hi[1, 0] * ux + Hi[1, 1] * uy + Hi[1, 2]) / w
    g = classify(u, v, dep, m, end, half, junction)
    vals = gray[y0:y1, x0:x1].astype(float)
    r, c = np.mgrid[y0:y1, x0:x1]
    cls = (r % 2) * 2 + c % 2
    return {int(k): np.stack([ux[g == k], uy[g == k], vals[g == k], cls[g == k]], axis=1)
            for k in np.unique(g[g >= 0])}


def fit_edges(x, y, v, cls, starts, counts, P, iterations, blur_var, sw=None, usm=(0.0, 0.0)):
    """``edgefit_kernel.fit_edges`` one edge at a time, with scipy's exact normal distribution: the same
    model (blur classes ``cls`` per pixel, tied through ``blur_var`` (4,3) or free when it is empty; an
    unsharp mask of amount usm[0] and variance usm[1] px^2), ridge, damping, steps and stopping rule, each
    pixel's residual weighted by sw (default 1). Edge k's pixels are starts[k]..+counts[k]. Returns (P,
    costs). The Jacobian is by central differences of the profile, not written out as the kernel's is."""
    sw = np.ones(len(x)) if sw is None else np.asarray(sw, float)
    k_usm, v_usm = usm
    P = np.array(P, float)
    costs = np.zeros(len(P))
    tied = len(blur_var) == 4

    def evaluate(q, xs, ys, vs, cs, ws):
        c, s = np.cos(q[0]), np.sin(q[0])
        if tied:
            sig2 = np.exp(2 * np.clip(q[4], -6, 3))
            V = blur_var[cs]
            var = sig2 + c * c * V[:, 0] + 2 * c * s * V[:, 1] + s * s * V[:, 2]
            w4 = np.where(var < MIN_SITE_VAR * sig2, 1.0, sig2 / var)
            var = np.maximum(var, MIN_SITE_VAR * sig2)
            sig = np.sqrt(var)
        else:
            sig, w4 = np.exp(np.clip(q[4 + cs], -6, 3)), np.ones(len(xs))
        u = c * xs + s * ys - q[1]

        def profile(u, sig):
            return (1 + k_usm) * ndtr(u / sig) - k_usm * ndtr(u / np.sqrt(sig * sig + v_usm))

        Phi = profile(u, sig)
        h = 1e-6
        slope = (profile(u + h, sig) - profile(u - h, sig)) / (2 * h)
        dlog = (profile(u, sig * np.exp(h)) - profile(u, sig * np.exp(-h))) / (2 * h)   # d / d log sigma_c
        r = (q[2] + q[3] * Phi - vs) * ws
        gg = q[3] * slope
        J = np.zeros((len(xs), 8))
        J[:, :4] = np.stack([gg * (-s * xs + c * ys), -gg, np.ones_like(u), Phi], axis=1)
        col = np.full(len(xs), 4) if tied else 4 + cs
        J[np.arange(len(xs)), col] = q[3] * dlog * w4
        J *= ws[:, None]
        A = J.T @ J + np.diag(np.r_[np.zeros(4), np.full(4, 0.01 * q[3] ** 2)])
        return float(r @ r), A, J.T @ r

    for k in range(len(P)):
        sl = slice(starts[k], starts[k] + counts[k])
        xs, ys, vs, cs, ws = x[sl], y[sl], v[sl], cls[sl].astype(int), sw[sl]
        p = P[k].copy()
        lam = 1e-3
        C, A, g = evaluate(p, xs, ys, vs, cs, ws)
        for _ in range(iterations):
            D = A + np.diag(lam * (np.diag(A) + 1e-9))
            step = -np.linalg.solve(D, g)
            settled = (abs(step[1]) < 1e-3 and abs(step[0]) < 1e-5 and np.all(np.abs(step[4:]) < 1e-3)
                       and abs(step[2]) < 0.05 and abs(step[3]) < 0.05)
            if settled:
                break
            q = p + step
            Cn, An, gn = evaluate(q, xs, ys, vs, cs, ws)
            if Cn < C:
                p, C, A, g = q, Cn, An, gn
                lam = max(lam * 0.3, 1e-12)
            else:
                lam *= 10.0
        P[k], costs[k] = p, C
    return P, costs


def line_residuals(q, nrm, cen, sd_d, sd_t, gside, gk, m, borrow_sd=0.0) -> np.ndarray:
    """``homography_kernel.line_residuals`` for every line, each side with an inner edge having its own bias;
    a side without one the mean of theirs, or (borrow_sd > 0) its own tied to that mean by a residual."""
    H = np.append(q[:8], 1.0).reshape(3, 3)
    Hi = np.linalg.inv(H)
    has_inner = np.zeros(4, bool)
    has_inner[gside[gk > 0]] = True
    dmean = q[8:][has_inner].mean() if has_inner.any() else 0.0
    own = borrow_sd > 0 and has_inner.any()
    out = []
    for g in range(len(nrm)):
        s, k = gside[g], gk[g]
        L = np.array([(0.0, 1.0, -k), (-1.0, 0.0, m - k), (0.0, -1.0, m - k), (1.0, 0.0, -k)][s])
        L = -L if k == 0 else L
        l = Hi.T @ L
        nn = np.hypot(l[0], l[1])
        d = q[8 + s] if (has_inner[s] or own) else dmean
        out.append(((l[0] * cen[g, 0] + l[1] * cen[g, 1] + l[2]) / nn + d) / sd_d[g])
        out.append((nrm[g, 0] * l[1] - nrm[g, 1] * l[0]) / nn / sd_t[g])
    if own:
        out += [(q[8 + s] - dmean) / borrow_sd for s in range(4) if not has_inner[s]]
    return np.array(out)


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


def refine_pose(obj, img, camera, T0, *, weights=None, delta_px: float = 1.0, iterations: int = 20,
                tol: float = 1e-7):
    """``estimator.pnp.refine_pose``: Huber-weighted LM (Huber on residuals scaled by sqrt(weight)), left
    rotation increments."""
    K, dist = camera.K, camera.dist14
    wts = np.ones(len(obj)) if weights is None else np.asarray(weights, float)
    T = T0.copy()
    T[:3, :3] = nearest_rotation(T[:3, :3])
    lam = 1e-3
    r, J = _pose_residuals(T, obj, img, K, dist)
    for _ in range(iterations):
        w = wts * huber_weights(np.sqrt(wts) * np.linalg.norm(r, axis=1), delta_px)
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
    A = np.einsum("n,nri,nrj->ij", wts, J, J)
    return T, A, r


def homographies(src, dst):
    """``marker_kernel.homographies``: the eight equations of each marker's four correspondences, batched."""
    n = len(dst)
    A = np.zeros((n, 8, 8))
    b = np.zeros((n, 8))
    for k in range(4):
        u, v = src[k]
        x, y = dst[:, k, 0], dst[:, k, 1]
        A[:, 2 * k, 0:3] = [u, v, 1.0]
        A[:, 2 * k, 6] = -u * x
        A[:, 2 * k, 7] = -v * x
        A[:, 2 * k + 1, 3:6] = [u, v, 1.0]
        A[:, 2 * k + 1, 6] = -u * y
        A[:, 2 * k + 1, 7] = -v * y
        b[:, 2 * k], b[:, 2 * k + 1] = x, y
    h = np.linalg.solve(A, b[..., None])[..., 0]
    return np.concatenate([h, np.ones((n, 1))], axis=1).reshape(n, 3, 3)


def module_px(Hs, m):
    """``marker_kernel.module_px``: the least singular value of each homography's Jacobian at the centre."""
    c = np.array([m / 2.0, m / 2.0, 1.0])
    p = Hs @ c
    w = p[:, 2:3]
    J = (Hs[:, :2, :2] - p[:, :2, None] * Hs[:, 2:3, :2] / w[..., None]) / w[..., None]
    return np.linalg.svd(J, compute_uv=False)[:, -1]


def plane_points_px(camera, Hs, points, scale=1.0):
    """``marker_kernel.plane_points_px``: marker points through each homography, then the camera."""
    q = np.einsum("nij,kj->nki", Hs, points)
    xy = q[..., :2] / q[..., 2:3] / scale
    return camera.project(np.concatenate([xy, np.ones(xy.shape[:-1] + (1,))], axis=-1))


def bilinear(gray, uv):
    """``marker_kernel.bilinear``: grey levels at sub-pixel points, clamped to the image."""
    H, W = gray.shape
    x = np.clip(uv[..., 0], 0, W - 1.001)
    y = np.clip(uv[..., 1], 0, H - 1.001)
    x0, y0 = x.astype(int), y.astype(int)
    fx, fy = x - x0, y - y0
    g = gray.astype(float)
    a = g[y0, x0] * (1 - fx) + g[y0, x0 + 1] * fx
    b = g[y0 + 1, x0] * (1 - fx) + g[y0 + 1, x0 + 1] * fx
    return a * (1 - fy) + b * fy


def prepare(camera, corners, m, grow_modules, grow_px, min_module_px, width, height):
    """``marker_kernel.prepare`` in numpy: (Hs, mods, boxes, reason) of markers' corners (n,4,2) px."""
    n = len(corners)
    fx = camera.K[0, 0]
    cu = undistort_pixels(camera, corners.reshape(-1, 2)).reshape(n, 4, 2) * fx
    ok = np.isfinite(cu).all(axis=(1, 2))
    Hs = np.tile(np.eye(3), (n, 1, 1))
    square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]) * m
    if ok.any():
        Hs[ok] = homographies(square, cu[ok])
    mods = np.where(ok, module_px(Hs, m), 0.0)
    sides = np.linalg.norm(np.roll(corners, -1, axis=1) - corners, axis=2)
    grow = grow_modules * sides.max(axis=1) / m + grow_px
    lo, hi = corners.min(axis=1) - grow[:, None], corners.max(axis=1) + grow[:, None]
    small = ~(mods >= min_module_px)
    border = ~small & ~((lo[:, 0] >= 0) & (lo[:, 1] >= 0) & (hi[:, 0] <= width - 1) & (hi[:, 1] <= height - 1))
    reason = np.zeros(n, np.int64)
    reason[small], reason[border] = 1, 2
    keep = reason == 0
    boxes = np.zeros((n, 4), np.int64)
    boxes[keep] = np.stack([np.floor(lo[keep, 0]), np.ceil(hi[keep, 0]) + 1, np.floor(lo[keep, 1]),
                            np.ceil(hi[keep, 1]) + 1], axis=1).astype(np.int64)
    return Hs, mods, boxes, reason


def normal_equations(P, w, lam):
    """``bundle.normal_equations`` array at a time from ``bundle.corner_residuals``' Jacobians (checked against
    finite differences in test_bundle.py): (S, rhs, Uinv, bf, cost, Wo, Wi), the frames eliminated through a
    dense coupling W (F,G,6)."""
    from mapper.corner_information import unpack
    from mapper.solve import bundle

    F, O = len(P.R_f), len(P.obs_f)
    cols, G, nI = bundle.global_columns(P)
    ic = np.arange(G - nI, G)
    r, Jf, Jm, Ji = bundle.corner_residuals(P)
    a = P.active.astype(float)[:, None] * w                       # (O,4)
    sw = np.sqrt(np.repeat(a, 2, axis=1))
    L = unpack(P.joint) * sw[:, :, None] * sw[:, None, :]          # (O,8,8) each observation's information
    r, Jf, Jm, Ji = (None if x is None else x.reshape(O, 8, *x.shape[3:]) for x in (r, Jf, Jm, Ji))

    def gram(A, B):              # per observation, A^T L B over its eight rows
        return np.einsum("ori,ors,osj->oij", A, L, B)

    def score(J):
        return np.einsum("ori,ors,os->oi", J, L, r)

    U, bf = np.zeros((F, 6, 6)), np.zeros((F, 6))
    V, bg = np.zeros((G + 1, G + 1)), np.zeros(G + 1)
    np.add.at(U, P.obs_f, gram(Jf, Jf))
    np.add.at(bf, P.obs_f, score(Jf))
    np.add.at(V, (cols[:, :, None], cols[:, None, :]), gram(Jm, Jm))
    np.add.at(bg, cols, score(Jm))
    Wo = gram(Jm, Jf)
    Wi = np.zeros((F, nI, 6))
    if nI:
        V[np.ix_(ic, ic)] += gram(Ji, Ji).sum(axis=0)
        Vmi = gram(Jm, Ji)
        np.add.at(V, (cols[:, :, None], ic[None, None, :]), Vmi)
        np.add.at(V, (ic[None, :, None], cols[:, None, :]), Vmi.transpose(0, 2, 1))
        bg[ic] += score(Ji).sum(axis=0)
        np.add.at(Wi, P.obs_f, gram(Ji, Jf))
    cost = float(np.einsum("or,ors,os->", r, L, r))
    V, bg = V[:G, :G], bg[:G]
    Ud = U + lam * np.einsum("fii->fi", U)[:, :, None] * np.eye(6)[None] + 1e-12 * np.eye(6)[None]
    Uinv = np.linalg.inv(Ud)
    W = np.zeros((F, G + 1, 6))
    np.add.at(W, (P.obs_f[:, None], cols), Wo)
    W = W[:, :G, :]
    W[:, ic, :] += Wi
    WU = np.matmul(W, Uinv)
    S = V + lam * np.diag(np.diag(V)) + 1e-12 * np.eye(G) - np.einsum("fgi,fhi->gh", WU, W)
    rhs = bg - np.einsum("fgi,fi->g", WU, bf)
    return S, rhs, Uinv, bf, cost, Wo, Wi
