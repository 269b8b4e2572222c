"""Corner bias against module size and blur: single markers seen square-on, rendered exactly, no noise.

Why: at a tracking station 1.8-2 m away the markers are 44-60 px wide (modules of 5.5-7.5 px) and every one of
them can carry the same sign of perimeter error (``docs/benchmarks.md``, tracking), which no amount of frames
averages away. This isolates how the refiner's corners depend on the module size against the blur, free of
noise, demosaicing and compression: each marker (a random id of the dictionary, at a random sub-pixel
offset) is rendered by pixel-area integration (8 x 8 samples a pixel) of the printed cells (ink 0.05, paper
0.9), blurred by a Gaussian of sigma px first, then either kept linear or put through gamma 2.2, or with
``--profiles`` through a named camera profile's whole processing (``camera_processing``: tone curve, Bayer
mosaic and demosaicing, sharpening, then its JPEG quality; exact white balance, no noise); OpenCV's
detector gives the start (SUBPIX corners) and the baselines (SUBPIX and APRILTAG corners of the same image).
Score: the marker's perimeter over the true one, minus one (ppm), its mean and spread over the trials, and
the edge bias it means, ppm x side / 2 (px, negative inwards).

    python bench/bench_module_blur.py [--trials 12] [--profiles webcam,filmic] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import perimeter_px  # noqa: E402

SUPERSAMPLE = 8
INK, PAPER = 0.05, 0.9
SIZE_PX = 200
CURVES = {"linear": 1.0, "gamma 2.2": 2.2}
SIGMAS_PX = (0.6, 1.0, 1.4)
MODULES_PX = (3.0, 4.0, 5.0, 6.0, 8.0, 12.0)


def render(cells: np.ndarray, x0: float, y0: float, module_px: float, sigma_px: float, camera) -> np.ndarray:
    """(SIZE_PX, SIZE_PX) uint8: the marker ``cells`` (m,m bool, True black) with its top-left corner at (x0, y0)
    px (pixel centres at integers), on paper, blurred, then through ``camera``: a gamma (float) and
    quantised, or a ``CameraProcessing`` and its JPEG."""
    from scipy.ndimage import gaussian_filter

    m, S, n = cells.shape[0], SUPERSAMPLE, SIZE_PX * SUPERSAMPLE
    xs = (np.arange(n) + 0.5) / S - 0.5                      # the samples' image coordinates
    u = (xs[None, :] - x0) / module_px
    v = (xs[:, None] - y0) / module_px
    inside = (u >= 0) & (u < m) & (v >= 0) & (v < m)
    black = inside & cells[np.clip(v.astype(int), 0, m - 1), np.clip(u.astype(int), 0, m - 1)]
    img = gaussian_filter(np.where(black, INK, PAPER), sigma_px * S, mode="nearest")
    img = img.reshape(SIZE_PX, S, SIZE_PX, S).mean(axis=(1, 3))
    if isinstance(camera, float):
        return np.clip(np.round(255.0 * img ** (1.0 / camera)), 0, 255).astype(np.uint8)
    from mapper.sim.camera_processing import jpeg_roundtrip

    out = camera.apply(255.0 * img, np.random.default_rng(0), noise_sigma_dn=0.0, shot_noise_dn=0.0)
    return jpeg_roundtrip(out, camera.jpeg_quality)


def perimeter_ppm(c: np.ndarray, true: np.ndarray) -> float:
    return (perimeter_px(c) / perimeter_px(true) - 1.0) * 1e6


def cell(camera, sigma_px: float, module_px: float, trials: int, rng: np.random.Generator) -> dict:
    from mapper.camera import Camera
    from mapper.detection.corners import EdgeRefiner
    from mapper.detection.detect import make_detector
    from ramdesign.dictionaries import resolve_dictionary
    from ramdesign.marker_image import marker_cells

    d = resolve_dictionary("ARUCO_MIP_36h12")
    m = d.modules
    c0 = (SIZE_PX - 1) / 2
    cam = Camera(SIZE_PX, SIZE_PX, np.array([[500.0, 0, c0], [0, 500.0, c0], [0, 0, 1]]), np.zeros(5))
    ref = EdgeRefiner.for_camera(cam, d)
    dets = {k: make_detector(d, k) for k in ("subpix", "apriltag")}
    out = {"ours": [], "opencv_subpix": [], "opencv_apriltag": []}
    side = module_px * m
    for _ in range(trials):
        mid = int(rng.integers(0, 250))
        x0, y0 = c0 - side / 2 + rng.uniform(-0.5, 0.5, 2)
        true = np.array([[x0, y0], [x0 + side, y0], [x0 + side, y0 + side], [x0, y0 + side]])
        gray = render(marker_cells(d, mid), x0, y0, module_px, sigma_px, camera)
        found = {}
        for name, det in dets.items():
            corners, ids, _ = det.detectMarkers(gray)
            hit = [c.reshape(4, 2) for c, i in zip(corners, [] if ids is None else ids.ravel()) if int(i) == mid]
            found[name] = hit[0].astype(float) if hit else None
        if found["subpix"] is None:
            continue
        out["opencv_subpix"].append(perimeter_ppm(found["subpix"], true))
        if found["apriltag"] is not None:
            out["opencv_apriltag"].append(perimeter_ppm(found["apriltag"], true))
        r = ref.measure(gray, np.array([mid]), found["subpix"][None])
        if r.ok[0]:
            out["ours"].append(perimeter_ppm(r.corners[0], true))
    res = {"side_px": side, "trials": trials}
    for name, v in out.items():
        v = np.array(v)
        res[name] = {"n": int(len(v)), "perimeter_ppm": float(v.mean()) if len(v) else None,
                     "sd_ppm": float(v.std()) if len(v) else None,
                     "edge_bias_px": float(v.mean() * 1e-6 * side / 2) if len(v) else None}
    return res


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--trials", type=int, default=12)
    ap.add_argument("--profiles", help="camera profiles to run instead of linear and gamma 2.2 (webcam,filmic)")
    ap.add_argument("--json")
    args = ap.parse_args()
    rng = np.random.default_rng(1)
    cameras = dict(CURVES)
    if args.profiles:
        from mapper.sim.camera_processing import camera_profile

        cameras = {p: camera_profile(p) for p in args.profiles.split(",")}
    res = {}
    for curve, camera in cameras.items():
        for sigma in SIGMAS_PX:
            for mod in MODULES_PX:
                r = cell(camera, sigma, mod, args.trials, rng)
                res[f"{curve}, sigma {sigma:g} px, module {mod:g} px"] = r
                o, s, a = r["ours"], r["opencv_subpix"], r["opencv_apriltag"]

                def f(x):
                    return "   -   " if x["perimeter_ppm"] is None else f"{x['perimeter_ppm']:+7.0f}"
                print(f"{curve:9s} sigma {sigma:3.1f} module {mod:4.1f} px: ours {f(o)} ppm (sd {o['sd_ppm'] or 0:5.0f},"
                      f" {o['n']:2d}/{args.trials} refined), SUBPIX {f(s)}, APRILTAG {f(a)}", file=sys.stderr, flush=True)
    print(json.dumps(res, indent=2))
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=2))


if __name__ == "__main__":
    main()
