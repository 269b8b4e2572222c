"""Held-out cameras: the whole chain (``ram map`` from an orbit, then tracking five stations with that map) on
cameras drawn at random from seeds no one has looked at before running this, against the issue's goals.

Why: ``bench_map.py`` and ``bench_estimate.py`` hold two random cameras (seeds 21 and 22) beside the named
profiles, and two draws say little about the next camera. Each seed here draws a whole camera from
``camera_processing.random_camera`` (tone curve a random monotone spline on a power law with a pedestal and
an S-shaped boost, one of three demosaics, white-balance error, sharpening or none, JPEG 60-95) and a fresh
orbit and station video of the default as-built target. Per seed: the map's RMS and scale against the truth
and the coverage of its reported 2-sigma; the stations' median and worst barycentre error, rotation and the
pose's 2-sigma coverage; and, in the same run, OpenCV's APRILTAG corners through SQPnP and LM with the true map
(the tracking baseline; the mapping baseline is in ``bench_map.py``, 20-150x behind on every profile).

    python bench/bench_heldout.py [--seeds 31-38] [--json out.json]
"""

from __future__ import annotations

import os

for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[var] = "1"

import argparse  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_estimate import frames_of, ours  # noqa: E402
from bench_estimate import score as score_poses  # noqa: E402
from bench_map import score as score_map  # noqa: E402
from bench_map import timed_map  # noqa: E402
from common import OUT, design, heldout_orbit, heldout_stations, seeds_arg, video  # noqa: E402

# the goals for each non-linear camera (map from a 300-450 frame orbit; stations at 1.2-1.9 m)
GOALS = {"map_rms_mm": 0.03, "map_scale_ppm": 100.0, "median_mm": 0.3, "worst_barycentre_mm": 0.2,
         "rotation_deg": 0.02}


def one_seed(seed: int) -> dict:
    from estimator.baseline import opencv_track
    from mapper.camera import Camera
    from ramdesign.markermap import MarkerMap

    dyml = design()
    orb, sta = heldout_orbit(seed), heldout_stations(seed)
    truth_o = json.loads((orb / "truth.json").read_text())
    truth = {int(k): np.array(v) for k, v in truth_o["markers"].items()}
    dmap = MarkerMap.load(dyml)
    out = OUT / f"map_heldout_{seed}.yml"
    map_s = timed_map(orb, out, marker_mm=f"{dmap.marker_side_m(dmap.ids[0]) * 1000:.6f}",
                      extra=("--dictionary", dmap.dictionary))
    side = json.loads(out.with_suffix(".json").read_text())
    res: dict = {"camera": truth_o["camera_processing"],
                 "map": score_map(MarkerMap.load(out), truth, side["markers"]) | {"time_s": map_s}}
    truth_s = json.loads((sta / "truth.json").read_text())
    cam = Camera.load(sta / "camera.yml")
    for name, mm in (("mapped_by_ram_map", MarkerMap.load(out)), ("true_map", MarkerMap.load(sta / "truth_map.yml"))):
        p, t_, cov = ours(video(sta), mm, cam)
        res[name] = score_poses(p, truth_s["frames"], mm, truth, cov, t_)
    mm = MarkerMap.load(sta / "truth_map.yml")
    p_cv, t_cv = opencv_track(frames_of(video(sta)), mm, cam, "apriltag")
    res["opencv_apriltag_true_map"] = score_poses(p_cv, truth_s["frames"], mm, truth, times=t_cv)
    r = res["mapped_by_ram_map"]
    res["goals_met"] = {"map_rms_mm": res["map"]["rms_mm"] <= GOALS["map_rms_mm"],
                        "map_scale_ppm": abs(res["map"]["scale_ppm"]) <= GOALS["map_scale_ppm"],
                        "median_mm": r["per_frame_median_mm"] <= GOALS["median_mm"],
                        "worst_barycentre_mm": r["max_barycentre_error_mm"] <= GOALS["worst_barycentre_mm"],
                        "rotation_deg": r["rotation_median_deg"] <= GOALS["rotation_deg"]}
    return res


def main() -> None:
    import cv2

    cv2.setNumThreads(1)
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", default="31-38", help="camera seeds, e.g. 31-38 or 31,35 (default 31-38)")
    ap.add_argument("--json")
    args = ap.parse_args()
    OUT.mkdir(parents=True, exist_ok=True)
    res: dict = {"goals": GOALS, "seeds": {}}
    for s in seeds_arg(args.seeds):
        print(f"== held-out camera, seed {s}", file=sys.stderr, flush=True)
        res["seeds"][str(s)] = one_seed(s)
        print(json.dumps(res["seeds"][str(s)], indent=1), file=sys.stderr, flush=True)
    print(json.dumps(res, indent=2))
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=2))


if __name__ == "__main__":
    main()
