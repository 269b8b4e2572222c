"""Pose of a mapped target from its marker corners: a robust Levenberg-Marquardt on all corners at once,
the rejection of markers that disagree, and the pose covariance.

Functional core: ``refine_pose`` takes 3D map corners and their pixels and returns T_cam_map with its
covariance. Written here rather than with cv2.solvePnPRefineLM because that gives neither per-point
weights nor the covariance; the projection and its Jacobian are the mapper's (``mapper.projection``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mapper.camera import Camera
from mapper.projection import project
from ramdesign.transforms import R_from_r, nearest_rotation


@dataclass(frozen=True)
class PoseEstimate:
    T_cam_map: np.ndarray          # (4,4)
    cov: np.ndarray                # (6,6) over (rotation vector increment [rad], translation [m]), left-perturbed
    rms_px: float
    per_marker_rms_px: dict[int, float]
    used_ids: tuple[int, ...]
    rejected_ids: tuple[int, ...]

    @property
    def sigma_pos_mm(self) -> float:
        """RMS over the three axes of the position standard deviation, mm."""
        return float(np.sqrt(np.trace(self.cov[3:, 3:]) / 3.0) * 1000.0)

    @property
    def sigma_rot_deg(self) -> float:
        return float(np.degrees(np.sqrt(np.trace(self.cov[:3, :3]) / 3.0)))


def _residuals(T: np.ndarray, obj: np.ndarray, img: np.ndarray, K, dist, jac: bool):
    q = obj @ T[:3, :3].T                       # R X
    pc = q + T[:3, 3]
    if not jac:
        return project(pc, K, dist) - img
    uv, Jp = project(pc, K, dist, jacobian=True)
    skew = np.zeros((len(q), 3, 3))
    skew[:, 0, 1], skew[:, 0, 2], skew[:, 1, 2] = -q[:, 2], q[:, 1], -q[:, 0]
    skew[:, 1, 0], skew[:, 2, 0], skew[:, 2, 1] = q[:, 2], -q[:, 1], q[:, 0]
    J = np.concatenate([np.einsum("nab,nbc->nac", Jp, -skew), Jp], axis=-1)      # (n,2,6)
    return uv - img, J


def refine_pose(obj: np.ndarray, img: np.ndarray, camera: Camera, T0: np.ndarray, *, delta_px: float = 1.0,
                iterations: int = 20, tol: float = 1e-7,
                compiled: bool = True) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Huber-weighted LM. obj (n,3) map points (m), img (n,2) px. Returns (T_cam_map, JtJ (6,6), residuals).

    Runs compiled (``pose_kernel``) when numba is installed; this numpy loop is the reference it is tested
    against (``compiled=False``)."""
    from .pose_kernel import pose_kernel

    K, dist = camera.K, camera.dist14
    T = T0.copy()
    T[:3, :3] = nearest_rotation(T[:3, :3])     # updates multiply R by rotations: start it on SO(3)
    if pose_kernel is not None and compiled:
        R, t, A, r = pose_kernel(np.ascontiguousarray(obj, float), np.ascontiguousarray(img, float), K, dist,
                                 T[:3, :3].copy(), T[:3, 3].copy(), float(delta_px), int(iterations), float(tol))
        T[:3, :3], T[:3, 3] = R, t
        return T, A, r
    lam = 1e-3
    r, J = _residuals(T, obj, img, K, dist, True)
    for _ in range(iterations):
        n = np.linalg.norm(r, axis=1)
        w = np.where(n <= delta_px, 1.0, delta_px / np.maximum(n, 1e-12))
        Jw = J * w[:, None, None]
        A = np.einsum("nri,nrj->ij", Jw, J)
        g = np.einsum("nri,nr->i", Jw, r)
        cost = float(np.sum(w[:, None] * r * r))
        step = -np.linalg.solve(A + lam * np.diag(np.diag(A)) + 1e-12 * np.eye(6), g)
        Tn = T.copy()
        Tn[:3, :3] = R_from_r(step[:3]) @ T[:3, :3]
        Tn[:3, 3] = T[:3, 3] + step[3:]
        # the Jacobian comes with the trial point's residuals: most steps are taken, and it is then needed
        rn, Jn = _residuals(Tn, obj, img, K, dist, True)
        if float(np.sum(w[:, None] * rn * rn)) < cost:
            T, r, J = Tn, rn, Jn
            lam = max(lam * 0.3, 1e-9)
            if np.max(np.abs(step)) < tol:          # 0.1 um, 1e-7 rad: far below any noise
                break
        else:
            lam *= 10
            if lam > 1e6:
                break
    A = np.einsum("nri,nrj->ij", J, J)
    return T, A, r


def _per_marker_rms(r: np.ndarray, mids: list[int]) -> dict[int, float]:
    """Each marker's RMS reprojection residual, px; r holds four rows per marker in ``mids`` order."""
    return {m: float(np.sqrt(np.mean(np.sum(r[4 * k:4 * k + 4] ** 2, axis=1)))) for k, m in enumerate(mids)}


def _reproject(T: np.ndarray, obj: np.ndarray, camera: Camera) -> np.ndarray:
    return project(obj @ T[:3, :3].T + T[:3, 3], camera.K, camera.dist14)


def estimate_pose(ids: np.ndarray, corners: np.ndarray, map_corners: dict[int, np.ndarray], camera: Camera,
                  T_prev: np.ndarray | None = None, *, reject_px: float = 0.15,
                  sigma_floor_px: float = 0.02) -> PoseEstimate | None:
    """Pose from every mapped marker in view; markers whose own RMS stands out are dropped and the pose
    solved again (a "blinking" marker, a misdetection, a marker half hidden), one at a time while more than
    two remain. None when no marker of the map is seen."""
    import cv2

    use = [i for i, m in enumerate(ids) if int(m) in map_corners]
    if not use:
        return None
    mids = [int(ids[i]) for i in use]
    obj = np.vstack([map_corners[m] for m in mids])
    img = np.vstack([corners[i] for i in use]).astype(float)
    if T_prev is None:
        ok, rvec, tvec = cv2.solvePnP(obj, img, camera.K, camera.dist,
                                      flags=cv2.SOLVEPNP_SQPNP if len(obj) > 4 else cv2.SOLVEPNP_IPPE)
        if not ok:
            return None
        T0 = np.eye(4)
        T0[:3, :3] = cv2.Rodrigues(rvec)[0]
        T0[:3, 3] = tvec.ravel()
    else:
        T0 = T_prev
    rejected = []
    T, A, r = refine_pose(obj, img, camera, T0)
    while True:
        per = _per_marker_rms(r, mids)
        worst = max(per, key=per.get)
        if len(mids) <= 2 or per[worst] <= reject_px:
            break
        drop, refit = None, None
        if per[worst] > 3.0 * float(np.median(list(per.values()))):
            drop = worst
        else:
            # several markers disagree (an occluder across two of them), so the median is no reference: drop
            # the one whose removal leaves the others consistent, judged on refits without it
            best = np.inf
            for m in sorted(per, key=per.get, reverse=True)[:3]:
                k = mids.index(m)
                keep = np.ones(len(mids) * 4, bool)
                keep[4 * k:4 * k + 4] = False
                fit = refine_pose(obj[keep], img[keep], camera, T)
                rest = _per_marker_rms(fit[2], [x for x in mids if x != m])
                own = float(np.sqrt(np.mean(np.sum((_reproject(fit[0], obj[~keep], camera) - img[~keep]) ** 2,
                                                   axis=1))))
                spread = max(rest.values())
                if own > max(reject_px, 3.0 * float(np.median(list(rest.values())))) and spread < best:
                    best, drop, refit = spread, m, fit
            if drop is None or best >= per[worst]:
                break
        k = mids.index(drop)
        rejected.append(drop)
        mids.pop(k)
        obj = np.delete(obj, slice(4 * k, 4 * k + 4), axis=0)
        img = np.delete(img, slice(4 * k, 4 * k + 4), axis=0)
        T, A, r = refit if refit is not None else refine_pose(obj, img, camera, T)
    n_res = r.size
    s2 = max(float(np.sum(r * r)) / max(n_res - 6, 1), sigma_floor_px ** 2)
    cov = np.linalg.pinv(A) * s2
    rms = float(np.sqrt(np.mean(np.sum(r * r, axis=1))))
    return PoseEstimate(T, cov, rms, per, tuple(mids), tuple(rejected))
