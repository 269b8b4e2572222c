"""Which step of a camera's processing moves our corners: each step of the webcam profile alone, rendered
in-process at five static stations (1.15-1.91 m), against the simulator's exact corners.

The score separates what repeats from what averages out: a marker's mean error over the frames of its
station (its bias: what a static robot pose keeps, and what sets the worst station barycentre in
``bench_estimate.py``), and the frame-to-frame scatter about that mean (its noise). Then what the bias does
to a pose: the frames tracked as ``ram estimate`` tracks them (``Tracker``, the true map, the site blur
measured first), scored as ``bench_estimate.py`` scores them (the worst station barycentre, the median
frame). ``--scene stations`` renders the stations of ``bench_estimate.py`` instead (its as-built target,
seed 0, 150 frames) with each step alone; the default scene is the exact design at seed 3. ``--tone-curve``
tracks as ``ram estimate --tone-curve`` does (the corner scores stay those of the plain refiner). ``--no-noise``
renders without sensor noise, so that what is left is the processing itself. Steps: the tone curve with its black
pedestal, Bayer mosaic with bilinear or OpenCV's edge-aware demosaicing, the unsharp mask, JPEG quality 80,
and all of them (the webcam profile; ``--profile`` takes another's steps apart); ``--grey rgb`` makes the grey
image (R + 2G + B) / 4 from the colour frame instead of the JPEG luma (a test of whether demosaicing's error
comes from the luma's unequal red and blue weights). The pixel sites' blur is measured from each variant's
first frames, as the commands do; ``--no-site-blur`` leaves it out.

    python bench/bench_ablation.py [--frames 150] [--scene ablation|stations] [--no-noise] [--grey luma|rgb]
        [--profile webcam|phone|filmic] [--no-site-blur] [--tone-curve] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np


def variants(profile: str = "webcam"):
    """Each step of ``profile``'s processing alone (with the edge-aware demosaic beside the webcam's
    bilinear one), then all of it: name -> (processing, JPEG quality; 100: none)."""
    from mapper.sim.camera_processing import PROFILES, CameraProcessing

    p = PROFILES[profile]
    out = {"linear": (CameraProcessing("linear"), 100),
           "tone curve": (CameraProcessing("tone", p.tone), 100),
           f"Bayer, {p.demosaic}": (CameraProcessing("bayer", bayer=True, demosaic=p.demosaic), 100)}
    if profile == "webcam":
        out["Bayer, edge_aware"] = (CameraProcessing("bayer_ea", bayer=True, demosaic="edge_aware"), 100)
    out |= {"unsharp mask": (CameraProcessing("sharpen", sharpen_amount=p.sharpen_amount,
                                              sharpen_sigma_px=p.sharpen_sigma_px), 100),
            f"JPEG {p.jpeg_quality}": (CameraProcessing("jpeg"), p.jpeg_quality),
            f"{profile} (all)": (p, p.jpeg_quality)}
    return out


def grey_of(img: np.ndarray, quality: int, mode: str) -> np.ndarray:
    import cv2

    from mapper.sim.camera_processing import jpeg_roundtrip

    if mode == "luma" or img.ndim == 2:
        return jpeg_roundtrip(img, quality)
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    bgr = cv2.imdecode(buf, cv2.IMREAD_COLOR).astype(np.float32)
    g = (bgr[..., 0] + 2 * bgr[..., 1] + bgr[..., 2]) / 4
    return np.clip(np.rint(g), 0, 255).astype(np.uint8)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=150, help="frames in all, shared by the five stations")
    ap.add_argument("--scene", choices=("ablation", "stations"), default="ablation",
                    help="ablation: the exact design, seed 3; stations: bench_estimate.py's as-built target, seed 0")
    ap.add_argument("--no-noise", action="store_true")
    ap.add_argument("--grey", choices=("luma", "rgb"), default="luma")
    ap.add_argument("--profile", choices=("webcam", "phone", "filmic"), default="webcam",
                    help="the camera profile whose steps are taken apart")
    ap.add_argument("--no-site-blur", action="store_true", help="every pixel site blurs alike (as before)")
    ap.add_argument("--tone-curve", action="store_true",
                    help="track as ram estimate --tone-curve does: the tone curve measured and undone")
    ap.add_argument("--json")
    args = ap.parse_args()

    from estimator.baseline import centroid_errors
    from estimator.tracker import Tracker
    from mapper.camera import thesis_webcam
    from mapper.detection import site_blur
    from mapper.detection.corners import EdgeRefiner
    from mapper.detection.detect import detect_one, make_detector
    from mapper.sim.simulate import SimConfig, Simulator
    from mapper.sim.target import TargetModel
    from ramdesign.config import DesignConfig

    cfg = DesignConfig().validate()
    cam = thesis_webcam()
    noise = dict(noise_sigma_dn=0.0, shot_noise_dn=0.0) if args.no_noise else {}
    if args.scene == "stations":
        from common import design

        from mapper.sim.simulate_cmd import as_built

        sim_cfg = SimConfig(trajectory="stations", frames=args.frames, seed=0, target_seed=0, **noise)
        target = as_built(TargetModel.from_design(design()), sim_cfg)
    else:
        sim_cfg = SimConfig(trajectory="stations", frames=args.frames, seed=3, **noise)
        target = TargetModel.from_map(cfg, cfg.design_map())
    sim = Simulator(target, cam, sim_cfg)
    true_map = target.true_map()
    true_corners = {s.marker_id: s.corners_m() for s in target.stickers}
    ref = EdgeRefiner.for_camera(cam, cfg.dict_info)
    det = make_detector(cfg.dict_info)
    out = {"frames": args.frames, "scene": args.scene, "noise": not args.no_noise, "grey": args.grey, "profile": args.profile,
           "site_blur": not args.no_site_blur, "tone_curve": args.tone_curve, "steps": {}}
    for name, (proc, quality) in variants(args.profile).items():
        sim.processing, sim._wb_gains = proc, np.ones(3)         # exact white balance: the step alone
        errs: dict[tuple[int, int], list] = {}
        ref.site_blur = ref.sharpening = None                    # each step's camera measured afresh
        if not args.no_site_blur:                                # measured from the first frames, as ram does
            def found(gray):
                fd = detect_one(0, gray, det, None, None)
                return fd.ids, fd.corners

            site_blur.primed(ref, ((k, grey_of(sim.camera_image(k)[0], quality, args.grey))
                                   for k in range(site_blur.SAMPLE_FRAMES)), found)
        greys, truths = [], []
        for k in range(len(sim)):
            img, truth = sim.camera_image(k)
            greys.append(grey_of(img, quality, args.grey))
            truths.append(truth)
            fd = detect_one(k, greys[-1], det, ref, None)
            for i, c, ok, mod in zip(fd.ids, fd.corners, fd.refined, fd.module_px):
                t = truth["corners_px"].get(str(i))
                if ok and t is not None:
                    errs.setdefault((truth.get("station", 0), int(i)), []).append((c - np.array(t), mod))
        bias, scatter, big = [], [], []
        for v in errs.values():
            e = np.array([x[0] for x in v])
            b = e.mean(axis=0)
            bias.append(np.sqrt(np.mean(np.sum(b ** 2, axis=1))))
            scatter.append(np.sqrt(np.mean(np.sum((e - b) ** 2, axis=2))))
            big.append(np.mean([x[1] for x in v]) >= 4.0)
        bias, scatter, big = np.array(bias), np.array(scatter), np.array(big)
        rms = lambda x: float(np.sqrt(np.mean(x ** 2))) if len(x) else float("nan")   # noqa: E731
        out["steps"][name] = {"markers": len(bias), "bias_rms_px": rms(bias),
                              "bias_rms_px_modules_4px_up": rms(bias[big]), "noise_rms_px": rms(scatter)}
        tr = Tracker(true_map, cam, tone_curve=args.tone_curve)
        if args.no_site_blur:                                    # set, so that primed() does not measure it
            tr.refiner.site_blur = site_blur.SiteBlur(np.zeros((4, 3)), np.zeros((4, 3)), 0, 0, 0.0, 0.0)
        poses = [tr.track(k, g).pose for k, g in tr.primed(enumerate(greys))]
        e = centroid_errors([p.T_cam_map if p else None for p in poses], truths, true_map, true_corners)
        r = out["steps"][name]
        r |= {"worst_station_mm": e["max_barycentre_error_mm"], "station_barycentre_error_mm":
              e["station_barycentre_error_mm"], "per_frame_median_mm": e["per_frame_median_mm"]}
        print(f"{name:18s} {r['markers']:3d} markers  bias {r['bias_rms_px']:.4f} px (modules >= 4 px "
              f"{r['bias_rms_px_modules_4px_up']:.4f})  noise {r['noise_rms_px']:.4f} px  stations: worst "
              f"{r['worst_station_mm']:.3f} mm, median frame {r['per_frame_median_mm']:.3f} mm", file=sys.stderr,
              flush=True)
    print(json.dumps(out, indent=2))
    if args.json:
        from pathlib import Path

        Path(args.json).write_text(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
