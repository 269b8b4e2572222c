"""Tracking benchmark: ``ram estimate`` against a plain OpenCV pipeline at five static stations.

The as-built default target at five stations 1.15-1.91 m from the thesis's webcam, 30 frames each with
fresh noise (like the thesis's P1-P5). Scored on the target's centroid against the truth: per-frame
median error, every station's barycentre error, rotation, per-frame time on one core, and how well the
reported sigma covers the true error. Estimated once with the true map, and once end to end with a map
measured by ``ram map`` from the orbit video of bench_map.py. Baseline in the same run: OpenCV's ArUco
detector with sub-pixel corners, SQPnP on all corners, then solvePnPRefineLM; for the whole command, that
pipeline as the standalone script a user would write (``bench/opencv_estimate.py``), timed against
``ram estimate`` on the same video in alternating runs (median of five each).

    python bench/bench_estimate.py [--json out.json]
"""

from __future__ import annotations

import os

for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[var] = "1"

import argparse  # noqa: E402
import json  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "outputs" / "bench"
RAM = [sys.executable, "-m", "estimator.main"]


def frames_of(video: Path):
    import cv2

    cap = cv2.VideoCapture(str(video))
    while True:
        ok, f = cap.read()
        if not ok:
            break
        yield cv2.cvtColor(f, cv2.COLOR_BGR2GRAY)


def ours(video, mm, cam, predict=True):
    from estimator.tracker import Tracker

    tr = Tracker(mm, cam)
    tr.track(0, next(frames_of(video)))            # loads the compiled kernels: a one-off, not a frame's cost
    tr = Tracker(mm, cam, predict=predict)
    out, times, sig = [], [], []
    for k, g in enumerate(frames_of(video)):
        t = time.perf_counter()
        res = tr.track(k, g)
        times.append(time.perf_counter() - t)
        out.append(res.pose.T_cam_map if res.pose else None)
        sig.append(res.pose.sigma_pos_mm if res.pose else np.nan)
    return out, times, sig


def score(poses, truth_frames, mm, truth, sig=None, times=None):
    from estimator.baseline import centroid_errors

    out = centroid_errors(poses, truth_frames, mm, truth)
    per = np.array(out.pop("per_frame_mm"))
    if sig is not None:
        s = np.array([x for x, T in zip(sig, poses) if T is not None])
        out["coverage_2sigma"] = float(np.mean(per < 2 * np.sqrt(3) * s))   # sigma is per axis
    if times is not None:
        out["median_ms_per_frame"] = float(np.median(times) * 1000)
    return out


def main():
    import cv2

    from mapper.camera import Camera
    from ramdesign.config import DesignConfig
    from ramdesign.design_cmd import design_summary
    from ramdesign.markermap import MarkerMap

    cv2.setNumThreads(1)
    ap = argparse.ArgumentParser()
    ap.add_argument("--json")
    args = ap.parse_args()
    OUT.mkdir(parents=True, exist_ok=True)
    d = OUT / "design_default"
    if not (d / "design.json").exists():
        d.mkdir(parents=True, exist_ok=True)
        cfg = DesignConfig().validate()
        cfg.design_map().save(d / "design.yml")
        (d / "design.json").write_text(json.dumps(design_summary(cfg, 0.0, [], [], 0)))
    sim = OUT / "sim_stations5x30"
    if not (sim / "truth.json").exists():
        subprocess.run([*RAM, "simulate", "--design", str(d / "design.yml"), "--trajectory", "stations", "--frames",
                        "150", "--seed", "3", "--target-seed", "0", "--out", str(sim), "--force", "--quiet"], check=True)
    truth = json.loads((sim / "truth.json").read_text())
    true_corners = {int(k): np.array(v) for k, v in truth["markers"].items()}
    true_map = MarkerMap.load(sim / "truth_map.yml")
    cam = Camera.load(sim / "camera.yml")
    res = {}
    maps = {"true_map": true_map}
    orbit_map = OUT / "map_orbit450.yml"
    if not orbit_map.exists():
        raise SystemExit("run bench/bench_map.py first: it measures the map this benchmark tracks with")
    maps["mapped_by_ram_map"] = MarkerMap.load(orbit_map)
    from estimator.baseline import opencv_track

    for name, mm in maps.items():
        p_ours, t_ours, sig = ours(sim / "video.avi", mm, cam)
        p_det, t_det, sig_det = ours(sim / "video.avi", mm, cam, predict=False)
        p_cv, t_cv = opencv_track(frames_of(sim / "video.avi"), mm, cam)
        res[name] = {"ours": score(p_ours, truth["frames"], mm, true_corners, sig, t_ours),
                     "ours_detecting_every_frame": score(p_det, truth["frames"], mm, true_corners, sig_det, t_det),
                     "baseline_opencv": score(p_cv, truth["frames"], mm, true_corners, times=t_cv)}
        res[name]["ours"]["mean_ms_per_frame"] = float(np.mean(t_ours) * 1000)
        res[name]["baseline_opencv"]["mean_ms_per_frame"] = float(np.mean(t_cv) * 1000)
    # (sim_orbit450 is seed 0: the same fabricated target as these stations, --target-seed 0)
    # the whole command, as a user runs it, against the plain OpenCV script on the same video; alternated,
    # because the machine's speed drifts over seconds
    args_io = [str(sim / "video.avi"), "--map", str(sim / "truth_map.yml"), "--camera", str(sim / "camera.yml")]
    runs = {"ram_estimate": [], "opencv_script": []}
    for _ in range(5):
        t = time.perf_counter()
        subprocess.run([*RAM, "estimate", *args_io, "--out", str(OUT / "poses_stations.csv"), "--force", "--quiet"],
                       check=True)
        runs["ram_estimate"].append(time.perf_counter() - t)
        t = time.perf_counter()
        subprocess.run([sys.executable, str(ROOT / "bench" / "opencv_estimate.py"), *args_io, "--out",
                        str(OUT / "poses_stations_opencv.csv")], check=True)
        runs["opencv_script"].append(time.perf_counter() - t)
    res["command_s"] = {k: float(np.median(v)) for k, v in runs.items()}
    res["command_s"]["runs"] = runs
    res["command_s"]["ratio_opencv_over_ours"] = res["command_s"]["opencv_script"] / res["command_s"]["ram_estimate"]
    print(json.dumps(res, indent=2))
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=2))


if __name__ == "__main__":
    main()
