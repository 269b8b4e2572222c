"""Per-frame tracking of a mapped target: detection (near the predicted target first), the mapper's corner
refinement, and the pose from all markers at once."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mapper.camera import Camera
from mapper.corners import EdgeRefiner
from mapper.detect import make_detector
from ramdesign.dictionaries import resolve_dictionary
from ramdesign.markermap import MarkerMap
from ramdesign.transforms import transform_points

from .pnp import PoseEstimate, estimate_pose


@dataclass
class FrameResult:
    frame: int
    ids: np.ndarray
    corners: np.ndarray
    pose: PoseEstimate | None


class Tracker:
    """Holds the map, camera, detector and refiner; ``track(k, gray)`` gives the pose of frame k.

    Tracking mode: when the previous frame had a pose, markers are first searched in the image region where
    the target should be now (a crop is far cheaper to search than the full frame); the full frame is
    searched when that finds nothing.
    """

    def __init__(self, mm: MarkerMap, camera: Camera, *, refine: bool = True, roi_margin: float = 0.15):
        self.map = mm
        self.camera = camera
        self.dict = resolve_dictionary(mm.dictionary)
        self.det = make_detector(self.dict)
        self.refiner = EdgeRefiner.for_camera(camera, self.dict) if refine else None
        self.margin = roi_margin
        self.prev: np.ndarray | None = None
        self.all_corners = mm.all_corners_m()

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

    def track(self, k: int, gray: np.ndarray) -> FrameResult:
        ids, corners = self.detect(gray)
        if len(ids) and self.refiner is not None:
            refined, ok = self.refiner.refine(gray, ids, corners)
            if ok.sum() >= 3:
                # OpenCV's own corners are off by tenths of a pixel: they would only pull the pose away
                ids, corners = ids[ok], refined[ok]
            else:
                corners = np.where(ok[:, None, None], refined, corners)
        pose = estimate_pose(ids, corners, self.map.corners_m, self.camera, self.prev) if len(ids) else None
        if pose is not None and pose.rms_px > 1.0 and self.prev is not None:
            # the target moved away from the last pose: start afresh and keep the better solution
            fresh = estimate_pose(ids, corners, self.map.corners_m, self.camera, None)
            if fresh is not None and fresh.rms_px < pose.rms_px:
                pose = fresh
        self.prev = pose.T_cam_map if pose is not None else None
        return FrameResult(k, ids, corners, pose)
