"""Corner refiners on real photos and videos, against the ChArUco board's own saddle points.

Reference: the board's chessboard saddle points (X-junctions, symmetric, so a tone curve does not move them),
found by OpenCV's CharucoDetector, define a homography from the board to each frame (in undistorted
coordinates, through the camera calibrated on the same frames); it predicts every marker's corners from the
board's printed geometry. Per marker and method: its perimeter over the predicted perimeter, and its corners'
distance from the predicted ones.

What the figures mean, and their limits: the saddle points carry the print's own errors (a board never lies
perfectly flat, and its markers may be printed slightly larger or smaller than its squares: ink spread).
The diagnostic that separates the print from a refiner: ink spread scales every marker's perimeter by one
ratio, while a refiner's bias is constant in pixels, so per camera the perimeter ratio is fitted as
ratio = c0 + 2 d / side_px, d the outward edge bias in px. Sizes span only a factor of two in these videos,
so d is noisy: it is given with its standard error. The spread of c0 between cameras filming the same print
is the cleanest figure: the print is the same, only the camera and its processing differ.

Data: caliscope's four webcam videos (tests/data/caliscope, 1280x720, 4x5 board of 54 mm squares, markers
0.75 of a square, DICT_4X4_1000, printed inverted; cam_1 mirrored) and OpenCV's tutorial ChArUco photos
(tests/data/opencv_aruco_calibration, 5x7 board, 40 mm squares, 20 mm markers, DICT_6X6_250).

Mapping (``map_study``): the caliscope board's markers mapped from each video, against its printed layout.

    python bench/bench_real.py [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import perimeter_px  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
DATA = ROOT / "tests" / "data"
SETS = {
    **{f"caliscope cam {k}": dict(path=DATA / "caliscope" / f"cam_{k}.mp4", board=(4, 5, 54.0, 40.5, "DICT_4X4_1000"),
                                  invert=True, flip=(k == 1)) for k in range(4)},
    "OpenCV tutorial photos": dict(path=DATA / "opencv_aruco_calibration", board=(5, 7, 40.0, 20.0, "DICT_6X6_250"),
                                   invert=False, flip=False),
}
METHODS = ("ours", "ours, no unsharp mask", "ours, tone curve undone", "ours, pixel sites alike",
           "ours, outer edges only", "OpenCV SUBPIX", "OpenCV APRILTAG", "OpenCV CONTOUR")
OURS = 5                  # the first five methods are our refiner's


def _opencv_corners(gray, d, method: str):
    import cv2

    p = cv2.aruco.DetectorParameters()
    p.cornerRefinementMethod = {"OpenCV SUBPIX": cv2.aruco.CORNER_REFINE_SUBPIX,
                                "OpenCV APRILTAG": cv2.aruco.CORNER_REFINE_APRILTAG,
                                "OpenCV CONTOUR": cv2.aruco.CORNER_REFINE_CONTOUR}[method]
    c, ids, _ = cv2.aruco.ArucoDetector(d.cv_dictionary(), p).detectMarkers(gray)
    if ids is None:
        return {}
    return {int(i): np.asarray(x, float).reshape(4, 2) for i, x in zip(ids.ravel(), c)}


def study(name: str, spec: dict) -> dict:
    import cv2

    from mapper.calibration.board import BoardConfig
    from mapper.calibration.calibrate import calibrate_views, detect_views, predicted_marker_corners
    from mapper.detection import site_blur
    from mapper.detection.corners import EdgeRefiner
    from mapper.detection.sharpening import Sharpening
    from mapper.detection.video import open_video

    board = BoardConfig(*spec["board"]).validate()
    d = board.dict_info
    src = open_video(spec["path"])
    views, _ = detect_views(src, board, invert=spec["invert"], flip=spec["flip"], progress=False)
    cam = calibrate_views(views, board, src.size).camera
    fx = cam.K[0, 0]
    refiners = {"ours": EdgeRefiner.for_camera(cam, d), "ours, no unsharp mask": EdgeRefiner.for_camera(cam, d),
                "ours, tone curve undone": EdgeRefiner.for_camera(cam, d),
                "ours, pixel sites alike": EdgeRefiner.for_camera(cam, d),
                "ours, outer edges only": EdgeRefiner.for_camera(cam, d, tone_invariant=False)}
    by_view = {v.frame: v for v in views}
    rows = {m: [] for m in METHODS}

    def frames():
        for k, gray in src:
            if k not in by_view or len(by_view[k].ids) < 12:
                continue
            if spec["flip"]:
                gray = cv2.flip(gray, 1)
            if spec["invert"]:
                gray = 255 - gray
            yield k, gray

    def subpix(gray):
        sub = _opencv_corners(gray, d, "OpenCV SUBPIX")
        ids = np.array(sorted(sub), int)
        return ids, np.array([sub[i] for i in ids]).reshape(-1, 4, 2)

    # the camera's sharpening and pixel sites' blur measured from the first frames, as the commands do
    site_blur.primed(refiners["ours"], frames(), subpix)
    refiners["ours, no unsharp mask"].sharpening = Sharpening(0.0, 0.0, 0.0, 0, 0)     # kept by primed: none
    site_blur.primed(refiners["ours, no unsharp mask"], frames(), subpix)
    site_blur.primed(refiners["ours, tone curve undone"], frames(), subpix, tone=True)   # ram estimate --tone-curve
    for k, gray in frames():
        predicted = predicted_marker_corners(by_view[k], board, cam)
        if not predicted:
            continue
        found = {m: _opencv_corners(gray, d, m) for m in METHODS[OURS:]}
        sub = found["OpenCV SUBPIX"]
        ids = np.array(sorted(sub), int)
        if len(ids) == 0:
            continue
        start = np.array([sub[i] for i in ids])
        for m, ref in refiners.items():
            r = ref.measure(gray, ids, start)
            found[m] = {int(i): r.corners[j] for j, i in enumerate(ids) if r.ok[j]}
        for m in METHODS:
            for i, c in found[m].items():
                if i not in predicted:
                    continue
                pred = predicted[i]
                side = perimeter_px(pred) / 4.0
                rows[m].append((perimeter_px(c) / perimeter_px(pred) - 1.0, side,
                                float(np.sqrt(np.mean(np.sum((c - pred) ** 2, axis=1))))))
    out = {"frames": len(by_view), "camera_fx": float(fx), "site_blur": refiners["ours"].site_blur.as_json(),
           "sharpening": refiners["ours"].sharpening.as_json(),
           "tone_curve": refiners["ours, tone curve undone"].tone.as_json()}
    for m, rr in rows.items():
        if len(rr) < 5:
            out[m] = {"markers": len(rr)}
            continue
        a = np.array(rr)
        ratio, side = a[:, 0], a[:, 1]
        # ratio = c0 + 2 d / side: least squares with standard errors
        X = np.c_[np.ones(len(a)), 2.0 / side]
        coef, res, *_ = np.linalg.lstsq(X, ratio, rcond=None)
        s2 = float(np.sum((ratio - X @ coef) ** 2) / max(len(a) - 2, 1))
        cov = s2 * np.linalg.inv(X.T @ X)
        out[m] = {"markers": len(a), "perimeter_ppm": float(np.mean(ratio) * 1e6),
                  "c0_ppm": float(coef[0] * 1e6), "d_px": float(coef[1]), "d_px_se": float(np.sqrt(cov[1, 1])),
                  "corner_offset_rms_px": float(np.sqrt(np.mean(a[:, 2] ** 2))),
                  "side_px_range": [float(side.min()), float(side.max())]}
    return out


MAP_METHODS = {"ours": dict(refine=True, predict=True), "ours, no unsharp mask": dict(refine=True, predict=True),
               "OpenCV SUBPIX": dict(refine=False, detector_corners="subpix"),
               "OpenCV APRILTAG": dict(refine=False, detector_corners="apriltag")}


class _Frames:
    """A video's frames, prepared (flipped, inverted) and held, as detect_all reads a source."""

    def __init__(self, frames: list, size: tuple[int, int]):
        self.frames, self.size, self.count = frames, size, len(frames)

    def __iter__(self):
        return iter(self.frames)


def map_study(name: str, spec: dict) -> dict:
    """The board's markers mapped from the whole video (our refined corners, or OpenCV's, through the same
    bundle adjustment, the camera calibrated on the same video and held fixed), against the printed layout:
    the map's scale error (its marker sides are fixed at the printed 40.5 mm, so a corner bias in pixels shows
    as a scale of the layout) and its shape error after a similarity alignment (the print's own scale is not
    known to better than a printer's 0.1-0.5 %). The same print filmed by four cameras: the spread of the scale
    between them is the print-free figure."""
    import cv2

    from mapper.calibration.board import BoardConfig
    from mapper.calibration.calibrate import calibrate_views, detect_views
    from mapper.detection.corners import MAPPING_PIXELS_PER_EDGE, EdgeRefiner
    from mapper.detection.detect import detect_all
    from mapper.detection.sharpening import Sharpening
    from mapper.detection.video import open_video
    from mapper.sim.scoring import map_errors
    from mapper.solve.mapping import MapperConfig, build_map

    board = BoardConfig(*spec["board"]).validate()
    src = open_video(spec["path"])
    views, _ = detect_views(src, board, invert=spec["invert"], flip=spec["flip"], progress=False)
    cam = calibrate_views(views, board, src.size).camera
    frames = []
    for k, gray in src:
        gray = cv2.flip(gray, 1) if spec["flip"] else gray
        frames.append((k, 255 - gray if spec["invert"] else gray))
    truth = dict(board.markers())
    out = {}
    for method, kw in MAP_METHODS.items():
        refiner = (EdgeRefiner.for_camera(cam, board.dict_info, max_pixels_per_edge=MAPPING_PIXELS_PER_EDGE)
                   if kw["refine"] else None)                    # ram map's; the OpenCV rows have none
        if method == "ours, no unsharp mask":
            refiner.sharpening = Sharpening(0.0, 0.0, 0.0, 0, 0)
        dets = detect_all(_Frames(frames, src.size), cam, board.dict_info, progress=False, valid_ids=set(truth),
                          refiner=refiner, **kw)
        r = build_map(dets, cam, MapperConfig(marker_m=board.marker_mm / 1000, intrinsics="fixed",
                                              use_refined_corners=kw["refine"]))
        e = map_errors(r.marker_map(board.dictionary, board.marker_mm / 1000), truth)
        out[method] = {k: e[k] for k in ("markers", "scale_ppm", "shape_rms_mm", "rms_mm")} | {
            "frames_used": len(r.frames_used), "residual_px": r.sigma_px,
            "refined_share": sum(int(d.refined.sum()) for d in dets) / max(sum(len(d.ids) for d in dets), 1)}
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--json")
    args = ap.parse_args()
    import cv2

    cv2.setNumThreads(1)
    res = {name: study(name, spec) for name, spec in SETS.items()}
    cams = [n for n in res if n.startswith("caliscope")]
    res["spread between caliscope cameras (max - min of c0, ppm)"] = {
        m: float(np.ptp([res[n][m]["c0_ppm"] for n in cams if "c0_ppm" in res[n][m]])) for m in METHODS}
    res["mapping the board"] = {n: map_study(n, SETS[n]) for n in cams}
    res["mapping the board"]["spread of the scale between caliscope cameras (ppm)"] = {
        m: float(np.ptp([res["mapping the board"][n][m]["scale_ppm"] for n in cams])) for m in MAP_METHODS}
    print(json.dumps(res, indent=2))
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=2))


if __name__ == "__main__":
    main()
