"""Mapper benchmark: ``ram map`` against a plain OpenCV pipeline on synthetic videos with exact truth.

Both run in this same process on the same detections' videos: ours (edge-fit corners + our bundle
adjustment, timed as the whole ``ram map`` command) and the baseline (OpenCV's sub-pixel corners through
the same initialisation and bundle adjustment). Scores: RMS distance of all mapped corners from the truth
after a rigid alignment (mm), scale error (ppm), coverage of the reported 2-sigma, time. Also how the
mapping time grows with the number of frames. Videos are cached in outputs/bench/.

    python bench/bench_map.py [--quick] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "outputs" / "bench"
RAM = [sys.executable, "-m", "estimator.main"]

VARIANTS = {
    # name: (design kwargs, simulate args)
    "orbit450": ({}, ["--trajectory", "orbit", "--frames", "450"]),
    "handheld450": ({}, ["--trajectory", "handheld", "--frames", "450"]),
    "edge80_6x6": (dict(edge_mm=80.0, marker_mm=62.0, dictionary="DICT_6X6_250", first_id=20),
                   ["--trajectory", "orbit", "--frames", "450", "--distance-m", "0.35,0.7"]),
    "far_noisy": ({}, ["--trajectory", "orbit", "--frames", "450", "--distance-m", "0.7,1.2", "--noise-sigma-dn", "3",
                       "--seed", "5"]),
}


def design(name: str, kwargs: dict) -> Path:
    from ramdesign.config import DesignConfig
    from ramdesign.design_cmd import design_summary

    d = OUT / f"design_{name}"
    if not (d / "design.json").exists():
        d.mkdir(parents=True, exist_ok=True)
        cfg = DesignConfig(**kwargs).validate()
        cfg.design_map().save(d / "design.yml")
        (d / "design.json").write_text(json.dumps(design_summary(cfg, 0.0, [], [], 0)))
    return d / "design.yml"


def simulate(name: str, design_yml: Path, args: list[str]) -> Path:
    sim = OUT / f"sim_{name}"
    if not (sim / "truth.json").exists():
        subprocess.run([*RAM, "simulate", "--design", str(design_yml), *args, "--out", str(sim), "--force",
                        "--quiet"], check=True)
    return sim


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
        out["coverage_2sigma"] = float(np.mean(np.array(d2) < 8.02))
    return out


def run_variant(name: str, kwargs: dict, args: list[str]) -> dict:
    from mapper.camera import Camera
    from mapper.detection.detect import detect_all
    from mapper.detection.video import open_video
    from mapper.solve.mapping import MapperConfig, build_map
    from ramdesign.dictionaries import resolve_dictionary
    from ramdesign.markermap import MarkerMap

    dyml = design(name if kwargs else "default", kwargs)
    sim = simulate(name, dyml, args)
    truth = {int(k): np.array(v) for k, v in json.loads((sim / "truth.json").read_text())["markers"].items()}
    dmap = MarkerMap.load(dyml)
    marker_mm = dmap.marker_side_m(dmap.ids[0]) * 1000
    out = OUT / f"map_{name}.yml"
    t = time.perf_counter()
    subprocess.run([*RAM, "map", str(sim / "video.avi"), "--camera", str(sim / "camera.yml"), "--marker-mm",
                    f"{marker_mm:.6f}", "--dictionary", dmap.dictionary, "--out", str(out), "--force", "--quiet"],
                   check=True)
    ours_s = time.perf_counter() - t
    side = json.loads(out.with_suffix(".json").read_text())
    ours = score(MarkerMap.load(out), truth, side["markers"]) | {"time_s": ours_s,
                                                                 "frames_used": side["frames_used"]}
    cam = Camera.load(sim / "camera.yml")
    t = time.perf_counter()
    dets = detect_all(open_video(sim / "video.avi"), cam, resolve_dictionary(dmap.dictionary), refine=False,
                      progress=False)
    res = build_map(dets, cam, MapperConfig(marker_m=marker_mm / 1000, use_refined_corners=False))
    base_s = time.perf_counter() - t
    base = score(res.marker_map(dmap.dictionary, marker_mm / 1000), truth) | {"time_s": base_s}
    return {"ours": ours, "baseline_opencv": base,
            "rms_ratio_baseline_over_ours": base["rms_mm"] / ours["rms_mm"]}


def scaling(frames_list: list[int]) -> dict:
    dyml = design("default", {})
    out = {}
    for n in frames_list:
        sim = simulate(f"orbit{n}_scaling", dyml, ["--trajectory", "orbit", "--frames", str(n), "--seed", "11"])
        m = OUT / f"map_scaling_{n}.yml"
        t = time.perf_counter()
        subprocess.run([*RAM, "map", str(sim / "video.avi"), "--camera", str(sim / "camera.yml"), "--marker-mm",
                        "88", "--out", str(m), "--force", "--quiet"], check=True)
        dt = time.perf_counter() - t
        side = json.loads(m.with_suffix(".json").read_text())
        out[n] = {"time_s": dt, "ms_per_frame": dt / n * 1000, "bundle_s": side["timings_s"]["bundle_s"]}
    return out


def main() -> None:
    import os
    import platform

    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="only the orbit450 variant, scaling 100/450")
    ap.add_argument("--json")
    args = ap.parse_args()
    OUT.mkdir(parents=True, exist_ok=True)
    names = ["orbit450"] if args.quick else list(VARIANTS)
    res = {"machine": f"{platform.machine()} {os.cpu_count()} cores",
           "variants": {n: run_variant(n, *VARIANTS[n]) for n in names},
           "scaling": scaling([100, 450] if args.quick else [100, 450, 2000])}
    print(json.dumps(res, indent=2))
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=2))


if __name__ == "__main__":
    main()
