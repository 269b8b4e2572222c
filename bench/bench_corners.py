"""Corner benchmark: our edge-fit corners against OpenCV's sub-pixel corners, on the same detections of the
450-frame orbit video (bench_map.py makes it), against the simulator's exact corners.

Reports RMS / median / 95th percentile corner error (px), the mean perimeter ratio minus one (ppm: a scale
bias of every map made from these corners), refinement time per frame, and how many markers refined.

    python bench/bench_corners.py [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
SIM = ROOT / "outputs" / "bench" / "sim_orbit450"


def stats(errs: list[np.ndarray], per: list[float]) -> dict:
    e = np.linalg.norm(np.concatenate(errs), axis=1)
    return {"corners": int(len(e)), "rms_px": float(np.sqrt(np.mean(e ** 2))), "median_px": float(np.median(e)),
            "p95_px": float(np.percentile(e, 95)), "perimeter_bias_ppm": float(np.mean(per) * 1e6)}


def main():
    import cv2

    from mapper.camera import Camera
    from mapper.detection.corners import EdgeRefiner
    from mapper.detection.detect import make_detector
    from ramdesign.dictionaries import resolve_dictionary

    ap = argparse.ArgumentParser()
    ap.add_argument("--json")
    args = ap.parse_args()
    if not (SIM / "truth.json").exists():
        raise SystemExit("run bench/bench_map.py first: it simulates the orbit video")
    cv2.setNumThreads(1)
    truth = json.loads((SIM / "truth.json").read_text())["frames"]
    cam = Camera.load(SIM / "camera.yml")
    d = resolve_dictionary("ARUCO_MIP_36h12")
    det = make_detector(d)
    ref = EdgeRefiner.for_camera(cam, d)
    cap = cv2.VideoCapture(str(SIM / "video.avi"))
    ours_e, cv_e, cv_all_e, ours_p, cv_p, cv_all_p, t_ref = [], [], [], [], [], [], []
    n_det = n_ok = 0

    def perim(c):
        return np.sum(np.linalg.norm(c - np.roll(c, -1, axis=0), axis=1))

    for f in truth:
        ok, fr = cap.read()
        g = cv2.cvtColor(fr, cv2.COLOR_BGR2GRAY)
        c, ids, _ = det.detectMarkers(g)
        if ids is None:
            continue
        ids = ids.ravel()
        keep = [i for i, m in enumerate(ids) if str(m) in f["corners_px"]]
        ids = ids[keep]
        c = np.array([c[i].reshape(4, 2) for i in keep], float)
        t = time.perf_counter()
        rc, okm = ref.refine(g, ids, c)
        t_ref.append(time.perf_counter() - t)
        for i, m in enumerate(ids):
            T = np.array(f["corners_px"][str(m)])
            n_det += 1
            cv_all_e.append(c[i] - T)
            cv_all_p.append(perim(c[i]) / perim(T) - 1)
            if okm[i]:
                n_ok += 1
                ours_e.append(rc[i] - T)
                ours_p.append(perim(rc[i]) / perim(T) - 1)
                cv_e.append(c[i] - T)
                cv_p.append(perim(c[i]) / perim(T) - 1)
    res = {"markers_detected": n_det, "markers_refined": n_ok,
           "ours_refined": stats(ours_e, ours_p),
           "opencv_subpix_same_markers": stats(cv_e, cv_p),
           "opencv_subpix_all_markers": stats(cv_all_e, cv_all_p),
           "refine_ms_per_frame_median": float(np.median(t_ref) * 1000)}
    print(json.dumps(res, indent=2))
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=2))


if __name__ == "__main__":
    main()
