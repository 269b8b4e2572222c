"""Tracking benchmark: ``ram estimate`` against a plain OpenCV pipeline at five static stations, for every
camera profile of ``common.CAMERA_RUNS``, and ours with ``--tone-curve`` (the camera's tone curve measured
and undone) beside it.

The as-built default target at five stations 1.15-1.91 m from the thesis's webcam, 30 frames each with
fresh noise (like the thesis's P1-P5), through each camera's processing. Scored on the target's centroid
against the truth: per-frame median error, every station's barycentre error, rotation, per-frame time on one
core, and how well the reported covariance covers the true error (the centroid's 3D Mahalanobis
distance). Estimated once with the true map, and once end to end with a map measured by ``ram map`` from
the same camera's orbit video (bench_map.py). Baselines in
the same run: OpenCV's ArUco detector with SUBPIX or APRILTAG corners, SQPnP on all corners, then
solvePnPRefineLM; for the whole command (webcam only), that pipeline as the standalone script a user would
write (``bench/opencv_estimate.py``), timed against ``ram estimate`` on the same video in alternating runs
(median of five each).

    python bench/bench_estimate.py [--cameras linear,webcam] [--json out.json]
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

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import CHI2_3D_2SIGMA, OUT, RAM, ROOT, mapped, orbit, runs_arg, stations, video  # noqa: E402


def frames_of(path: Path):
    import cv2

    cap = cv2.VideoCapture(str(path))
    while True:
        ok, f = cap.read()
        if not ok:
            break
        yield cv2.cvtColor(f, cv2.COLOR_BGR2GRAY)


def ours(path, mm, cam, predict=True, tone_curve=False):
    from estimator.tracker import Tracker

    tr = Tracker(mm, cam)
    tr.track(0, next(frames_of(path)))            # loads the compiled kernels: a one-off, not a frame's cost
    tr = Tracker(mm, cam, predict=predict, tone_curve=tone_curve)
    out, times, covs = [], [], []
    for k, g in tr.primed(enumerate(frames_of(path))):    # as ram estimate: the site blur first
        t = time.perf_counter()
        res = tr.track(k, g)
        times.append(time.perf_counter() - t)
        out.append(res.pose.T_cam_map if res.pose else None)
        covs.append(res.pose.cov if res.pose else None)
    return out, times, covs


def score(poses, truth_frames, mm, truth, covs=None, times=None):
    """The poses' errors (``centroid_errors``); with ``covs``, the share of frames whose centroid error lies
    within its reported 2-sigma ellipsoid (3D Mahalanobis, 95.45 % level) and the median squared distance
    (2.37 for honest Gaussian errors)."""
    from estimator.baseline import centroid_errors

    out = centroid_errors(poses, truth_frames, mm, truth, covs)
    out.pop("per_frame_mm")
    if covs is not None:
        d2 = np.array(out.pop("mahalanobis2"))
        out["coverage_2sigma"] = float(np.mean(d2 < CHI2_3D_2SIGMA))
        out["median_mahalanobis2"] = float(np.median(d2))
    if times is not None:
        out["median_ms_per_frame"] = float(np.median(times) * 1000)
    return out


def profile(path, mm, cam) -> dict:
    """Where a frame's time goes: cumulative ms a frame of the main steps, under cProfile (which inflates
    the Python-level parts a little)."""
    import cProfile
    import pstats

    from estimator.tracker import Tracker

    frames = list(frames_of(path))
    tr = Tracker(mm, cam)
    tr.track(0, frames[0])
    tr = Tracker(mm, cam)
    prof = cProfile.Profile()
    prof.enable()
    for k, g in tr.primed(enumerate(frames)):
        tr.track(k, g)
    prof.disable()
    wanted = {"track": "whole frame", "measure": "corner refinement, all of it",
              "refine_frame": "edge fits and homographies (compiled)",
              "from_prediction": "prediction and code check",
              "detect": "ArUco detection (when the prediction fails)", "estimate_pose": "pose, rejection, covariance",
              "ensure": "rays of new image tiles"}
    out: dict[str, float] = {}
    for (file, _, name), (_, _, _, cum, _) in pstats.Stats(prof).stats.items():
        if name in wanted and (name != "measure" or file.endswith("corners.py")):
            out[wanted[name]] = out.get(wanted[name], 0.0) + cum * 1000 / len(frames)
    return out


def occluders(n_frames: int = 60) -> dict:
    """Stations with a random bar or blob across the target in half the frames (rendered in-process): the
    worst frames show whether markers the occluder corrupts get rejected."""
    from estimator.baseline import opencv_track
    from estimator.tracker import Tracker
    from mapper.camera import thesis_webcam
    from mapper.sim.simulate import SimConfig, Simulator
    from mapper.sim.target import TargetModel
    from ramdesign.config import DesignConfig

    cfg = DesignConfig().validate()
    model = TargetModel.from_map(cfg, cfg.design_map())
    cam = thesis_webcam()
    sim = Simulator(model, cam, SimConfig(trajectory="stations", n_stations=3, frames=n_frames, seed=7,
                                          occluder_prob=0.5))
    frames = [sim.frame(k) for k in range(len(sim))]
    mm = model.true_map()
    c = mm.all_corners_m().mean(axis=0)

    def errors(poses):
        out = []
        for T, (_, t) in zip(poses, frames):
            Tt = np.array(t["T_cam_ram"])
            out.append(np.nan if T is None else
                       float(np.linalg.norm((T[:3, :3] @ c + T[:3, 3]) - (Tt[:3, :3] @ c + Tt[:3, 3])) * 1000))
        return np.array(out)

    res = {}
    for name, predict in (("ours", True), ("ours_detecting_every_frame", False)):
        tr = Tracker(mm, cam, predict=predict)
        poses = [(r.pose.T_cam_map if r.pose else None) for r in (tr.track(k, img) for k, (img, _) in
                                                                  enumerate(frames))]
        e = errors(poses)
        res[name] = {"median_mm": float(np.nanmedian(e)), "max_mm": float(np.nanmax(e)),
                     "frames_without_pose": int(np.isnan(e).sum())}
    e = errors(opencv_track((img for img, _ in frames), mm, cam)[0])
    res["baseline_opencv"] = {"median_mm": float(np.nanmedian(e)), "max_mm": float(np.nanmax(e)),
                              "frames_without_pose": int(np.isnan(e).sum())}
    return res


def whole_command(sim: Path, repeats: int) -> dict:
    """Seconds for ``ram estimate`` and for the plain OpenCV script on one video, as a user runs them: medians
    over alternating runs, because the machine's speed drifts over seconds."""
    args_io = [str(video(sim)), "--map", str(sim / "truth_map.yml"), "--camera", str(sim / "camera.yml")]
    runs = {"ram_estimate": [], "opencv_script": []}
    for _ in range(repeats):
        t = time.perf_counter()
        subprocess.run([*RAM, "estimate", *args_io, "--out", str(OUT / "poses_cmd.csv"), "--force", "--quiet"],
                       check=True)
        runs["ram_estimate"].append(time.perf_counter() - t)
        t = time.perf_counter()
        subprocess.run([sys.executable, str(ROOT / "bench" / "opencv_estimate.py"), *args_io, "--out",
                        str(OUT / "poses_cmd_opencv.csv")], check=True)
        runs["opencv_script"].append(time.perf_counter() - t)
    out = {k: float(np.median(v)) for k, v in runs.items()}
    out["ratio_opencv_over_ours"] = out["opencv_script"] / out["ram_estimate"]
    out["runs"] = runs
    return out


def track(run: str, detect_every_frame: bool) -> dict:
    """Camera ``run``'s five stations, tracked with the true map and with the map ``ram map`` measured from the
    same camera's orbit: ours and the OpenCV baselines (SUBPIX and APRILTAG corners), one core."""
    from estimator.baseline import opencv_track
    from mapper.camera import Camera
    from ramdesign.markermap import MarkerMap

    sim = stations(run)
    truth = json.loads((sim / "truth.json").read_text())
    true_corners = {int(k): np.array(v) for k, v in truth["markers"].items()}
    cam = Camera.load(sim / "camera.yml")
    if not mapped(run).exists():
        raise SystemExit(f"run bench/bench_map.py --cameras '{run}' first: it measures the map this tracks with")
    res = {}
    for name, mm in (("true_map", MarkerMap.load(sim / "truth_map.yml")), ("mapped_by_ram_map", MarkerMap.load(mapped(run)))):
        p_ours, t_ours, cov = ours(video(sim), mm, cam)
        res[name] = {"ours": score(p_ours, truth["frames"], mm, true_corners, cov, t_ours)}
        res[name]["ours"]["mean_ms_per_frame"] = float(np.mean(t_ours) * 1000)
        p_tc, t_tc, cov_tc = ours(video(sim), mm, cam, tone_curve=True)       # ram estimate --tone-curve
        res[name]["ours_tone_curve"] = score(p_tc, truth["frames"], mm, true_corners, cov_tc, t_tc)
        if detect_every_frame:
            p_det, t_det, cov_det = ours(video(sim), mm, cam, predict=False)
            res[name]["ours_detecting_every_frame"] = score(p_det, truth["frames"], mm, true_corners, cov_det, t_det)
        for method in ("subpix", "apriltag"):
            p_cv, t_cv = opencv_track(frames_of(video(sim)), mm, cam, method)
            res[name][f"opencv_{method}"] = score(p_cv, truth["frames"], mm, true_corners, times=t_cv)
    return res


def main():
    import cv2

    from mapper.camera import Camera
    from ramdesign.markermap import MarkerMap

    cv2.setNumThreads(1)
    ap = argparse.ArgumentParser()
    ap.add_argument("--cameras", help="camera runs to measure (default: all of common.CAMERA_RUNS)")
    ap.add_argument("--json")
    args = ap.parse_args()
    OUT.mkdir(parents=True, exist_ok=True)
    res: dict = {"cameras": {}}
    for run in runs_arg(args.cameras):
        print(f"== tracking, camera {run}", file=sys.stderr, flush=True)
        res["cameras"][run] = track(run, detect_every_frame=(run == "webcam"))
    # the default camera only: where a frame's time goes, occluders, and the whole command against the plain
    # OpenCV script on the same video, alternated, because the machine's speed drifts over seconds
    sim = stations("webcam")
    res["profile_ms_per_frame"] = profile(video(sim), MarkerMap.load(sim / "truth_map.yml"),
                                          Camera.load(sim / "camera.yml"))
    res["occluders"] = occluders()
    res["command_s"] = whole_command(sim, 5)
    # a longer video (the 450-frame orbit, moving): start-up weighs less, the per-frame speed more
    res["command_s_orbit450"] = whole_command(orbit("webcam"), 3)
    print(json.dumps(res, indent=2))
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=2))


if __name__ == "__main__":
    main()
