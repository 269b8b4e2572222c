"""Corner bias against the pixel grid: does a marker whose sides lie along the pixel axes keep a bias that a
turned marker averages away?

Why: the far stations' errors are set by each marker's corner bias at that view (0.02-0.09 px, the same in
all 30 frames of a station, so it does not average down), and the worst of them, held-out seed 32's, was not
explained by module size or by any marker being inconsistent with its own covariance. An edge fit samples
the edge's profile at the pixel centres: along a side turned by theta from a pixel axis the sub-pixel phase
runs through L sin(theta) cycles (L the side in px), so any error of the profile's shape that depends on the
phase (demosaicing's 2 x 2 pattern, JPEG's 8 x 8 blocks, a tone curve sampled at one offset) averages out
along a turned side and not along an aligned one.

Per station video (the benchmark's camera runs and the held-out seeds), every frame detected and refined as
``ram estimate`` does (the pixel sites' blur measured first), each (station, marker) with at least 10 refined
frames: its bias (the mean corner error over its frames against the simulator's exact corners, RMS over the
four corners), its corners' scatter about it and the refiner's reported sigma (per corner, both axes, as the
scatter), by the fewest phase cycles along any of its four sides.

``--steps webcam`` also renders each step of a profile's processing alone on those stations (the steps of
``bench_ablation.py``), to find which step leaves the bias.

    python bench/bench_phase_bias.py [--cameras linear,webcam] [--seeds 31-38] [--steps webcam] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_heldout import seeds_arg  # noqa: E402
from common import OUT, runs_arg, stations  # noqa: E402

BINS = ((0.0, 1.0, "under 1 cycle (aligned)"), (1.0, 4.0, "1-4 cycles"), (4.0, 16.0, "4-16 cycles"),
        (16.0, np.inf, "16 cycles and more (turned)"))


def fewest_cycles(corners_px: np.ndarray) -> float:
    """The fewest sub-pixel phase cycles along any side of a marker (4,2) px: L sin(angle to the nearest axis)."""
    sides = np.roll(corners_px, -1, axis=0) - corners_px
    ang = np.arctan2(sides[:, 1], sides[:, 0]) % (np.pi / 2)
    return float(np.min(np.linalg.norm(sides, axis=1) * np.sin(np.minimum(ang, np.pi / 2 - ang))))


def measure(sim: Path) -> list[dict]:
    """``bias_rows`` of a simulated station video."""
    from mapper.camera import Camera
    from mapper.detection.video import open_video

    truth = json.loads((sim / "truth.json").read_text())["frames"]
    return bias_rows(list(open_video(sim / "video.avi").frames()), truth, Camera.load(sim / "camera.yml"))


def bias_rows(frames: list, truth: list[dict], cam) -> list[dict]:
    """Per (station, marker) with 10 refined frames or more: its bias, scatter, reported sigma, fewest
    phase cycles and module size; frames (k, grey) and their truth (``corners_px``, ``station``)."""
    from mapper.detection import site_blur
    from mapper.detection.corners import EdgeRefiner
    from mapper.detection.detect import detect_one, make_detector
    from ramdesign.dictionaries import resolve_dictionary

    d = resolve_dictionary("ARUCO_MIP_36h12")
    ref, det = EdgeRefiner.for_camera(cam, d), make_detector(d)

    def found(gray):
        fd = detect_one(0, gray, det, None, None)
        return fd.ids, fd.corners

    site_blur.primed(ref, iter(frames[:site_blur.SAMPLE_FRAMES]), found)
    errs: dict[tuple[int, int], list] = {}
    for (k, gray), t in zip(frames, truth):
        fd = detect_one(k, gray, det, ref, None)
        for i, c, ok, s in zip(fd.ids, fd.corners, fd.refined, fd.sigma_px):
            true = t["corners_px"].get(str(i))
            if ok and true is not None:
                errs.setdefault((int(t["station"]), int(i)), []).append((c - np.asarray(true), np.asarray(true), s))
    rows = []
    for (station, marker), v in errs.items():
        if len(v) < 10:
            continue
        e = np.array([x[0] for x in v])
        b = e.mean(axis=0)
        rows.append({"station": station, "marker": marker, "frames": len(v),
                     "bias_px": float(np.sqrt(np.mean(np.sum(b ** 2, axis=1)))),
                     "scatter_px": float(np.sqrt(np.mean(np.sum((e - b) ** 2, axis=2)))),
                     "sigma_px": float(np.sqrt(2.0 * np.mean([x[2] ** 2 for x in v]))),
                     "cycles": fewest_cycles(v[0][1]), "module_px": float(np.mean(np.linalg.norm(
                         np.roll(v[0][1], -1, axis=0) - v[0][1], axis=1)) / 8.0)})
    return rows


def steps(profile: str) -> dict[str, list[dict]]:
    """``bias_rows`` of each step of ``profile``'s processing alone (``bench_ablation.variants``), rendered
    in-process on ``bench_estimate.py``'s stations (its as-built target, seed 0, 150 frames)."""
    from bench_ablation import grey_of, variants
    from common import design

    from mapper.camera import thesis_webcam
    from mapper.sim.simulate import SimConfig, Simulator
    from mapper.sim.simulate_cmd import as_built
    from mapper.sim.target import TargetModel

    cam = thesis_webcam()
    sim_cfg = SimConfig(trajectory="stations", frames=150, seed=0, target_seed=0)
    sim = Simulator(as_built(TargetModel.from_design(design()), sim_cfg), cam, sim_cfg)
    out = {}
    for name, (proc, quality) in variants(profile).items():
        sim.processing, sim._wb_gains = proc, np.ones(3)         # exact white balance: the step alone
        frames, truth = [], []
        for k in range(len(sim)):
            img, t = sim.camera_image(k)
            frames.append((k, grey_of(img, quality, "luma")))
            truth.append(t)
        print(f"== phase bias, {profile}'s step: {name}", file=sys.stderr, flush=True)
        out[f"{profile}'s step: {name}"] = bias_rows(frames, truth, cam)
    return out


def table(rows: list[dict]) -> dict:
    out = {}
    for lo, hi, name in BINS:
        sel = [r for r in rows if lo <= r["cycles"] < hi]
        if sel:
            out[name] = {"markers": len(sel), "bias_rms_px": float(np.sqrt(np.mean([r["bias_px"] ** 2 for r in sel]))),
                         "scatter_rms_px": float(np.sqrt(np.mean([r["scatter_px"] ** 2 for r in sel]))),
                         "reported_rms_px": float(np.sqrt(np.mean([r["sigma_px"] ** 2 for r in sel]))),
                         "module_px_median": float(np.median([r["module_px"] for r in sel]))}
    return out


def main() -> None:
    import cv2

    cv2.setNumThreads(1)
    ap = argparse.ArgumentParser()
    ap.add_argument("--cameras", help="camera runs (default: all of common.CAMERA_RUNS)")
    ap.add_argument("--seeds", default="", help="held-out camera seeds too, e.g. 31-38 (their station videos "
                                                "as bench_heldout.py made them)")
    ap.add_argument("--steps", help="also each step of this profile's processing alone (webcam, phone, filmic), "
                                    "rendered in-process on the stations")
    ap.add_argument("--json")
    args = ap.parse_args()
    scenes = {run: stations(run) for run in runs_arg(args.cameras)}
    for s in seeds_arg(args.seeds) if args.seeds else []:
        sim = OUT / f"sim_heldout_stations5x30_{s}"
        if not (sim / "truth.json").exists():
            sys.exit(f"{sim} not found: run bench/bench_heldout.py --seeds {s} first")
        scenes[f"held-out seed {s}"] = sim
    res = {}
    found = {}
    for name, sim in scenes.items():
        print(f"== phase bias, {name}", file=sys.stderr, flush=True)
        found[name] = measure(sim)
    if args.steps:
        found |= steps(args.steps)
    for name, rows in found.items():
        res[name] = {"bins": table(rows), "markers": rows}
        print(f"== {name}", file=sys.stderr, flush=True)
        for b, v in res[name]["bins"].items():
            print(f"   {b:28s} {v['markers']:3d} markers: bias {v['bias_rms_px']:.4f} px RMS, scatter "
                  f"{v['scatter_rms_px']:.4f} px (reported {v['reported_rms_px']:.4f}), modules "
                  f"{v['module_px_median']:.1f} px", file=sys.stderr, flush=True)
    print(json.dumps({k: v["bins"] for k, v in res.items()}, indent=2))
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=2))


if __name__ == "__main__":
    main()
