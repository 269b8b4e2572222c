"""Whether to refine the camera's intrinsics while mapping, decided by frames held back from the fit.

Why not always (MarkerMapper's default) or never: on a simulated orbit of the 3D target, refining recovers
fx to 0.2 px of 1150 and improves the map even from the true camera (0.0079 -> 0.0062 mm), and it rescues a
calibration 1 % off in focal length (0.117 -> 0.006 mm); but on TagSLAM's real detections of five tags in a
line (nearly planar), the refined focal length wanders by 1 % between halves of the video while the
reprojection of held-out frames does not change: there is nothing to learn, only to lose. So: the frames
are split into interleaved blocks, a map is solved on half of them with the camera fixed and with it
refined, and each held-out frame is posed through each map and camera; refining is chosen when it lowers
the held-out reprojection by HELD_OUT_GAIN or more.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

HELD_OUT_GAIN = 0.03          # refining must improve held-out reprojection by this share
MIN_FRAMES = 20               # fewer frames say nothing either way: the camera stays as calibrated
# frames each half keeps: the two test fits were a fifth of a 450-frame ram map (1.1 s); 100 frames spread over
# the video decide the same (the tests' 1 %-off camera, TagSLAM) at half the cost
TEST_FRAMES_MOST = 100


@dataclass(frozen=True)
class IntrinsicsDecision:
    """The choice and its evidence: held-out reprojection RMS (px) with the camera fixed and refined, and
    the frames trained and tested on (NaN and 0 where no test was made)."""

    refine: bool
    mode: str                     # what was asked: "auto", "fixed" or "refine"
    held_out_fixed_px: float = float("nan")
    held_out_refined_px: float = float("nan")
    frames_train: int = 0
    frames_test: int = 0

    def describe(self) -> str:
        if self.mode != "auto":
            return f"intrinsics {'refined' if self.refine else 'fixed'} (as asked)"
        if self.frames_test == 0:
            return f"intrinsics fixed (fewer than {MIN_FRAMES} frames: nothing to test a refinement on)"
        verdict = "refined" if self.refine else "kept as calibrated"
        return (f"intrinsics {verdict}: held-out frames reproject at {self.held_out_refined_px:.4f} px refined "
                f"against {self.held_out_fixed_px:.4f} px fixed ({self.frames_test} frames not used to fit)")

    def to_json(self) -> dict:
        return {"mode": self.mode, "refined": self.refine,
                "held_out_reprojection_px": {"fixed": _num(self.held_out_fixed_px),
                                             "refined": _num(self.held_out_refined_px)},
                "frames_train": self.frames_train, "frames_test": self.frames_test}


def _num(v: float):
    return None if not np.isfinite(v) else float(v)


def split_blocks(n: int, blocks: int = 20, most: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Indices of n frames into two interleaved halves by contiguous blocks (neighbouring frames repeat a
    view, so a frame's neighbours must not test it); with ``most``, each half thinned evenly to at most
    that many frames."""
    size = max(1, n // blocks)
    block = np.arange(n) // size
    halves = np.flatnonzero(block % 2 == 0), np.flatnonzero(block % 2 == 1)
    if most is None:
        return halves
    return tuple(h[np.unique(np.linspace(0, len(h) - 1, min(most, len(h))).round().astype(int))] for h in halves)


def held_out_rms_px(frames, marker_poses: dict[int, np.ndarray], camera, marker_m: float) -> float:
    """RMS reprojection (px, weighted by each observation's weight) of frames (frame, ids, corners, weights)
    posed one by one through the map ``marker_poses`` and ``camera`` (SQPnP and LM)."""
    import cv2

    from ramdesign.geometry import marker_corners_local
    from ramdesign.transforms import transform_points

    local = marker_corners_local(marker_m)
    num = den = 0.0
    for _, ids, corners, wts in frames:
        keep = [k for k, i in enumerate(ids) if int(i) in marker_poses]
        if len(keep) < 2:
            continue
        obj = np.vstack([transform_points(marker_poses[int(ids[k])], local) for k in keep])
        img = np.vstack([corners[k] for k in keep]).astype(float)
        ok, rvec, tvec = cv2.solvePnP(obj, img, camera.K, camera.dist, flags=cv2.SOLVEPNP_SQPNP)
        if not ok:
            continue
        rvec, tvec = cv2.solvePnPRefineLM(obj, img, camera.K, camera.dist, rvec, tvec)
        proj = cv2.projectPoints(obj, rvec, tvec, camera.K, camera.dist)[0].reshape(-1, 2)
        w = np.repeat([wts[k] for k in keep], 4)
        num += float(np.sum(w * np.sum((proj - img) ** 2, axis=1)))
        den += float(np.sum(w))
    return float(np.sqrt(num / den)) if den else float("nan")
