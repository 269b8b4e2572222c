"""From detections to a marker map: frame selection, initial pose graph, bundle adjustment with outlier
rejection, and honest corner uncertainties. The command-line side is ``map_cmd.py``."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Literal, get_args

import numpy as np

from ramdesign.errors import UserError
from ramdesign.geometry import marker_corners_local
from ramdesign.markermap import MarkerMap
from ramdesign.transforms import skew, transform_points

from mapper.solve import bundle
from mapper.camera import Camera
from mapper.detection.corners import DETECTOR_SIGMA_PX
from mapper.detection.detect import FrameDetections
from mapper.solve.pose_graph import build_initial_map, frame_pose, ippe_views


Covariance = Literal["views", "cluster", "model"]


@dataclass(frozen=True)
class MapperConfig:
    marker_m: float
    refine_intrinsics: bool = False
    use_refined_corners: bool = True     # False: OpenCV's sub-pixel corners for every marker (the baseline)
    use_unrefined: bool = True           # markers the refiner left out take part with the detector's corners,
                                         # weighted by the detector's noise (corners.DETECTOR_SIGMA_PX)
    dedupe_px: float = 1.0               # skip a frame whose markers moved less than this since the last kept
    outlier_sigmas: float = 6.0
    min_outlier_px: float = 0.25
    covariance: Covariance = "views"     # "views", "cluster" (sandwich) or "model" (inverse Hessian)
    clusters: int = 20
    view_bin_deg: float = 20.0

    def __post_init__(self):
        if self.covariance not in get_args(Covariance):
            raise ValueError(f"covariance must be one of {', '.join(get_args(Covariance))}, got {self.covariance!r}")
        if not (self.marker_m > 0):
            raise ValueError(f"marker_m must be a positive size in meters, got {self.marker_m!r}")


@dataclass
class MapResult:
    """The measured map (T_map_marker per id, meters) and what the user should know about it."""

    poses: dict[int, np.ndarray]
    root: int
    camera: Camera
    frames_used: list[int]
    frames_read: int
    n_observations: int
    rejected: list[tuple[int, int, float]]            # (frame, marker, rms px)
    marker_rms_px: dict[int, float]
    marker_obs: dict[int, int]
    corner_cov_m2: dict[int, np.ndarray]              # marker id -> (4,3,3), gauge-free
    sigma_px: float
    iterations: int
    residuals_px: np.ndarray                          # (n,) corner residual norms of the inliers
    covisible: dict[tuple[int, int], int] = field(default_factory=dict)
    timings_s: dict[str, float] = field(default_factory=dict)
    frame_poses: dict[int, np.ndarray] = field(default_factory=dict)

    def marker_map(self, dictionary_name: str, marker_m: float) -> MarkerMap:
        local = marker_corners_local(marker_m)
        return MarkerMap(dictionary_name, {m: transform_points(T, local) for m, T in self.poses.items()})

    def corner_sigma_mm(self) -> dict[int, float]:
        """Per marker: RMS over its corners and axes of the 1-sigma corner uncertainty, mm."""
        return {m: float(np.sqrt(np.mean([np.trace(c) / 3.0 for c in cov])) * 1000.0)
                for m, cov in self.corner_cov_m2.items()}


def select_frames(dets: list[FrameDetections], cfg: MapperConfig):
    """(frame, ids, corners, sigma_px) of the frames with at least two usable markers, near-duplicates (a
    static camera) skipped."""
    kept = []
    last = None
    for d in dets:
        ids, c, s = d.usable(unrefined=cfg.use_unrefined, opencv=not cfg.use_refined_corners)
        if len(ids) < 2:
            continue
        if last is not None and set(ids.tolist()) == set(last[0].tolist()):
            a = {int(i): x for i, x in zip(last[0], last[1])}
            move = max(np.max(np.linalg.norm(x - a[int(i)], axis=1)) for i, x in zip(ids, c))
            if move < cfg.dedupe_px:
                continue
        kept.append((d.frame, ids, c, s))
        last = (ids, c)
    return kept


def build_map(dets: list[FrameDetections], camera: Camera, cfg: MapperConfig, *, progress=None) -> MapResult:
    t0 = time.perf_counter()
    frames = select_frames(dets, cfg)
    if not frames:
        raise UserError("no frame shows two markers: record the target so that at least two markers are seen "
                        "together in many frames")
    views = []
    for f, ids, c, _ in frames:
        views += ippe_views(camera, f, ids, c, cfg.marker_m)
    marker_ids = sorted({v.marker for v in views})
    root, poses, edges = build_initial_map(views, marker_ids, camera, cfg.marker_m)
    t_init = time.perf_counter()

    # frame poses; the problem's arrays
    m_index = {m: i for i, m in enumerate(marker_ids)}
    R_f, t_f, obs_f, obs_m, uv, sig, used = [], [], [], [], [], [], []
    for f, ids, c, s in frames:
        T = frame_pose(camera, ids, c, poses, cfg.marker_m)
        if T is None:
            continue
        k = len(used)
        used.append(f)
        R_f.append(T[:3, :3])
        t_f.append(T[:3, 3])
        for mid, cc, ss in zip(ids, c, s):
            if int(mid) in m_index:
                obs_f.append(k)
                obs_m.append(m_index[int(mid)])
                uv.append(cc)
                sig.append(ss)
    weight = observation_weights(np.array(sig, float))
    P = bundle.Problem(np.array(obs_f), np.array(obs_m), np.array(uv, float), marker_corners_local(cfg.marker_m),
                       np.array([poses[m][:3, :3] for m in marker_ids]), np.array([poses[m][:3, 3] for m in marker_ids]),
                       np.array(R_f), np.array(t_f), camera.K.copy(), camera.dist14.copy(), root=m_index[root],
                       refine_intrinsics=cfg.refine_intrinsics, weight=weight)
    # coarse robust solve from the initial graph, then tighter rounds with outlier rejection
    P, info = bundle.solve(P, delta_px=2.0, iterations=40, progress=progress)
    total_it = info["iterations"]
    P, info = bundle.solve(P, delta_px=0.5, iterations=40, progress=progress)
    total_it += info["iterations"]
    rejected = []
    for _ in range(3):
        r = bundle.corner_residuals(P, jacobians=False)
        norms = P.scaled_residuals(r)                                    # (O,4), typical-corner units
        act = norms[P.active]
        sigma = 1.4826 * np.median(act) / 1.1774 if act.size else 1.0   # Rayleigh median -> per-axis sigma
        obs_rms = np.sqrt(np.mean(norms ** 2, axis=1))
        thresh = max(cfg.outlier_sigmas * sigma * 1.25, cfg.min_outlier_px)
        bad = P.active & (obs_rms > thresh)
        if bad.any():
            P.active = P.active & ~bad
        P, info = bundle.solve(P, delta_px=max(3.0 * sigma, 0.02), iterations=30, progress=progress)
        total_it += info["iterations"]
        if not bad.any():
            break
    r = bundle.corner_residuals(P, jacobians=False)
    norms = np.linalg.norm(r, axis=-1)                                   # px
    obs_rms = np.sqrt(np.mean(norms ** 2, axis=1))
    for o in np.flatnonzero(~P.active):
        rejected.append((used[P.obs_f[o]], marker_ids[P.obs_m[o]], float(obs_rms[o])))
    t_ba = time.perf_counter()

    # outliers are gone: the inliers' plain residuals give the noise level (Huber weights would hide some)
    w = np.repeat(P.weight[:, None], 4, axis=1)
    cov_g, sigma2 = bundle.marker_covariance(P, w)
    if cfg.covariance == "cluster":
        # contiguous stretches of the video as clusters: neighbouring frames share their view's corner biases
        n_clusters = int(min(max(len(used) // 10, 2), cfg.clusters))
        cov_g = bundle.cluster_covariance(P, w, (np.arange(len(used)) * n_clusters) // max(len(used), 1))
    elif cfg.covariance == "views":
        scale = _view_correlation_scale(P, cfg.view_bin_deg)
        D = np.ones(cov_g.shape[0])
        others = [m for m in range(len(P.R_m)) if m != P.root]
        for k, m in enumerate(others):
            D[6 * k:6 * k + 6] = np.sqrt(scale[m])
        cov_g = cov_g * np.outer(D, D)
    corner_cov = _corner_covariances(P, cov_g, cfg.marker_m, marker_ids)
    out_poses = {}
    for i, m in enumerate(marker_ids):
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = P.R_m[i], P.t_m[i]
        out_poses[m] = T
    K = P.K
    cam_out = Camera(camera.width, camera.height, K, _dist_back(camera, P.dist)) if cfg.refine_intrinsics else camera
    mrms, mobs = {}, {}
    for i, m in enumerate(marker_ids):
        sel = P.active & (P.obs_m == i)
        mobs[m] = int(sel.sum())
        mrms[m] = float(np.sqrt(np.mean(norms[sel] ** 2))) if sel.any() else float("nan")
    cov = {}
    for f in range(len(used)):
        ms = sorted(marker_ids[j] for j in P.obs_m[(P.obs_f == f) & P.active])
        for a in range(len(ms)):
            for b in range(a + 1, len(ms)):
                cov[(ms[a], ms[b])] = cov.get((ms[a], ms[b]), 0) + 1
    fposes = {}
    for k, f in enumerate(used):
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = P.R_f[k], P.t_f[k]
        fposes[f] = T
    return MapResult(out_poses, root, cam_out, used, len(dets), int(P.active.sum()), rejected, mrms, mobs,
                     corner_cov, float(np.sqrt(sigma2 / 2.0)), total_it, norms[P.active].ravel(), cov,
                     {"init_s": t_init - t0, "bundle_s": t_ba - t_init, "covariance_s": time.perf_counter() - t_ba},
                     fposes)


def observation_weights(sigma_px: np.ndarray) -> np.ndarray:
    """(O,) relative weights 1/sigma^2 of observations with corner standard deviations ``sigma_px``, 1 at
    the median of the refined ones; floors keep a marker with an optimistic sigma from ruling the map."""
    s = np.maximum(np.where(np.isfinite(sigma_px), sigma_px, DETECTOR_SIGMA_PX), 0.01)
    refined = s < DETECTOR_SIGMA_PX
    ref = float(np.median(s[refined])) if refined.any() else float(np.median(s))
    return (ref / s) ** 2


def _view_correlation_scale(P: bundle.Problem, bin_deg: float) -> np.ndarray:
    """Per marker: observations / distinct viewing directions (bins of ``bin_deg`` in the marker frame).

    A marker's corner errors depend on how it is seen (perspective, blur, pixel phase), so frames that see it
    from the same direction repeat the same error: they count as one independent look, not many.
    """
    M = len(P.R_m)
    cam_c = -np.einsum("fji,fj->fi", P.R_f, P.t_f)                # camera centres in the map frame
    out = np.ones(M)
    for m in range(M):
        sel = P.active & (P.obs_m == m)
        if not sel.any():
            continue
        v = (cam_c[P.obs_f[sel]] - P.t_m[m]) @ P.R_m[m]            # into the marker frame
        v /= np.linalg.norm(v, axis=1, keepdims=True)
        az = np.degrees(np.arctan2(v[:, 1], v[:, 0]))
        el = np.degrees(np.arcsin(np.clip(v[:, 2], -1, 1)))
        bins = {(int(a // bin_deg), int(e // bin_deg)) for a, e in zip(az, el)}
        out[m] = sel.sum() / len(bins)
    return out


def _dist_back(camera: Camera, d14: np.ndarray) -> np.ndarray:
    n = max(len(camera.dist), 5)
    return d14[:n].copy()


def _corner_covariances(P: bundle.Problem, cov_g: np.ndarray, marker_m: float,
                        marker_ids: list[int]) -> dict[int, np.ndarray]:
    """Corner covariances after removing the gauge (a rigid motion of the whole map), so they describe
    the error left after a rigid alignment to the truth."""
    M = len(P.R_m)
    X = marker_corners_local(marker_m)
    G = cov_g.shape[0]
    corners = np.einsum("mij,kj->mki", P.R_m, X) + P.t_m[:, None, :]          # (M,4,3)
    Jc = np.zeros((M, 4, 3, G))
    others = [m for m in range(M) if m != P.root]
    for k, m in enumerate(others):
        q = corners[m] - P.t_m[m]
        Jc[m, :, :, 6 * k:6 * k + 3] = -skew(q)
        Jc[m, :, :, 6 * k + 3:6 * k + 6] = np.eye(3)
    Jc = Jc.reshape(M * 12, G)
    C = Jc @ cov_g @ Jc.T
    c0 = corners.reshape(-1, 3) - corners.reshape(-1, 3).mean(axis=0)
    Gr = np.zeros((M * 12, 6))
    for k in range(M * 4):
        Gr[3 * k:3 * k + 3, :3] = np.eye(3)
        Gr[3 * k:3 * k + 3, 3:] = -skew(c0[k])
    Pm = np.eye(M * 12) - Gr @ np.linalg.pinv(Gr)
    C = Pm @ C @ Pm.T
    blocks = C.reshape(M, 4, 3, M, 4, 3)
    return {mid: np.array([blocks[i, k, :, i, k, :] for k in range(4)]) for i, mid in enumerate(marker_ids)}
