"""From detections to a marker map: frame selection, the initial pose graph, the decision on the camera's
intrinsics (``intrinsics.py``), the weighted bundle adjustment with outlier rejection, and the corners'
uncertainty (``uncertainty.py``). The command-line side is ``map_cmd.py``."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Literal, get_args

import numpy as np

from ramdesign.errors import UserError
from ramdesign.geometry import marker_corners_local
from ramdesign.markermap import MarkerMap
from ramdesign.transforms import transform_points

from mapper.camera import Camera
from mapper.corner_information import JOINT_SIZE, isotropic_joint, isotropic_shape, joint_of_shapes
from mapper.detection.corners import DETECTOR_SIGMA_PX, detector_sigma_px
from mapper.detection.detect import FrameDetections
from mapper.solve import bundle, uncertainty
from mapper.solve.intrinsics import (HELD_OUT_GAIN, MIN_FRAMES, TEST_FRAMES_MOST, IntrinsicsDecision,
                                     held_out_rms_px, split_blocks)
from mapper.solve.pose_graph import build_initial_map, frame_pose, ippe_views


Covariance = Literal["views", "cluster", "model"]
Information = Literal["joint", "corners", "isotropic"]
Intrinsics = Literal["auto", "fixed", "refine"]


@dataclass(frozen=True)
class MapperConfig:
    marker_m: float
    intrinsics: Intrinsics = "auto"      # refine the camera: "auto" when held-out frames confirm it (intrinsics.py)
    use_refined_corners: bool = True     # False: OpenCV's sub-pixel corners for every marker (the baseline)
    use_unrefined: bool = True           # markers the refiner left out take part with the detector's corners,
                                         # weighted by the detector's noise (corners.DETECTOR_SIGMA_PX)
    dedupe_px: float = 1.0               # skip a frame whose markers moved less than this since the last kept
    outlier_sigmas: float = 6.0
    min_outlier_px: float = 0.25
    covariance: Covariance = "model"     # "model" (inverse Hessian, weighted), "views" or "cluster" (sandwich)
    clusters: int = 20
    view_bin_deg: float = 20.0
    information: Information = "joint"   # a refined marker's corners weighed by their joint 8 x 8 covariance
                                         # ("corners": each by its own 2 x 2; "isotropic": its marker's RMS)

    def __post_init__(self):
        if self.intrinsics not in get_args(Intrinsics):
            raise ValueError(f"intrinsics must be one of {', '.join(get_args(Intrinsics))}, got {self.intrinsics!r}")
        if self.information not in get_args(Information):
            raise ValueError(f"information must be one of {', '.join(get_args(Information))}, "
                             f"got {self.information!r}")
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
    intrinsics: IntrinsicsDecision | None = None
    # per marker: RMS of its residuals each scaled by its observation's weight, in px of a typical refined
    # corner (unrefined observations, whose raw residuals are ten times larger, count as what they are)
    marker_weighted_rms_px: dict[int, float] = field(default_factory=dict)
    # markers every observation of which was rejected as an outlier: id -> its observations, none of them in the map
    left_out: dict[int, int] = field(default_factory=dict)
    # per marker: its observations whose corners were refined; a marker with none rests on a detector's corners,
    # which at the grazing views where that happens put it millimetres off (1.9-30 mm on the simulated orbits'
    # halves and quarters, every such marker; within 1.2 mm with one refined view or more: docs/benchmarks.md)
    marker_refined_obs: dict[int, int] = field(default_factory=dict)

    def marker_map(self, dictionary_name: str, marker_m: float) -> MarkerMap:
        local = marker_corners_local(marker_m)
        return MarkerMap(dictionary_name, {m: transform_points(T, local) for m, T in self.poses.items()})

    def corner_sigma_mm(self) -> dict[int, float]:
        """Per marker: RMS over its corners and axes of the 1-sigma corner uncertainty, mm."""
        return {m: float(np.sqrt(np.mean([np.trace(c) / 3.0 for c in cov])) * 1000.0)
                for m, cov in self.corner_cov_m2.items()}


def select_frames(dets: list[FrameDetections], cfg: MapperConfig):
    """(frame, ids, corners, sigma_px, shape, joint) of the frames with at least two usable markers
    (``FrameDetections.usable``; the shapes as ``cfg.information`` asks), near-duplicates (a static camera)
    skipped."""
    kept = []
    last = None
    for d in dets:
        ids, c, s, shape, joint = d.usable(unrefined=cfg.use_unrefined, opencv=not cfg.use_refined_corners)
        if len(ids) < 2:
            continue
        if last is not None and set(ids.tolist()) == set(last[0].tolist()):
            a = {int(i): x for i, x in zip(last[0], last[1])}
            move = max(np.max(np.linalg.norm(x - a[int(i)], axis=1)) for i, x in zip(ids, c))
            if move < cfg.dedupe_px:
                continue
        if cfg.information == "isotropic":
            shape, joint = isotropic_shape(len(ids)), isotropic_joint(len(ids))
        elif cfg.information == "corners":
            joint = joint_of_shapes(shape)
        kept.append((d.frame, ids, c, s, shape, joint))
        last = (ids, c)
    return kept


INIT_FRAMES_MOST = 500       # frames the initial map is built from, at most: it only has to start the bundle
                             # adjustment (the 2000-frame orbit's map is the same to 1e-13 mm from 500 as from all
                             # 1855, and its initial map takes 0.15 s instead of 0.48 s); at 10000 frames the
                             # marker views of 2000 were 30 MiB


def initial_frames(frames: list, most: int = INIT_FRAMES_MOST) -> list:
    """The frames to build the initial map from: all of them up to ``most``, else ``most`` spread evenly and
    every frame that shows a pair of markers those do not, so the map's graph keeps all its edges."""
    if len(frames) <= most:
        return frames
    even = set(np.linspace(0, len(frames) - 1, most).round().astype(int).tolist())
    pairs: set[tuple[int, int]] = set()
    out = []
    for k, fr in enumerate(frames):
        ids = sorted(int(i) for i in fr[1])
        new = {(a, b) for n, a in enumerate(ids) for b in ids[n + 1:]} - pairs
        if k in even or new:
            out.append(fr)
            pairs |= new
    return out


def build_map(dets: list[FrameDetections], camera: Camera, cfg: MapperConfig, *, progress=None) -> MapResult:
    t0 = time.perf_counter()
    frames = select_frames(dets, cfg)
    if not frames:
        raise UserError("no frame shows two markers: record the target so that at least two markers are seen "
                        "together in many frames")
    views = []
    for f, ids, c, *_ in initial_frames(frames):
        views += ippe_views(camera, f, ids, c, cfg.marker_m)
    marker_ids = sorted({v.marker for v in views})
    root, poses, edges = build_initial_map(views, marker_ids, camera, cfg.marker_m)
    del views, edges          # not needed past the initial map
    t_init = time.perf_counter()

    # each frame's pose from the initial map, once: the intrinsics test's two fits and the map's start there
    starts = {f: frame_pose(camera, ids, c, poses, cfg.marker_m) for f, ids, c, *_ in frames}

    def solve(refine: bool):
        t = time.perf_counter()
        P, used = _problem(frames, camera, poses, marker_ids, root, cfg, refine, starts)
        P, iterations = _robust_solve(P, cfg, progress)
        return P, used, iterations, time.perf_counter() - t

    # when the held-out test decides, the map with the camera as calibrated is solved on a second thread
    # meanwhile and kept unless the test chooses to refine (the solves share nothing they write, and the
    # kernels release the GIL, so the result is the same as in series)
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(1, thread_name_prefix="bundle") as pool:
        fixed = pool.submit(solve, False) if cfg.intrinsics == "auto" and len(frames) >= MIN_FRAMES else None
        decision = _decide_intrinsics(frames, camera, poses, marker_ids, root, cfg, starts)
        t_decide = time.perf_counter()
        P, used, total_it, t_solve = (fixed.result() if fixed is not None and not decision.refine
                                      else solve(decision.refine))
    r = bundle.corner_residuals(P, jacobians=False)
    norms = np.linalg.norm(r, axis=-1)                                   # px
    obs_rms = np.sqrt(np.mean(norms ** 2, axis=1))
    rejected = [(used[P.obs_f[o]], marker_ids[P.obs_m[o]], float(obs_rms[o])) for o in np.flatnonzero(~P.active)]
    t_ba = time.perf_counter()

    cov_g, sigma2 = uncertainty.global_covariance(P, cfg.covariance, clusters=cfg.clusters,
                                                  view_bin_deg=cfg.view_bin_deg)
    corner_cov = uncertainty.corner_covariances(P, cov_g, cfg.marker_m, marker_ids)
    # a marker whose every observation was rejected has nothing to say where it is: its pose is still the initial
    # map's and its covariance that of no data, so it leaves the map (it was written with both, 4 mm off where it
    # reported 0.004 mm, on a quarter of the phone's orbit)
    seen = np.bincount(P.obs_m[P.active], minlength=len(marker_ids))
    left_out = {m: int(np.sum(P.obs_m == i)) for i, m in enumerate(marker_ids) if seen[i] == 0}
    for m in left_out:
        del corner_cov[m]
    out_poses = {m: _T(P.R_m[i], P.t_m[i]) for i, m in enumerate(marker_ids) if m not in left_out}
    cam_out = Camera(camera.width, camera.height, P.K, _dist_back(camera, P.dist)) if decision.refine else camera
    mrms, mobs, mwrms = {}, {}, {}
    scaled = P.scaled_residuals(r)
    for i, m in enumerate(marker_ids):
        if m in left_out:
            continue
        sel = P.active & (P.obs_m == i)
        mobs[m] = int(sel.sum())
        mrms[m] = float(np.sqrt(np.mean(norms[sel] ** 2))) if sel.any() else float("nan")
        mwrms[m] = float(np.sqrt(np.mean(scaled[sel] ** 2))) if sel.any() else float("nan")
    in_use = set(used)
    nref = {m: 0 for m in out_poses}
    for f, ids, _, sig, *_ in frames:
        if f in in_use:
            for m in ids[np.asarray(sig) < DETECTOR_SIGMA_PX]:
                if int(m) in nref:
                    nref[int(m)] += 1
    if any(nref.values()):      # else the residual scale is the detector's corners' own (--no-refine): as it is
        _detector_noise(corner_cov, [m for m, n in nref.items() if n == 0], dets, in_use)
    cov = {}
    for f in range(len(used)):
        ms = sorted(marker_ids[j] for j in P.obs_m[(P.obs_f == f) & P.active])
        for a in range(len(ms)):
            for b in range(a + 1, len(ms)):
                cov[(ms[a], ms[b])] = cov.get((ms[a], ms[b]), 0) + 1
    fposes = {f: _T(P.R_f[k], P.t_f[k]) for k, f in enumerate(used)}
    # the test and the kept solve may overlap (above): each is its own duration, "solve_s" the two together
    timings = {"init_s": t_init - t0, "intrinsics_test_s": t_decide - t_init, "bundle_s": t_solve,
               "solve_s": t_ba - t_init, "covariance_s": time.perf_counter() - t_ba}
    return MapResult(out_poses, root, cam_out, used, len(dets), int(P.active.sum()), rejected, mrms, mobs,
                     corner_cov, float(np.sqrt(sigma2 / 2.0)), total_it, norms[P.active].ravel(), cov, timings,
                     fposes, decision, mwrms, left_out, nref)


def _detector_noise(corner_cov: dict[int, np.ndarray], markers: list[int], dets: list[FrameDetections],
                    frames: set[int]) -> None:
    """The covariance of each of ``markers`` (none of its observations refined) scaled from the weight its
    detector's corners were solved with (DETECTOR_SIGMA_PX) to their noise (``corners.detector_sigma_px``), in
    place: such a marker's pose rests on those corners alone, so its covariance scales with their variance. Only
    where other markers were refined: the covariance is scaled by the residuals' variance, which the refined
    observations set; a map of detector's corners alone (``--no-refine``) has theirs in it already.

    Why not solve with that noise: it is a weight too, and with it (a first version of it, by the refiner's
    reason, 0.45-2.4 px for the unrefined observations of the 12 orbits of docs/benchmarks.md) their residuals no
    longer inflated the map's residual scale, by which every marker's covariance is scaled: 0.0158-0.0179
    against 0.0188-0.0207 px, and 92.3 % of the orbits' corners within 2 sigma instead of 95.2 %, with the maps
    as close to the truth (the phone's 0.0064 -> 0.0047 mm, the others within 0.0003 mm). For a marker resting
    on them alone, the 0.3 px said 0.37 mm where it was 7.3 mm off (the webcam's half orbit, marker 7, seen once
    at 84 degrees); the noise says 2.87 mm. The OpenCV tutorial photos' six never-refined markers are 0.5-1.2 mm
    off the printed board and report 0.70-1.12 mm."""
    if not markers:
        return
    ratio: dict[int, list[float]] = {m: [] for m in markers}
    for d in dets:
        hit = np.isin(d.ids, markers)
        if d.frame in frames and hit.any():
            for m, s in zip(d.ids[hit], detector_sigma_px(d.corners[hit])):
                ratio[int(m)].append((s / DETECTOR_SIGMA_PX) ** 2)
    for m, r in ratio.items():
        if r:
            corner_cov[m] = corner_cov[m] * float(np.mean(r))


def _T(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


def _problem(frames, camera: Camera, poses: dict[int, np.ndarray], marker_ids: list[int], root: int,
             cfg: MapperConfig, refine_intrinsics: bool,
             starts: dict[int, np.ndarray | None]) -> tuple[bundle.Problem, list[int]]:
    """The bundle adjustment over ``frames`` (``select_frames``') from the initial marker poses,
    each frame starting from its pose in ``starts`` (``frame_pose`` from them; None: left out); returns it
    and the frames it holds."""
    m_index = {m: i for i, m in enumerate(marker_ids)}
    R_f, t_f, obs_f, obs_m, uv, sig, shape, joint, used = [], [], [], [], [], [], [], [], []
    for f, ids, c, s, sh, jo in frames:
        T = starts[f]
        if T is None:
            continue
        k = len(used)
        used.append(f)
        R_f.append(T[:3, :3])
        t_f.append(T[:3, 3])
        for mid, cc, ss, hh, jj in zip(ids, c, s, sh, jo):
            if int(mid) in m_index:
                obs_f.append(k)
                obs_m.append(m_index[int(mid)])
                uv.append(cc)
                sig.append(ss)
                shape.append(hh)
                joint.append(jj)
    P = bundle.Problem(np.array(obs_f, int), np.array(obs_m, int), np.array(uv, float).reshape(-1, 4, 2),
                       marker_corners_local(cfg.marker_m), np.array([poses[m][:3, :3] for m in marker_ids]),
                       np.array([poses[m][:3, 3] for m in marker_ids]), np.array(R_f).reshape(-1, 3, 3),
                       np.array(t_f).reshape(-1, 3), camera.K.copy(), camera.dist14.copy(), root=m_index[root],
                       refine_intrinsics=refine_intrinsics, weight=observation_weights(np.array(sig, float)),
                       shape=np.array(shape, float).reshape(-1, 4, 3),
                       joint=np.array(joint, np.float32).reshape(-1, JOINT_SIZE))
    return P, used


def _robust_solve(P: bundle.Problem, cfg: MapperConfig, progress=None) -> tuple[bundle.Problem, int]:
    """A coarse robust solve from the initial graph, then tighter rounds with outlier rejection; returns the
    problem and the iterations taken."""
    P, info = bundle.solve(P, delta_px=2.0, iterations=40, progress=progress)
    total_it = info["iterations"]
    P, info = bundle.solve(P, delta_px=0.5, iterations=40, progress=progress)
    total_it += info["iterations"]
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
    return P, total_it


def _decide_intrinsics(frames, camera: Camera, poses, marker_ids, root, cfg: MapperConfig,
                       starts: dict[int, np.ndarray | None]) -> IntrinsicsDecision:
    """``cfg.intrinsics`` as asked, or for "auto" by held-out frames (``intrinsics``); starts as in
    ``_problem``."""
    if cfg.intrinsics != "auto":
        return IntrinsicsDecision(cfg.intrinsics == "refine", cfg.intrinsics)
    if len(frames) < MIN_FRAMES:
        return IntrinsicsDecision(False, "auto")
    train_idx, test_idx = split_blocks(len(frames), most=TEST_FRAMES_MOST)
    train = [frames[i] for i in train_idx]
    # the held-out frames are posed by unweighted PnP: only their refined markers, or a detector's corners would
    # set the pose and hide what the camera does
    test = []
    for f, ids, c, s, *_ in (frames[i] for i in test_idx):
        keep = np.isfinite(s) & (np.asarray(s, float) < DETECTOR_SIGMA_PX)
        test.append((f, ids[keep], c[keep], observation_weights(np.asarray(s, float)[keep])))
    scores = {}
    for refine in (False, True):
        P, _ = _problem(train, camera, poses, marker_ids, root, cfg, refine, starts)
        P, _ = _robust_solve(P, cfg)
        cam = Camera(camera.width, camera.height, P.K, _dist_back(camera, P.dist)) if refine else camera
        scores[refine] = held_out_rms_px(test, {m: _T(P.R_m[i], P.t_m[i]) for i, m in enumerate(marker_ids)}, cam,
                                         cfg.marker_m)
    better = np.isfinite(scores[True]) and scores[True] < (1.0 - HELD_OUT_GAIN) * scores[False]
    return IntrinsicsDecision(bool(better), "auto", scores[False], scores[True], len(train), len(test))


def observation_weights(sigma_px: np.ndarray) -> np.ndarray:
    """(O,) relative weights 1/sigma^2 of observations with corner standard deviations ``sigma_px``, 1 at
    the median of the refined ones; floors keep a marker with an optimistic sigma from ruling the map."""
    s = np.maximum(np.where(np.isfinite(sigma_px), sigma_px, DETECTOR_SIGMA_PX), 0.01)
    if s.size == 0:                  # a held-out frame with no refined marker (OpenCV's corners alone)
        return s
    refined = s < DETECTOR_SIGMA_PX
    ref = float(np.median(s[refined])) if refined.any() else float(np.median(s))
    return (ref / s) ** 2


def _dist_back(camera: Camera, d14: np.ndarray) -> np.ndarray:
    n = max(len(camera.dist), 5)
    return d14[:n].copy()
