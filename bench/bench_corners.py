"""Corner benchmark: our corners against OpenCV's, on the same markers of the 450-frame orbit of every camera
profile (``common.CAMERA_RUNS``; bench_map.py makes the videos), against the simulator's exact corners.

Per profile: RMS / median / 95th percentile corner error (px), the mean perimeter ratio minus one (ppm: the
scale bias of a map made from these corners), the share of detected markers refined, and how honest the
reported covariance is (share of corners within their 2-sigma ellipse, 2D 95.45 % level). Baselines in the
same run on the same markers: OpenCV's CORNER_REFINE_SUBPIX (the detector our refinement starts from) and
CORNER_REFINE_APRILTAG (a second detection, matched by id). Refinement time per frame on one core. Ours
measures the camera's pixel-site blur from the first frames first, as every command does (``site_blur``);
``--no-site-blur`` leaves it out. ``--seeds`` adds the held-out cameras of ``bench_heldout.py`` (their orbits).

    python bench/bench_corners.py [--cameras linear,webcam] [--seeds 34,36] [--no-site-blur] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import CHI2_2D_2SIGMA, heldout_orbit, orbit, perimeter_px, runs_arg, seeds_arg, video  # noqa: E402


def stats(errs: list[np.ndarray], per: list[float]) -> dict:
    e = np.linalg.norm(np.concatenate(errs), axis=1)
    return {"corners": int(len(e)), "rms_px": float(np.sqrt(np.mean(e ** 2))), "median_px": float(np.median(e)),
            "p95_px": float(np.percentile(e, 95)), "perimeter_bias_ppm": float(np.mean(per) * 1e6)}


def measure(sim: Path, with_site_blur: bool = True) -> dict:
    import cv2

    from mapper.camera import Camera
    from mapper.detection import site_blur
    from mapper.detection.corners import EdgeRefiner
    from mapper.detection.detect import make_detector
    from ramdesign.dictionaries import resolve_dictionary

    cv2.setNumThreads(1)
    truth = json.loads((sim / "truth.json").read_text())["frames"]
    cam = Camera.load(sim / "camera.yml")
    d = resolve_dictionary("ARUCO_MIP_36h12")
    det, det_april = make_detector(d), make_detector(d, "apriltag")
    ref = EdgeRefiner.for_camera(cam, d)
    cap = cv2.VideoCapture(str(video(sim)))
    acc = {k: ([], []) for k in ("ours", "subpix", "apriltag", "subpix_all")}
    d2, t_ref = [], []
    n_det = n_ok = 0

    def add(key, c, T):
        acc[key][0].append(c - T)
        acc[key][1].append(perimeter_px(c) / perimeter_px(T) - 1)

    def frames():
        for k in range(len(truth)):
            ok, fr = cap.read()
            yield k, cv2.cvtColor(fr, cv2.COLOR_BGR2GRAY)

    def found(g, f=None):
        c, ids, _ = det.detectMarkers(g)
        if ids is None:
            return np.zeros(0, int), np.zeros((0, 4, 2))
        ids = ids.ravel()
        keep = [i for i, m in enumerate(ids) if f is None or str(m) in f["corners_px"]]
        return ids[keep], np.array([c[i].reshape(4, 2) for i in keep], float).reshape(-1, 4, 2)

    t0 = time.perf_counter()
    stream = site_blur.primed(ref, frames(), found) if with_site_blur else frames()
    prime_s = time.perf_counter() - t0
    for k, g in stream:
        f = truth[k]
        ids, c = found(g, f)
        if len(ids) == 0:
            continue
        ca, ida, _ = det_april.detectMarkers(g)
        april = {} if ida is None else {int(m): x.reshape(4, 2) for m, x in zip(ida.ravel(), ca)}
        t = time.perf_counter()
        r = ref.measure(g, ids, c)
        t_ref.append(time.perf_counter() - t)
        for i, m in enumerate(ids):
            T = np.array(f["corners_px"][str(m)])
            n_det += 1
            add("subpix_all", c[i], T)
            if r.ok[i] and int(m) in april:
                n_ok += 1
                add("ours", r.corners[i], T)
                add("subpix", c[i], T)
                add("apriltag", april[int(m)], T)
                for j in range(4):
                    e = r.corners[i, j] - T[j]
                    d2.append(e @ np.linalg.solve(r.covariance[i, j], e))
    names = {"ours": "ours_refined", "subpix": "opencv_subpix_same_markers",
             "apriltag": "opencv_apriltag_same_markers", "subpix_all": "opencv_subpix_all_detected"}
    res = {"markers_detected": n_det, "markers_refined": n_ok, "share_refined": n_ok / max(n_det, 1)}
    res |= {names[k]: stats(*v) for k, v in acc.items()}
    res["ours_refined"]["coverage_2sigma"] = float(np.mean(np.array(d2) < CHI2_2D_2SIGMA))
    res["ours_refined"]["median_mahalanobis2"] = float(np.median(d2))
    res["refine_ms_per_frame_median"] = float(np.median(t_ref) * 1000)
    if with_site_blur:
        res["site_blur"] = ref.site_blur.as_json() | {"measure_s": prime_s}
    return res


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--cameras", help="camera runs to measure (default: all of common.CAMERA_RUNS, "
                    "none with --seeds alone)")
    ap.add_argument("--json")
    ap.add_argument("--seeds", help="held-out cameras to add, '31-38' or '34,36' (bench_heldout.py's)")
    ap.add_argument("--no-site-blur", action="store_true", help="every pixel site blurs alike (as before)")
    args = ap.parse_args()
    res = {}
    for run in runs_arg(args.cameras) if args.cameras or not args.seeds else []:
        print(f"== corners, camera {run}", file=sys.stderr, flush=True)
        res[run] = measure(orbit(run), not args.no_site_blur)
    for seed in seeds_arg(args.seeds) if args.seeds else []:
        print(f"== corners, held-out camera {seed}", file=sys.stderr, flush=True)
        res[f"heldout {seed}"] = measure(heldout_orbit(seed), not args.no_site_blur)
    print(json.dumps(res, indent=2))
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=2))


if __name__ == "__main__":
    main()
