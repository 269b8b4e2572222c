"""Camera calibration from ChArUco views: corner detection, a diverse choice of views from a long video,
OpenCV's calibration with parameter standard deviations, and a second pass without the worst views."""

from __future__ import annotations

import sys
from dataclasses import dataclass, field

import numpy as np

from ramdesign.errors import UserError

from mapper.calibration.board import BoardConfig
from mapper.camera import Camera
from mapper.detection.video import VideoSource

MIN_CORNERS = 8


@dataclass
class BoardView:
    frame: int
    ids: np.ndarray          # (n,) ChArUco corner ids
    corners: np.ndarray      # (n,2) px


@dataclass
class Calibration:
    camera: Camera
    rms_px: float
    std_intrinsics: dict[str, float]
    per_view_px: list[float]
    views: list[int]
    views_dropped: list[int]
    corners_used: np.ndarray = field(repr=False)       # (N,2) px, for the coverage picture
    warnings: list[str] = field(default_factory=list)


def detect_views(source: VideoSource, board: BoardConfig, *, invert: bool = False, flip: bool = False,
                 progress: bool = True) -> tuple[list[BoardView], int]:
    """ChArUco corners in every frame; returns (views with enough corners, frames where markers were seen)."""
    import cv2
    from ramdesign.progress import bar

    det = cv2.aruco.CharucoDetector(board.cv_board())
    views, marker_frames = [], 0
    progress_bar = bar(total=source.count, desc="detecting", enabled=progress)
    for k, gray in source:
        progress_bar.update(1)
        if flip:
            gray = cv2.flip(gray, 1)
        if invert:
            gray = 255 - gray
        cc, ci, mc, mi = det.detectBoard(gray)
        if mi is not None and len(mi):
            marker_frames += 1
        if ci is None or len(ci) < MIN_CORNERS:
            continue
        ids = ci.ravel().astype(int)
        pts = cc.reshape(-1, 2).astype(float)
        # the corners must not lie on one line (a degenerate view)
        obj = _board_points(board, ids)
        if np.linalg.matrix_rank(obj[:, :2] - obj[:, :2].mean(axis=0), tol=1e-6) < 2:
            continue
        views.append(BoardView(k, ids, pts))
    progress_bar.close()
    return views, marker_frames


def _board_points(board: BoardConfig, ids: np.ndarray) -> np.ndarray:
    return np.asarray(board.cv_board().getChessboardCorners(), float)[ids]


def predicted_marker_corners(view: BoardView, board: BoardConfig, camera: Camera) -> dict[int, np.ndarray]:
    """Every board marker's corners (4,2) px, TL TR BR BL, where the view's chessboard saddle points put them
    through the board's printed geometry (a homography in undistorted coordinates, then the lens): a
    reference for marker corners that a tone curve does not move (saddle points are symmetric), though it
    carries the print's own errors (flatness, ink spread) and the saddle points' noise."""
    import cv2

    from mapper.camera.rays import undistort_pixels

    fx = float(camera.K[0, 0])
    H, _ = cv2.findHomography(_board_points(board, view.ids)[:, :2], undistort_pixels(camera, view.corners) * fx)
    if H is None:
        return {}
    out = {}
    for i, c in board.markers():
        q = cv2.perspectiveTransform(c[:, :2].reshape(-1, 1, 2), H).reshape(4, 2) / fx
        out[i] = camera.project(np.c_[q, np.ones(4)])
    return out


def choose_views(views: list[BoardView], size: tuple[int, int], n: int) -> list[BoardView]:
    """Greedy farthest-point choice of ``n`` views by where the board sits, how big and how tilted it is."""
    if len(views) <= n:
        return views
    W, H = size
    feats = []
    for v in views:
        c = v.corners
        mean = c.mean(axis=0) / [W, H]
        cov = np.cov((c - c.mean(axis=0)).T / max(W, H))
        ev, evec = np.linalg.eigh(cov)
        ang = np.arctan2(evec[1, 1], evec[0, 1])
        feats.append([mean[0], mean[1], np.sqrt(ev[1]) * 4, np.sqrt(ev[0] / max(ev[1], 1e-12)),
                      0.3 * np.cos(2 * ang), 0.3 * np.sin(2 * ang), len(v.ids) / 100.0])
    F = np.array(feats)
    chosen = [int(np.argmax([len(v.ids) for v in views]))]
    d = np.linalg.norm(F - F[chosen[0]], axis=1)
    while len(chosen) < n:
        k = int(np.argmax(d))
        chosen.append(k)
        d = np.minimum(d, np.linalg.norm(F - F[k], axis=1))
    return [views[k] for k in sorted(chosen)]


def calibrate_views(views: list[BoardView], board: BoardConfig, size: tuple[int, int], *,
                    drop_sigmas: float = 3.0) -> Calibration:
    """Calibrate (k1 k2 p1 p2 k3), then again without views whose error stands out."""
    import cv2

    if len(views) < 4:
        raise UserError(f"only {len(views)} usable board views: record at least 4 (better 20+) views of the whole "
                        "board at different positions and tilts")
    cvb = board.cv_board()

    def run(vs):
        obj = [np.asarray(cvb.getChessboardCorners(), np.float32)[v.ids].reshape(-1, 1, 3) for v in vs]
        img = [v.corners.astype(np.float32).reshape(-1, 1, 2) for v in vs]
        return cv2.calibrateCameraExtended(obj, img, size, None, None, flags=0,
                                           criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12))

    rms, K, dist, _, _, std_i, _, per_view = run(views)
    per_view = per_view.ravel()
    med = np.median(per_view)
    mad = 1.4826 * np.median(np.abs(per_view - med))
    keep = per_view <= med + drop_sigmas * max(mad, 0.05 * med)
    dropped = [v.frame for v, k in zip(views, keep) if not k]
    if dropped and keep.sum() >= 4:
        views = [v for v, k in zip(views, keep) if k]
        rms, K, dist, _, _, std_i, _, per_view = run(views)
        per_view = per_view.ravel()
    else:
        dropped = []
    names = ["fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3"]
    std = {n: float(s) for n, s in zip(names, std_i.ravel()[:9])}
    cam = Camera(size[0], size[1], K, dist.ravel()[:5])
    cal = Calibration(cam, float(rms), std, per_view.tolist(), [v.frame for v in views], dropped,
                      np.vstack([v.corners for v in views]))
    cal.warnings = coverage_warnings(cal, size, views, board)
    return cal


def coverage_warnings(cal: Calibration, size: tuple[int, int], views: list[BoardView], board: BoardConfig) -> list[str]:
    """What a user should fix in the views: uncovered image regions, corners, and too little tilt."""
    W, H = size
    out = []
    c = cal.corners_used
    cells = np.zeros((3, 3), int)
    np.add.at(cells, (np.clip((c[:, 1] / H * 3).astype(int), 0, 2), np.clip((c[:, 0] / W * 3).astype(int), 0, 2)), 1)
    empty = [f"{'top middle bottom'.split()[r]}-{'left centre right'.split()[q]}" for r in range(3) for q in range(3)
             if cells[r, q] == 0]
    if empty:
        out.append("no board corners in the image's " + ", ".join(empty) + " region(s): move the board there")
    edge = (c[:, 0] < 0.1 * W) | (c[:, 0] > 0.9 * W) | (c[:, 1] < 0.1 * H) | (c[:, 1] > 0.9 * H)
    if edge.mean() < 0.05:
        out.append("few corners near the image edges: distortion is poorly constrained there")
    # tilt: the board's apparent aspect from a homography per view
    import cv2

    obj_all = np.asarray(board.cv_board().getChessboardCorners(), float)
    tilts = []
    for v in views:
        Hm, _ = cv2.findHomography(obj_all[v.ids, :2], v.corners)
        if Hm is None:
            continue
        Kinv = np.linalg.inv(cal.camera.K)
        h = Kinv @ Hm
        r1, r2 = h[:, 0] / np.linalg.norm(h[:, 0]), h[:, 1] / np.linalg.norm(h[:, 1])
        n = np.cross(r1, r2)
        tilts.append(np.degrees(np.arccos(min(1.0, abs(n[2]) / np.linalg.norm(n)))))
    if tilts and np.max(tilts) < 20:
        out.append(f"the board is never tilted more than {np.max(tilts):.0f} degrees: add views tilted 30-50 degrees "
                   "(focal length and distortion need them)")
    if len(views) < 10:
        out.append(f"only {len(views)} views: 20 or more give a more reliable calibration")
    return out
