"""Mapper benchmark: ``ram map`` against OpenCV's corners through the same bundle adjustment, on synthetic
videos with exact truth, for every camera profile of ``common.CAMERA_RUNS``.

Ours is the whole ``ram map`` command (tone-invariant corners, weights, auto intrinsics), timed as a user runs
it. The baselines are OpenCV's ArUco corners (CORNER_REFINE_SUBPIX, and CORNER_REFINE_APRILTAG, the better
of the two for offline mapping) through our same initialisation and bundle adjustment, so the difference is
the corners. Scores: RMS distance of all mapped corners from the truth after a rigid alignment (mm), scale
error (ppm), coverage of the reported 2-sigma (3D Mahalanobis, 95.45 % level), time. Then other scenes on
the webcam profile, and how the mapping time grows with the number of frames. Videos are cached in
outputs/bench/.

``--against DIR`` times another checkout of this project instead (a ``git worktree`` of an earlier commit: the
one an issue's figures were measured on, say) against this one, the two ``ram map`` commands alternating on
each camera's orbit for ``--rounds`` rounds, with both maps scored against the truth: a peer that cannot be run
here (MarkerMapper) is compared through a ratio the issue measured against that code, in the same run as ours.

    python bench/bench_map.py [--cameras linear,webcam] [--quick] [--json out.json]
    python bench/bench_map.py --cameras webcam,linear --against /tmp/old [--rounds 8]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import CHI2_3D_2SIGMA, OUT, RAM, design, mapped, orbit, runs_arg, simulate, video  # noqa: E402

SCENES = {
    # name: (design kwargs, simulate args); webcam profile (the default)
    "handheld450": ({}, ["--trajectory", "handheld", "--frames", "450"]),
    "edge80_6x6": (dict(edge_mm=80.0, marker_mm=62.0, dictionary="DICT_6X6_250", first_id=20),
                   ["--trajectory", "orbit", "--frames", "450", "--distance-m", "0.35,0.7"]),
    "far_noisy": ({}, ["--trajectory", "orbit", "--frames", "450", "--distance-m", "0.7,1.2", "--noise-sigma-dn", "3",
                       "--seed", "5"]),
}
BASELINES = ("subpix", "apriltag")


def score(mm, truth: dict[int, np.ndarray], cov: dict | None = None) -> dict:
    from mapper.sim.scoring import map_errors

    e = map_errors(mm, truth)
    out = {k: e[k] for k in ("rms_mm", "scale_ppm", "markers")}
    if cov is not None:
        R = e["R_truth_map"]
        d2 = []
        for k, i in enumerate(e["ids"]):
            c = np.einsum("ij,kjl,ml->kim", R, np.array(cov[str(i)]["corner_covariance_mm2"]), R)
            for j in range(4):
                err = e["errors_m"][4 * k + j] * 1000
                d2.append(err @ np.linalg.pinv(c[j]) @ err)
        out["coverage_2sigma"] = float(np.mean(np.array(d2) < CHI2_3D_2SIGMA))
        out["median_mahalanobis2"] = float(np.median(d2))
    return out


def true_markers(sim: Path) -> dict[int, np.ndarray]:
    """Each marker's true corners (4,3) m in a simulated scene, from its truth.json."""
    return {int(k): np.array(v) for k, v in json.loads((sim / "truth.json").read_text())["markers"].items()}


def timed_map(sim: Path, out: Path, *, marker_mm: str = "88", extra: tuple[str, ...] = (),
              cwd: Path | None = None) -> float:
    """Seconds of one whole ``ram map`` command on ``sim``'s video, run from ``cwd`` (another checkout's
    code, ``against``), writing ``out``."""
    t = time.perf_counter()
    subprocess.run([*RAM, "map", str(video(sim)), "--camera", str(sim / "camera.yml"), "--marker-mm", marker_mm,
                    *extra, "--out", str(out), "--force", "--quiet"], check=True, cwd=cwd)
    return time.perf_counter() - t


def measure(sim: Path, design_yml: Path, out: Path) -> dict:
    """Ours (the command) and the baselines (in-process) on one simulated video."""
    from mapper.camera import Camera
    from mapper.detection.detect import detect_all
    from mapper.detection.video import open_video
    from mapper.solve.mapping import MapperConfig, build_map
    from ramdesign.dictionaries import resolve_dictionary
    from ramdesign.markermap import MarkerMap

    truth = true_markers(sim)
    dmap = MarkerMap.load(design_yml)
    marker_mm = dmap.marker_side_m(dmap.ids[0]) * 1000
    ours_s = timed_map(sim, out, marker_mm=f"{marker_mm:.6f}", extra=("--dictionary", dmap.dictionary))
    side = json.loads(out.with_suffix(".json").read_text())
    res = {"ours": score(MarkerMap.load(out), truth, side["markers"]) | {
        "time_s": ours_s, "frames_used": side["frames_used"], "intrinsics_refined": side["intrinsics"]["refined"]}}
    cam = Camera.load(sim / "camera.yml")
    for method in BASELINES:
        t = time.perf_counter()
        dets = detect_all(open_video(video(sim)), cam, resolve_dictionary(dmap.dictionary), refine=False,
                          progress=False, detector_corners=method)
        r = build_map(dets, cam, MapperConfig(marker_m=marker_mm / 1000, use_refined_corners=False))
        res[f"opencv_{method}"] = score(r.marker_map(dmap.dictionary, marker_mm / 1000), truth) | {
            "time_s": time.perf_counter() - t}
    res["rms_ratio_apriltag_over_ours"] = res["opencv_apriltag"]["rms_mm"] / res["ours"]["rms_mm"]
    return res


def against(other: Path, runs: list[str], rounds: int) -> dict:
    """This checkout's ``ram map`` and ``other``'s, alternating, on each camera's 450-frame orbit: each run's
    wall time, the median of the paired ratios (ours over other's) and both maps' scores. ``other`` runs from
    its own folder (``python -m`` puts it first on the path, ahead of this project's editable install)."""
    from ramdesign.markermap import MarkerMap

    here = Path(__file__).resolve().parents[1]
    out: dict = {"other": str(other)}
    for cwd in (here, other):        # untimed: a checkout's first run may compile its kernels
        timed_map(orbit(runs[0]), OUT / "map_against_warm-up.yml", cwd=cwd)
    for run in runs:
        sim = orbit(run)
        truth = true_markers(sim)
        times: dict[str, list[float]] = {"ours": [], "other": []}
        maps = {}
        for r in range(rounds):
            for who, cwd in (("ours", here), ("other", other)):
                maps[who] = OUT / f"map_against_{who}.yml"
                times[who].append(timed_map(sim, maps[who], cwd=cwd))
            print(f"   {run} round {r + 1}: ours {times['ours'][-1]:.2f} s, other {times['other'][-1]:.2f} s",
                  file=sys.stderr, flush=True)
        ratios = np.array(times["ours"]) / np.array(times["other"])
        out[run] = {"time_s": times, "ratio_median": float(np.median(ratios)),
                    "ratio_range": [float(ratios.min()), float(ratios.max())],
                    **{f"{who}_map": score(MarkerMap.load(m), truth) for who, m in maps.items()}}
    return out


def scaling(frames_list: list[int]) -> dict:
    dyml = design()
    out = {}
    for n in frames_list:
        sim = simulate(f"orbit{n}_scaling", dyml, ["--trajectory", "orbit", "--frames", str(n), "--seed", "11"])
        m = OUT / f"map_scaling_{n}.yml"
        dt = timed_map(sim, m)
        side = json.loads(m.with_suffix(".json").read_text())
        out[n] = {"time_s": dt, "ms_per_frame": dt / n * 1000, "bundle_s": side["timings_s"]["bundle_s"]}
    return out


def main() -> None:
    import os
    import platform

    ap = argparse.ArgumentParser()
    ap.add_argument("--cameras", help="camera runs to measure (default: all of common.CAMERA_RUNS)")
    ap.add_argument("--quick", action="store_true", help="no other scenes; scaling 100/450")
    ap.add_argument("--against", type=Path, metavar="DIR",
                    help="time another checkout's ram map against this one's instead (module docstring)")
    ap.add_argument("--rounds", type=int, default=8, help="alternating rounds a camera with --against")
    ap.add_argument("--json")
    args = ap.parse_args()
    OUT.mkdir(parents=True, exist_ok=True)
    res: dict = {"machine": f"{platform.machine()} {os.cpu_count()} cores", "cameras": {}}
    if args.against is not None:
        if not (args.against / "estimator" / "main.py").is_file():
            sys.exit(f"--against {args.against}: not a checkout of this project (no estimator/main.py)")
        res["against"] = against(args.against.resolve(), runs_arg(args.cameras), args.rounds)
        print(json.dumps(res, indent=2))
        if args.json:
            Path(args.json).write_text(json.dumps(res, indent=2))
        return
    for run in runs_arg(args.cameras):
        print(f"== map, camera {run}", file=sys.stderr, flush=True)
        res["cameras"][run] = measure(orbit(run), design(), mapped(run))
    if not args.quick:
        for name, (kwargs, sim_args) in SCENES.items():
            dyml = design(name if kwargs else "default", kwargs)
            res.setdefault("scenes", {})[name] = measure(simulate(name, dyml, sim_args), dyml, OUT / f"map_{name}.yml")
    res["scaling"] = scaling([100, 450] if args.quick else [100, 450, 2000])
    print(json.dumps(res, indent=2))
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=2))


if __name__ == "__main__":
    main()
