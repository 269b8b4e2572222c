"""Renderer benchmark: frames per second at 1280x720 on one core, and edge bias, against plain supersampling.

Both renderers run in this same process on the same frames: ours (closed-form pixel integration) and the
baseline (4 x 4 point samples per pixel through the same pipeline). Ours is timed twice: as ``ram simulate``
renders by default, the lens's blur on 3 x 3 sub-pixels before each pixel integrates the light
(``SimConfig.blur_subpixels``), and with the blur on whole pixels (``--blur-subpixels 1``, the older and
faster model; the baseline blurs whole pixels too). Figures go to docs/benchmarks.md.

    python bench/bench_render.py [--frames 30] [--json out.json]
"""

from __future__ import annotations

import os

for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[var] = "1"   # one core, as the issue asks

import argparse  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402


def main() -> None:
    import cv2

    from mapper.camera import Camera, thesis_webcam
    from mapper.sim.render_check import edge_errors
    from mapper.sim.simulate import SimConfig, Simulator
    from mapper.sim.target import TargetModel
    from ramdesign.config import DesignConfig
    from ramdesign.transforms import R_from_r

    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--json")
    args = ap.parse_args()
    cv2.setNumThreads(1)

    cfg = DesignConfig().validate()
    model = TargetModel.from_map(cfg, cfg.design_map()).as_built(np.random.default_rng(0), offset_rms_mm=0.8,
                                                                  turn_rms_deg=0.8)
    cam = thesis_webcam()
    t0 = time.perf_counter()
    sim = Simulator(model, cam, SimConfig(trajectory="orbit", frames=450))
    setup_s = time.perf_counter() - t0
    whole = Simulator(model, cam, SimConfig(trajectory="orbit", frames=450, blur_subpixels=1))
    base = Simulator(model, cam, SimConfig(trajectory="orbit", frames=450), point_samples=4)
    picks = np.linspace(0, 449, args.frames).astype(int)
    runs = (("ours", sim), ("ours_blur_on_whole_pixels", whole), ("baseline_4x4", base))
    times: dict[str, list[float]] = {name: [] for name, _ in runs}
    for k in picks:               # interleaved, so all see the same machine load
        for name, s in runs:
            t = time.perf_counter()
            s.frame(int(k))
            times[name].append(time.perf_counter() - t)

    pin = Camera(cam.width, cam.height, cam.K, np.zeros(5))
    frontal = np.eye(4)
    frontal[:3, :3] = np.diag([1.0, -1.0, -1.0])
    frontal[:3, 3] = [-0.16, -0.09, 0.55]
    oblique = np.eye(4)
    oblique[:3, :3] = R_from_r([0.25, 0.9, 0.2]) @ np.diag([1.0, -1.0, -1.0])
    oblique[:3, 3] = [0.15, 0.08, 0.6]
    bias = {}
    for cam_name, c in (("pinhole", pin), ("distorted", cam)):
        for pose_name, T in (("frontal", frontal), ("oblique", oblique)):
            for name, ps in (("ours", None), ("baseline_4x4", 4)):
                e = edge_errors(c, T, point_samples=ps)
                bias[f"{pose_name}/{cam_name}/{name}"] = {"max_abs_px": float(np.max(np.abs(e))),
                                                           "mean_px": float(np.mean(e)), "rows": len(e)}
    res = {
        "machine": f"{platform.machine()} {platform.processor() or ''} {os.cpu_count()} cores".strip(),
        "frames": len(picks), "resolution": f"{cam.width}x{cam.height}", "setup_s": setup_s,
        "median_frame_s": {k: float(np.median(v)) for k, v in times.items()},
        "fps": {k: float(1.0 / np.median(v)) for k, v in times.items()},
        "speed_ratio_ours_over_baseline": float(np.median(times["baseline_4x4"]) / np.median(times["ours"])),
        "speed_ratio_whole_pixel_blur_over_baseline": float(np.median(times["baseline_4x4"])
                                                            / np.median(times["ours_blur_on_whole_pixels"])),
        "edge_bias": bias,
    }
    print(json.dumps(res, indent=2))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(res, fh, indent=2)


if __name__ == "__main__":
    main()
