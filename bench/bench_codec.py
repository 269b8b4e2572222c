"""Through an inter-frame codec: the whole chain on videos written as H.264 (``ram simulate --h264-crf``)
instead of MJPEG, the same scenes, camera and target as the other benchmarks' (the 450-frame orbit and the
five stations), at several constant rate factors. Phones, action cameras and many webcams record H.264, whose errors are
correlated along an edge, across a marker and from frame to frame (``mapper/sim/encoders.py``), where every
other benchmark's video is per-frame JPEG.

Per camera and CRF (and the MJPEG video of the same camera as the reference row, in the same run): the corners
(ours and OpenCV APRILTAG on the same markers, ``bench_corners.measure``), the map (``ram map``, and OpenCV
APRILTAG's corners through our bundle adjustment, ``bench_map.measure``) and the stations tracked with ``ram
map``'s map and with the true one (ours; OpenCV APRILTAG with the true map).

    python bench/bench_codec.py [--cameras webcam] [--crfs 18,23,28] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import OUT, camera_args, design, orbit, runs_arg, simulate, slug, stations, video  # noqa: E402


def scenes(run: str, crf: int | None) -> tuple[Path, Path]:
    """(orbit, stations) of camera ``run``: the MJPEG ones of the other benchmarks, or H.264 at ``crf``."""
    if crf is None:
        return orbit(run), stations(run)
    tag = f"{slug(run)}_h264crf{crf}"
    h264 = [*camera_args(run), "--target-seed", "0", "--h264-crf", str(crf)]
    return (simulate(f"orbit450_{tag}", design(), ["--trajectory", "orbit", "--frames", "450", *h264]),
            simulate(f"stations5x30_{tag}", design(), ["--trajectory", "stations", "--frames", "150", *h264]))


def tracking(sta: Path, map_yml: Path) -> dict:
    """The stations ``sta`` tracked: ours with ``map_yml`` and with the true map, OpenCV APRILTAG with the
    true map."""
    from bench_estimate import frames_of, ours, score
    from estimator.baseline import opencv_track
    from mapper.camera import Camera
    from ramdesign.markermap import MarkerMap

    truth = json.loads((sta / "truth.json").read_text())
    corners = {int(k): np.array(v) for k, v in truth["markers"].items()}
    cam = Camera.load(sta / "camera.yml")
    true_map = MarkerMap.load(sta / "truth_map.yml")
    res = {}
    for name, mm in (("mapped_by_ram_map", MarkerMap.load(map_yml)), ("true_map", true_map)):
        p, t, cov = ours(video(sta), mm, cam)
        res[name] = score(p, truth["frames"], mm, corners, cov, t)
    p, t = opencv_track(frames_of(video(sta)), true_map, cam, "apriltag")
    res["opencv_apriltag_true_map"] = score(p, truth["frames"], true_map, corners, times=t)
    return res


def one(run: str, crf: int | None) -> dict:
    """Corners, map and stations of camera ``run`` through MJPEG (``crf`` None) or H.264 at ``crf``."""
    from bench_corners import measure as corners
    from bench_map import measure as mapping

    orb, sta = scenes(run, crf)
    out = OUT / f"map_codec_{slug(run)}_{'mjpeg' if crf is None else f'h264crf{crf}'}.yml"
    frames = len(json.loads((orb / "truth.json").read_text())["frames"])
    bits = video(orb).stat().st_size * 8 / frames * 30 / 1e6
    res = {"video": video(orb).name, "mbit_per_s_at_30_fps": bits, "corners": corners(orb),
           "map": mapping(orb, design(), out)}
    res["tracking"] = tracking(sta, out)
    return res


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--cameras", default="webcam", help="camera runs (common.CAMERA_RUNS; default webcam)")
    ap.add_argument("--crfs", default="18,23,28", help="H.264 constant rate factors (default 18,23,28)")
    ap.add_argument("--json")
    args = ap.parse_args()
    res: dict = {}
    for run in runs_arg(args.cameras):
        for crf in [None, *(int(c) for c in args.crfs.split(","))]:
            name = f"{run}, {'MJPEG' if crf is None else f'H.264 CRF {crf}'}"
            print(f"== codec, {name}", file=sys.stderr, flush=True)
            res[name] = one(run, crf)
    print(json.dumps(res, indent=2))
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=2))


if __name__ == "__main__":
    main()
