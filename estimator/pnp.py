"""Pose of a mapped target from its marker corners: a robust Levenberg-Marquardt on all corners at once,
the rejection of markers that disagree, and the pose covariance.

Functional core: ``refine_pose`` takes 3D map corners and their pixels and returns T_cam_map with its
covariance. Written here rather than with cv2.solvePnPRefineLM because that gives neither per-point
weights nor the covariance; the projection model is the mapper's (``mapper.camera.projection``), compiled in
``pose_kernel``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mapper.camera import Camera
from mapper.camera.projection import project
from mapper.detection.corners import DETECTOR_SIGMA_PX
from ramdesign.transforms import nearest_rotation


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


def point_covariance(T_cam_map: np.ndarray, cov: np.ndarray, p_map: np.ndarray) -> np.ndarray:
    """(3,3) m^2: the covariance of R p + t, map point p_map (3,) in the camera frame, from a pose covariance
    ``cov`` (6,6) over (left rotation increment dr, translation dt): d(R p + t) = -[R p]x dr + dt."""
    from ramdesign.transforms import skew

    J = np.hstack([-skew(T_cam_map[:3, :3] @ np.asarray(p_map, float)), np.eye(3)])
    return J @ cov @ J.T


def refine_pose(obj: np.ndarray, img: np.ndarray, camera: Camera, T0: np.ndarray, *,
                weights: np.ndarray | None = None, delta_px: float = 1.0, iterations: int = 20,
                tol: float = 1e-7) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Huber-weighted LM from T0, compiled (``pose_kernel``). obj (n,3) map points (m), img (n,2) px;
    weights (n,) relative (about 1 for a typical point: the Huber threshold ``delta_px`` applies to the
    residual scaled by the weight's square root). Returns (T_cam_map, J^T W J (6,6) at the solution,
    residuals (n,2) px). Steps under ``tol`` (0.1 um, 1e-7 rad: far below any noise) stop it."""
    from estimator.pose_kernel import pose_kernel

    T = T0.copy()
    T[:3, :3] = nearest_rotation(T[:3, :3])     # updates multiply R by rotations: start it on SO(3)
    w = np.ones(len(obj)) if weights is None else np.ascontiguousarray(weights, float)
    R, t, A, r = pose_kernel(np.ascontiguousarray(obj, float), np.ascontiguousarray(img, float), w, camera.K,
                             camera.dist14, T[:3, :3].copy(), T[:3, 3].copy(), float(delta_px), int(iterations),
                             float(tol))
    T[:3, :3], T[:3, 3] = R, t
    return T, A, r


def refine_pose_gls(obj: np.ndarray, img: np.ndarray, camera: Camera, T0: np.ndarray, Wb: np.ndarray, *,
                    iterations: int = 10, tol: float = 1e-7) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Weighted least squares from T0 with each marker's corners correlated, compiled (``pose_kernel``): obj
    (4M,3) map points (m), img (4M,2) px, four a marker in corner order; Wb (M,8,8) each marker's weight,
    its corners' inverse covariance (relative). Returns (T_cam_map, J^T W J (6,6), residuals (4M,2) px, the
    weighted sum of squares)."""
    from estimator.pose_kernel import gls_kernel

    T = np.array(T0, float)
    R, t, A, r, chi = gls_kernel(np.ascontiguousarray(obj, float), np.ascontiguousarray(img, float),
                                 np.ascontiguousarray(Wb, float), camera.K, camera.dist14, T[:3, :3].copy(),
                                 T[:3, 3].copy(), int(iterations), float(tol))
    T[:3, :3], T[:3, 3] = R, t
    return T, A, r, float(chi)


def block_weights(corner_cov: np.ndarray, w: np.ndarray) -> np.ndarray:
    """(n,8,8) each marker's weight for ``refine_pose_gls``: its ``marker_weights`` weight w (n,) spread over
    its eight corner coordinates by their joint covariance (n,8,8) px^2, w (tr C / 8) C^-1 (w I when C is
    independent and isotropic, as ``marker_weights`` takes it); a marker without one (zero or NaN:
    unrefined) keeps its independent corners, w I.

    Why the joint covariance: a marker's four corners come from one homography fit, so their errors are
    correlated. On the webcam orbit the spread of a marker's size (the mean of its corners' outward errors)
    is 0.62 of what four independent corners would give, and that of its turn 1.42: weighting the corners as
    independent overstates how little a marker says about its distance and understates its turn."""
    C = np.asarray(corner_cov, float)
    out = w[:, None, None] * np.eye(8)
    known = _known(C)
    tr = np.trace(C[known], axis1=1, axis2=2)
    out[known] = (w[known] * tr / 8.0)[:, None, None] * np.linalg.inv(C[known])
    return out


def _known(C: np.ndarray) -> np.ndarray:
    """(n,) which of the corner covariances C (n,8,8) a refiner measured (not zero, not NaN: unrefined)."""
    return np.isfinite(C).all(axis=(1, 2)) & (np.trace(C, axis1=1, axis2=2) > 0)


# chi^2 of a marker's eight corner residuals under its own joint covariance beyond which it is left out of a
# pose of four or more markers: 1 in 5000 for an unbiased marker (8 degrees of freedom). Chosen on 17 station
# videos with the true map (the benchmark's stations and the ablation's scene through six profiles each,
# five held-out cameras) against 20 and 45: mean worst station 0.146 -> 0.110 mm on the benchmark's stations
# and the held-out cameras, 0.082 -> 0.075 mm on the ablation's scene (20: 0.104 and 0.071, but medians up on
# the ablation's scene), held-out seed 38's 0.252 -> 0.169 mm (its station 4's marker 6 biased by 0.085 px,
# four times the others and three times its own sigma).
CONSISTENCY_CHI2 = 30.0


def marker_chi2(r: np.ndarray, C: np.ndarray) -> np.ndarray:
    """(M,) each marker's residuals r (4M,2) px (four corners a marker, in order) under its corners' joint
    covariance C (M,8,8) px^2; a marker without one (zero or NaN: unrefined) at the detector's noise."""
    res = np.reshape(r, (-1, 8))
    C = np.array(C, float)
    C[~_known(C)] = DETECTOR_SIGMA_PX ** 2 * np.eye(8)
    return np.einsum("mi,mi->m", res, np.linalg.solve(C, res[..., None])[..., 0])


def marker_weights(sigma_px: np.ndarray | None, n: int) -> np.ndarray:
    """(n,) relative weights 1/sigma^2 of n markers, 1 at the median sigma (all 1 without sigmas); an
    unknown sigma (NaN) counts as the detector's (``corners.DETECTOR_SIGMA_PX``)."""
    if sigma_px is None or not np.isfinite(sigma_px).any():
        return np.ones(n)
    s = np.where(np.isfinite(sigma_px) & (sigma_px > 0), sigma_px, DETECTOR_SIGMA_PX)
    s = np.maximum(s, 0.005)
    ref = float(np.median(s))
    return (ref / s) ** 2


def _per_marker_rms(r: np.ndarray, mids: list[int]) -> dict[int, float]:
    """Each marker's RMS reprojection residual, px; r holds four rows per marker in ``mids`` order."""
    rms = np.sqrt(np.mean(np.sum(np.reshape(r, (-1, 4, 2)) ** 2, axis=2), axis=1))
    return dict(zip(mids, rms.tolist()))


def _reproject(T: np.ndarray, obj: np.ndarray, camera: Camera) -> np.ndarray:
    return project(obj @ T[:3, :3].T + T[:3, 3], camera.K, camera.dist14)


def estimate_pose(ids: np.ndarray, corners: np.ndarray, map_corners: dict[int, np.ndarray], camera: Camera,
                  T_prev: np.ndarray | None = None, *, sigma_px: np.ndarray | None = None, reject_px: float = 0.15,
                  sigma_floor_px: float = 0.02, corner_cov: np.ndarray | None = None) -> PoseEstimate | None:
    """Pose from every mapped marker in view; markers whose own RMS stands out are dropped and the pose
    solved again (a "blinking" marker, a misdetection, a marker half hidden), one at a time while more than
    two remain. None when no marker of the map is seen.

    sigma_px (n,): each marker's corner standard deviation (the refiner's; NaN: a detector's corners among
    refined ones, ``corners.DETECTOR_SIGMA_PX``). Markers weigh
    by 1/sigma^2, so a small or oblique marker, which comes and goes between frames, moves the pose little.
    corner_cov (n,8,8) px^2: each marker's corners' joint covariance (the refiner's ``corner_cov``); with
    it the pose is finished by weighted least squares with each marker's corners correlated
    (``block_weights``) and its covariance is that fit's."""
    import cv2

    use = [i for i, m in enumerate(ids) if int(m) in map_corners]
    if not use:
        return None
    mids = [int(ids[i]) for i in use]
    obj = np.vstack([map_corners[m] for m in mids])
    img = np.vstack([corners[i] for i in use]).astype(float)
    wts = np.repeat(marker_weights(None if sigma_px is None else np.asarray(sigma_px, float)[use], len(use)), 4)
    Cb = None if corner_cov is None else np.asarray(corner_cov, float)[use]
    Wb = None if Cb is None else block_weights(Cb, wts[::4])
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

    def leave_out(k: int):
        """Marker k (of ``mids``) out of the fit's arrays."""
        nonlocal obj, img, wts, Wb, Cb
        rejected.append(mids.pop(k))
        rows = slice(4 * k, 4 * k + 4)
        obj, img, wts = np.delete(obj, rows, axis=0), np.delete(img, rows, axis=0), np.delete(wts, rows)
        Wb = None if Wb is None else np.delete(Wb, k, axis=0)
        Cb = None if Cb is None else np.delete(Cb, k, axis=0)

    T, A, r = refine_pose(obj, img, camera, T0, weights=wts)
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
                fit = refine_pose(obj[keep], img[keep], camera, T, weights=wts[keep])
                rest = _per_marker_rms(fit[2], [x for x in mids if x != m])
                own = float(np.sqrt(np.mean(np.sum((_reproject(fit[0], obj[~keep], camera) - img[~keep]) ** 2,
                                                   axis=1))))
                spread = max(rest.values())
                if own > max(reject_px, 3.0 * float(np.median(list(rest.values())))) and spread < best:
                    best, drop, refit = spread, m, fit
            if drop is None or best >= per[worst]:
                break
        leave_out(mids.index(drop))
        T, A, r = refit if refit is not None else refine_pose(obj, img, camera, T, weights=wts)
    if Wb is not None:
        T, A, r, chi = refine_pose_gls(obj, img, camera, T, Wb)
        # a marker its own corner covariance cannot explain (chi^2 of 8 over CONSISTENCY_CHI2) is biased by
        # something the pose cannot model; dropped one at a time while more than three remain
        while len(mids) > 3:
            chi_m = marker_chi2(r, Cb)
            k = int(np.argmax(chi_m))
            if chi_m[k] <= CONSISTENCY_CHI2:
                break
            leave_out(k)
            T, A, r, chi = refine_pose_gls(obj, img, camera, T, Wb)
        per = _per_marker_rms(r, mids)
    else:
        chi = float(np.sum(wts[:, None] * r * r))
    n_res = r.size
    s2 = max(chi / max(n_res - 6, 1), sigma_floor_px ** 2)
    cov = np.linalg.pinv(A) * s2
    rms = float(np.sqrt(np.mean(np.sum(r * r, axis=1))))
    return PoseEstimate(T, cov, rms, per, tuple(mids), tuple(rejected))
