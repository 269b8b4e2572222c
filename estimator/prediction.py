"""Tracking by prediction: where the map's markers should be in this frame, and whether the image shows each
marker's own code there.

Why: a target that moves little between frames (a robot at a station, a slow pass) is where it was, and
ArUco's detection (thresholding, contours, decoding the whole crop) is then the largest cost of a frame.
Instead the corners are predicted from the previous poses, each predicted marker is checked by sampling
the image at its cell centres against the code it must show (a wrong prediction puts samples on the wrong
cells: a quarter-module shift already breaks many of them), and the checked corners go to the same edge
refinement as detected ones (the check itself: ``mapper.detection.codes``). Anything short of a clean check
sends the frame to detection.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mapper.camera import Camera
from mapper.detection.codes import cell_samples, codes_match_px, inside_image
from ramdesign.markermap import MarkerMap
from ramdesign.transforms import invert_T, nearest_rotation

# Markers seen further than this off their normal are neither predicted nor kept in a pose that has three
# others. 60 degrees until the pose weighed each marker's corners by their joint covariance: with it the
# oblique markers' information is worth having. Stations tracked with the true map, 60 -> 80 degrees (75 and
# 90 the same), worst station barycentre: the ablation scene webcam 0.158 -> 0.100, phone 0.369 -> 0.074,
# filmic 0.146 -> 0.056 mm; bench_estimate's stations webcam 0.130 -> 0.081, random 22 0.298 -> 0.192 mm,
# random 21 0.146 -> 0.158 mm the one loss; medians and rotations lower (docs/benchmarks.md).
MAX_VIEW_ANGLE_DEG = 80


@dataclass(frozen=True)
class MarkerGrid:
    """Per map marker: its outward normal and centre (map frame, m) and the 3D centres of its cells with
    the colour each must have. Computed once per map."""

    ids: np.ndarray               # (n,)
    normals: np.ndarray           # (n,3)
    centres: np.ndarray           # (n,3)
    corners: np.ndarray           # (n,4,3)
    cell_points: np.ndarray       # (n, 4*m*m, 3): four sample points per cell
    black: np.ndarray             # (n, 4*m*m) bool: the colour each sample must see

    @classmethod
    def of(cls, mm: MarkerMap, cells_of) -> "MarkerGrid":
        """cells_of(id) -> (m,m) bool, True for black; row 0 along the TL-TR edge."""
        ids = np.array(mm.ids, int)
        corners = np.stack([mm.corners_m[i] for i in mm.ids])
        tl, tr, bl = corners[:, 0], corners[:, 1], corners[:, 3]
        n = np.cross(bl - tl, tr - tl)                     # out of the marker, towards a camera that sees it
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        cells = np.stack([cells_of(int(i)) for i in ids])             # (n,m,m)
        s, t, r, c = cell_samples(cells.shape[1])
        pts = (tl[:, None] + s[None, :, None] * (tr - tl)[:, None] + t[None, :, None] * (bl - tl)[:, None])
        black = cells[:, r, c]
        return cls(ids, n, corners.mean(axis=1), corners, pts, black)


def predicted_poses(history: list[tuple[int, np.ndarray]], k: int) -> list[np.ndarray]:
    """Candidates for T_cam_map at frame k, best first: constant velocity from the two frames before (when
    consecutive), then the last pose as it was (the motion just stopped, or the last step was a jump);
    empty without a pose at frame k-1."""
    if not history or history[-1][0] != k - 1:
        return []
    T1 = history[-1][1]
    if len(history) >= 2 and history[-2][0] == k - 2:
        T = (T1 @ invert_T(history[-2][1])) @ T1
        # products drift off SO(3) by rounding, and feeding predictions back would let that grow frame by
        # frame (the pose refinement only turns R, it cannot undo a scale in it)
        T[:3, :3] = nearest_rotation(T[:3, :3])
        return [T, T1]
    return [T1]


def view_angles_deg(grid: MarkerGrid, idx: np.ndarray, T_cam_map: np.ndarray) -> np.ndarray:
    """Angle between each marker's normal and its line of sight to the camera."""
    R, t = T_cam_map[:3, :3], T_cam_map[:3, 3]
    c = grid.centres[idx] @ R.T + t
    n = grid.normals[idx] @ R.T
    return np.degrees(np.arccos(np.clip(-np.sum(n * c, axis=1) / np.linalg.norm(c, axis=1), -1.0, 1.0)))


def visible(grid: MarkerGrid, T_cam_map: np.ndarray, camera: Camera, min_module_px: float):
    """Indices into ``grid`` of the markers that should be readable at this pose, and their (n,4,2) pixel
    corners: in front of the camera, facing it within MAX_VIEW_ANGLE_DEG, inside the image, modules at
    least ``min_module_px`` across."""
    R, t = T_cam_map[:3, :3], T_cam_map[:3, 3]
    all_idx = np.arange(len(grid.ids))
    in_front = (grid.centres @ R.T + t)[:, 2] > 0
    idx = all_idx[in_front & (view_angles_deg(grid, all_idx, T_cam_map) <= MAX_VIEW_ANGLE_DEG)]
    if len(idx) == 0:
        return idx, np.zeros((0, 4, 2))
    p = grid.corners[idx] @ R.T + t
    if np.any(p[..., 2] <= 0):
        keep = np.all(p[..., 2] > 0, axis=1)
        idx, p = idx[keep], p[keep]
    uv = camera.project(p.reshape(-1, 3)).reshape(-1, 4, 2)
    m = np.sqrt(grid.black.shape[1] / 4)
    side = np.linalg.norm(np.roll(uv, -1, axis=1) - uv, axis=2).min(axis=1)
    keep = inside_image(uv, camera.width, camera.height) & (side / m >= min_module_px)
    return idx[keep], uv[keep]


def codes_match(gray: np.ndarray, grid: MarkerGrid, idx: np.ndarray, T_cam_map: np.ndarray,
                camera: Camera) -> np.ndarray:
    """(len(idx),) bool: the image, sampled at each marker's projected cell centres, shows its code."""
    if len(idx) == 0:
        return np.zeros(0, bool)
    R, t = T_cam_map[:3, :3], T_cam_map[:3, 3]
    pts = grid.cell_points[idx]                                   # (n, mm, 3)
    uv = camera.project(pts.reshape(-1, 3) @ R.T + t).reshape(pts.shape[0], pts.shape[1], 2)
    return codes_match_px(gray, uv, grid.black[idx])
