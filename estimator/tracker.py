"""Per-frame tracking of a mapped target: the markers where the previous poses predict them (checked by their
codes) or else detected (near the predicted target first), the mapper's corner refinement, and the pose
from all markers at once."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mapper.camera import Camera
from mapper.detection import site_blur
from mapper.detection.corners import MIN_MODULE_PX, EdgeRefiner, load_kernels
from mapper.detection.detect import make_detector
from ramdesign.dictionaries import resolve_dictionary
from ramdesign.markermap import MarkerMap
from ramdesign.transforms import transform_points

from estimator.pnp import PoseEstimate, estimate_pose
from estimator.prediction import MAX_VIEW_ANGLE_DEG, MarkerGrid, codes_match, predicted_poses, view_angles_deg, visible

RETRY_EVERY = 8          # after three predictions in a row failed (hand-held jerks), try one frame in this many


@dataclass
class FrameResult:
    frame: int
    ids: np.ndarray
    corners: np.ndarray
    pose: PoseEstimate | None
    predicted: bool = False        # the markers came from the prediction, not from detection


class Tracker:
    """Holds the map, camera, detector and refiner; ``track(k, gray)`` gives the pose of frame k.

    Tracking mode, when the frames before had poses: first the markers are taken where the predicted pose
    puts them, each checked by its code (``prediction``), and detection is skipped when that gives at
    least three markers (or every marker that should be in view); else markers are searched in the image
    region where the target should be (a crop is far cheaper to search than the full frame), and the full
    frame when that finds too few. ``predict=False`` always detects.
    """

    def __init__(self, mm: MarkerMap, camera: Camera, *, refine: bool = True, roi_margin: float = 0.15,
                 predict: bool = True, tone_curve: bool = False):
        self.map = mm
        self.camera = camera
        self.dict = resolve_dictionary(mm.dictionary)
        self.det = make_detector(self.dict)
        if refine:
            load_kernels(camera, self.dict)       # while the first frames are read and detected
        self.refiner = EdgeRefiner.for_camera(camera, self.dict) if refine else None
        self.margin = roi_margin
        self.prev: np.ndarray | None = None
        self.history: list[tuple[int, np.ndarray]] = []
        self.all_corners = mm.all_corners_m()
        self.predict = predict and refine
        self.tone_curve = tone_curve      # measure the camera's tone curve and undo it (``tone_curve``)
        self._misses = 0                  # predictions that failed in a row
        self._last_rms_px = 0.0
        self.grid = MarkerGrid.of(mm, self.refiner.cells) if self.refiner is not None else None
        self._row = {int(i): r for r, i in enumerate(self.grid.ids)} if self.grid is not None else {}

    def primed(self, frames):
        """``frames`` (k, grey) unchanged, once the refiner has measured the camera's pixel-site blur (and
        with ``tone_curve`` first its tone curve) from the first of them (``site_blur.primed``; nothing to do
        without refinement)."""
        if self.refiner is None:
            return iter(frames)
        return site_blur.primed(self.refiner, frames, self.detect, tone=self.tone_curve)

    def _roi(self):
        if self.prev is None:
            return None
        p = transform_points(self.prev, self.all_corners)
        if np.any(p[:, 2] <= 0):
            return None
        uv = self.camera.project(p)
        lo, hi = uv.min(axis=0), uv.max(axis=0)
        pad = self.margin * (hi - lo) + 20
        x0, y0 = np.maximum(np.floor(lo - pad), 0).astype(int)
        x1, y1 = np.minimum(np.ceil(hi + pad), [self.camera.width, self.camera.height]).astype(int)
        if x1 - x0 < 32 or y1 - y0 < 32:
            return None
        return x0, y0, x1, y1

    def detect(self, gray: np.ndarray):
        roi = self._roi()
        found = (np.zeros(0, int), np.zeros((0, 4, 2)))
        for attempt in ((roi,) if roi is None else (roi, None)):
            if attempt is None:
                c, ids, _ = self.det.detectMarkers(gray)
                off = np.zeros(2)
            else:
                x0, y0, x1, y1 = attempt
                c, ids, _ = self.det.detectMarkers(np.ascontiguousarray(gray[y0:y1, x0:x1]))
                off = np.array([x0, y0], float)
            if ids is not None and len(ids):
                ids = ids.ravel().astype(int)
                corners = np.array([x.reshape(4, 2) for x in c], float) + off
                keep = np.array([int(i) in self.map.corners_m for i in ids])
                if keep.sum() > len(found[0]):
                    found = (ids[keep], corners[keep])
                # enough markers near the prediction: no need to search the whole frame (the target has not
                # jumped, or the crop would have cut it)
                if len(found[0]) >= 3:
                    break
        return found

    def from_prediction(self, gray: np.ndarray, T_pred: np.ndarray):
        """(ids, corners) of the markers whose codes show where ``T_pred`` puts them, or None when too few."""
        idx, uv = visible(self.grid, T_pred, self.camera, MIN_MODULE_PX)
        if len(idx) == 0:
            return None
        good = codes_match(gray, self.grid, idx, T_pred, self.camera)
        if good.sum() < min(3, len(idx)):
            return None
        return self.grid.ids[idx[good]], uv[good]

    def refine(self, gray: np.ndarray, ids: np.ndarray, corners: np.ndarray, *, predicted: bool = False):
        """(edge-refined corners, which markers refined, each marker's corner sigma px (NaN if not refined),
        its corners' joint covariance (n,8,8) px^2 (zero if not)); the refiner repeats its passes until the
        corners settle, and ``predicted`` corners are close enough to skip its coarse first pass."""
        r = self.refiner.measure(gray, ids, corners, predicted=predicted)
        return r.corners, r.ok, r.sigma_px, r.corner_cov

    def track(self, k: int, gray: np.ndarray) -> FrameResult:
        res = None
        attempt = self.predict and (self._misses < 3 or k % RETRY_EVERY == 0)
        candidates = predicted_poses(self.history, k) if attempt else []
        for T_pred in candidates:
            found = self.from_prediction(gray, T_pred)
            if found is None:
                continue
            res = self._solve(k, gray, *found, T_pred, predicted=True)
            # a fit clearly worse than the last frame's, or markers lost in refinement: detect instead
            if (res.pose is None or res.pose.rms_px > max(0.5, 3.0 * self._last_rms_px)
                    or len(res.ids) < min(3, len(found[0]))):
                res = None
            break
        if candidates:
            self._misses = 0 if res is not None else self._misses + 1
        if res is None:
            ids, corners = self.detect(gray)
            res = self._solve(k, gray, ids, corners, self.prev, predicted=False)
        self.prev = res.pose.T_cam_map if res.pose is not None else None
        if res.pose is not None:
            self.history = [*self.history[-1:], (k, res.pose.T_cam_map)]
            self._last_rms_px = res.pose.rms_px
        return res

    def _solve(self, k, gray, ids, corners, T_start, *, predicted: bool) -> FrameResult:
        if len(ids) and self.refiner is not None:
            refined, ok, sigma, ccov = self.refine(gray, ids, corners, predicted=predicted)
            if predicted or ok.sum() >= 3:
                # OpenCV's own corners are off by tenths of a pixel: they would only pull the pose away
                ids, corners, sigma, ccov = ids[ok], refined[ok], sigma[ok], ccov[ok]
            else:
                corners = np.where(ok[:, None, None], refined, corners)
        else:
            sigma, ccov = np.full(len(ids), np.nan), None
        pose = estimate_pose(ids, corners, self.map.corners_m, self.camera, T_start, sigma_px=sigma,
                             corner_cov=ccov) if len(ids) else None
        if pose is not None and pose.rms_px > 1.0 and T_start is not None:
            # the target moved away from the last pose: start afresh and keep the better solution
            fresh = estimate_pose(ids, corners, self.map.corners_m, self.camera, None, sigma_px=sigma,
                                  corner_cov=ccov)
            if fresh is not None and fresh.rms_px < pose.rms_px:
                pose = fresh
        if pose is not None and self.grid is not None and not predicted:
            # detection also finds markers at grazing views, whose refined corners are biased: leave them
            # out when three or more others remain (predicted markers were chosen by the same rule,
            # prediction.MAX_VIEW_ANGLE_DEG)
            rows = np.array([self._row.get(int(i), -1) for i in ids])
            angles = view_angles_deg(self.grid, np.maximum(rows, 0), pose.T_cam_map)
            steep = (rows >= 0) & (angles > MAX_VIEW_ANGLE_DEG)
            if steep.any() and (~steep).sum() >= 3:
                ids, corners, sigma = ids[~steep], corners[~steep], sigma[~steep]
                ccov = None if ccov is None else ccov[~steep]
                pose = estimate_pose(ids, corners, self.map.corners_m, self.camera, pose.T_cam_map,
                                     sigma_px=sigma, corner_cov=ccov) or pose
        return FrameResult(k, ids, corners, pose, predicted)
