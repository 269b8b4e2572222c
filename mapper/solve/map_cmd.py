"""``ram map``: a video (or images) of the fabricated target -> its measured marker map and a report."""

from __future__ import annotations

import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

from ramdesign.atomic import check_output_dir, check_output_file, final_path, staged_dir, staged_files
from ramdesign.dictionaries import resolve_dictionary
from ramdesign.errors import UserError
from ramdesign.markermap import MarkerMap, deviations
from ramdesign.provenance import provenance
from ramdesign.transforms import invert_T, rigid_fit

from mapper.camera import Camera
from mapper.detection.corners import MAPPING_PIXELS_PER_EDGE, EdgeRefiner
from mapper.detection.detect import account, describe_account, detect_all
from mapper.detection.video import open_video
from mapper.heap import release_free_memory
from mapper.solve.mapping import MapperConfig, MapResult, build_map


DESIGN_SCALE_TOLERANCE = 0.01     # a print scaled by more than this (or the wrong --marker-mm) is worth a warning


def against_design(mapped: MarkerMap, design: MarkerMap) -> dict:
    """How the map compares with the design as a whole: its size over the design's
    (1 for a target printed to scale and mapped with its true marker size) and the RMS distance (mm) of its
    corners from the design's after the rigid alignment."""
    common = [i for i in mapped.ids if i in design.corners_m]
    a = np.vstack([mapped.corners_m[i] for i in common])
    b = np.vstack([design.corners_m[i] for i in common])
    a0, b0 = a - a.mean(axis=0), b - b.mean(axis=0)
    return {"scale": float(np.sqrt(np.sum(a0 ** 2) / np.sum(b0 ** 2))),
            "rms_mm": float(np.sqrt(np.mean(np.sum((a - b) ** 2, axis=1))) * 1000), "markers": len(common)}


def run_map(input_spec: str, camera_path: Path, marker_mm: float | None, dictionary: str, *, out: Path,
            design: Path | None = None, intrinsics: str = "auto", report: Path | None = None,
            force: bool = False, quiet: bool = False, verbose: bool = False, workers: int | None = None,
            refine: bool = True) -> dict:
    """See ``ram map --help``."""
    # --- everything that can be wrong with the input is found before any work ---------------------------
    d = resolve_dictionary(dictionary)
    camera = Camera.load(camera_path)
    design_map = MarkerMap.load(design) if design is not None else None
    if marker_mm is None:
        if design_map is None:
            raise UserError("--marker-mm is required (the printed marker side, border included) unless "
                            "--design gives it")
        marker_mm = round(float(np.mean([design_map.marker_side_m(i) for i in design_map.ids]) * 1000.0), 6)
    if not (math.isfinite(marker_mm) and marker_mm > 0):
        raise UserError(f"--marker-mm must be a positive size in mm, got {marker_mm:g}")
    source = open_video(input_spec)
    camera.check_image_size(source.size, camera_file=camera_path, input_name=f"{input_spec}")
    out = Path(out)
    check_output_file(out, force=force)
    sidecar = out.with_suffix(".json")
    cam_out = out.with_name(out.stem + "_camera.yml")
    cfg = MapperConfig(marker_m=marker_mm / 1000.0, intrinsics=intrinsics)
    # with "auto" the camera file is written only if the held-out frames choose to refine: check it anyway
    for extra in [sidecar] + ([cam_out] if intrinsics != "fixed" else []):
        check_output_file(extra, force=force, flag="")
    if report is not None:
        check_output_dir(Path(report), force=force, flag="--report ")
    valid = set(design_map.ids) if design_map is not None else None

    refiner = EdgeRefiner.for_camera(camera, d, max_pixels_per_edge=MAPPING_PIXELS_PER_EDGE) if refine else None
    dets = detect_all(source, camera, d, workers=workers, valid_ids=valid, progress=not quiet, refine=refine,
                      predict=True, refiner=refiner)
    if len(dets) == 0:
        raise UserError(f"{input_spec}: no frame could be read")
    damaged = source.check_complete()
    if damaged:
        print(damaged, file=sys.stderr, flush=True)
    detected = account(dets)
    if not quiet:
        print(describe_account(detected), file=sys.stderr, flush=True)
        if refiner is not None:
            print(refiner.sharpening.describe(), file=sys.stderr, flush=True)
            print(refiner.site_blur.describe(), file=sys.stderr, flush=True)
    if verbose:
        print(f"bundle adjustment of {sum(len(x.ids) for x in dets)} marker detections ...", file=sys.stderr,
              flush=True)

    def step(it, cost):
        if verbose:
            print(f"  iteration {it + 1}: cost {cost:.6g}", file=sys.stderr, flush=True)

    release_free_memory()          # the frames' buffers, before the bundle adjustment's arrays (mapper.heap)
    res = build_map(dets, camera, cfg, progress=step)
    mm = res.marker_map(d.file_name, marker_mm / 1000.0)
    T_out_map = np.eye(4)
    frame_name = f"marker {res.root} (the most seen)"
    devs = None
    if design_map is not None:
        common = [i for i in mm.ids if i in design_map.corners_m]
        if len(common) < 2:
            raise UserError("fewer than two mapped markers are in the design map: check --design and --dictionary")
        T_out_map = rigid_fit(np.vstack([mm.corners_m[i] for i in common]),
                              np.vstack([design_map.corners_m[i] for i in common]))
        frame_name = "RAM (aligned to the design by the marker corners)"
    mm = MarkerMap(mm.dictionary, {i: c @ T_out_map[:3, :3].T + T_out_map[:3, 3] for i, c in mm.corners_m.items()})
    design_check = None
    if design_map is not None:
        devs = deviations(mm.corners_m, design_map.corners_m)
        design_check = against_design(mm, design_map)
    refined = res.intrinsics.refine
    summary = _summary(res, mm, marker_mm, frame_name, devs, input_spec, T_out_map, refined)
    if design_check is not None:
        summary["against_design"] = design_check
        if abs(design_check["scale"] - 1) > DESIGN_SCALE_TOLERANCE:
            print(f"warning: the map is {design_check['scale']:.3f} times the size of --design {design} "
                  f"({design_check['rms_mm']:.1f} mm RMS apart): is --marker-mm ({marker_mm:g} mm) the printed "
                  "marker side, and is it this target's design?", file=sys.stderr, flush=True)
    summary["detections"] = detected
    never = sorted(m for m, n in res.marker_refined_obs.items() if n == 0) if refiner is not None else []
    if never:
        sig = res.corner_sigma_mm()
        print(f"warning: {_markers(never)} could not be refined in any frame (too small or too oblique there), so "
              f"{'they rest' if len(never) > 1 else 'it rests'} on OpenCV's corners: "
              f"{', '.join(f'{sig[m]:.2f}' for m in never)} mm (1 sigma), and seen only at grazing views such a "
              "marker can be further off: film it closer and more squarely", file=sys.stderr, flush=True)
    if res.left_out:
        summary["markers_left_out"] = {str(m): {"observations": n, "why": "every observation rejected as an outlier"}
                                       for m, n in sorted(res.left_out.items())}
        for m, n in sorted(res.left_out.items()):
            print(f"warning: marker {m} left out of the map: all {n} of its observations disagree with the others "
                  "(a misdetection, or a marker seen only at grazing views): film it from more directions",
                  file=sys.stderr, flush=True)
    if refiner is not None:
        summary["sharpening"] = refiner.sharpening.as_json()
        summary["pixel_site_blur"] = refiner.site_blur.as_json()
    if design is not None:      # relative to the map's folder: the two usually move together (ram view reads it)
        summary["design"] = os.path.relpath(final_path(Path(design).resolve()),
                                            Path(final_path(out.resolve())).parent)
    # the mapping video's camera in the map's frame, for ram view's frustums (rounded: ~30 bytes a number)
    summary["camera_poses"] = {
        "frames": sorted(res.frame_poses), "image_size": [res.camera.width, res.camera.height],
        "camera_matrix": res.camera.K.tolist(),
        "T_map_cam": [np.round(T_out_map @ invert_T(res.frame_poses[f]), 7).tolist() for f in sorted(res.frame_poses)]}
    summary["intrinsics"] = res.intrinsics.to_json() | ({"camera_file": final_path(cam_out)} if refined else {})
    with staged_files([out, sidecar] + ([cam_out] if refined else [])) as tmps:
        if report is not None:
            # first, so that the sidecar can say what it took (a second or more of plotting, which a figure of
            # mapping speed should leave out); every file still lands only when all are written
            from mapper.solve import report as rep

            from ramdesign.report_pages import write_report

            t_report = time.perf_counter()
            dmap = design_map.corners_m if design_map else None
            pages = [("map3d", rep.map_figure(mm.corners_m, dmap))]
            if dmap is not None:
                pages.append(("deviation_net", rep.net_figure(mm.corners_m, dmap)))
            pages += [("residuals", rep.residual_figure(res.residuals_px, res.marker_weighted_rms_px, res.marker_obs)),
                      ("covisibility", rep.covisibility_figure(sorted(res.poses), res.covisible)),
                      (None, rep.marker_table(mm.corners_m, dmap, res.marker_rms_px, res.marker_weighted_rms_px,
                                              res.marker_obs, res.corner_sigma_mm()))]
            with staged_dir(Path(report)) as rtmp:
                write_report(rtmp, "report.pdf", pages)
            summary["timings_s"] = {**summary["timings_s"], "report_s": time.perf_counter() - t_report}
        tmps[0].write_text(mm.to_yaml())
        tmps[1].write_text(json.dumps(summary, indent=2) + "\n")
        if refined:
            res.camera.save(tmps[2])
    if not quiet:
        print(res.intrinsics.describe() + (f"; wrote {final_path(cam_out)}" if refined else ""), file=sys.stderr)
        worst = max(res.marker_rms_px.values())
        print(f"wrote {final_path(out)}: {len(mm.ids)} markers from {len(res.frames_used)} of {res.frames_read} frames, "
              f"residual {res.sigma_px:.4f} px per axis (worst marker {worst:.4f} px RMS), "
              f"{len(res.rejected)} observations rejected", file=sys.stderr)
    return summary


def _markers(ids: list[int]) -> str:
    return f"marker {ids[0]}" if len(ids) == 1 else "markers " + ", ".join(map(str, ids))


def _summary(res: MapResult, mm: MarkerMap, marker_mm: float, frame_name: str, devs, input_spec: str,
             T_out_map: np.ndarray, refined: bool) -> dict:
    sig = res.corner_sigma_mm()
    R = T_out_map[:3, :3]
    markers = {}
    for m in mm.ids:
        cov = np.einsum("ij,kjl,ml->kim", R, res.corner_cov_m2[m], R) * 1e6
        markers[str(m)] = {"observations": res.marker_obs[m], "refined_observations": res.marker_refined_obs.get(m, 0),
                           "reprojection_rms_px": res.marker_rms_px[m],
                           "weighted_rms_px": res.marker_weighted_rms_px[m],
                           "corner_sigma_mm": sig[m],
                           "corner_covariance_mm2": cov.tolist()}
        if devs is not None and m in devs:
            markers[str(m)]["as_built_deviation"] = devs[m]
    return {
        "provenance": provenance(), "input": final_path(input_spec), "frame": frame_name, "marker_mm": marker_mm, "units": "m",
        "frames_read": res.frames_read, "frames_used": len(res.frames_used), "observations": res.n_observations,
        "residual_sigma_px": res.sigma_px, "iterations": res.iterations,
        "rejected_observations": [{"frame": f, "marker": m, "rms_px": r} for f, m, r in res.rejected],
        "markers": markers,
        "camera_refined": {"camera_matrix": res.camera.K.tolist(), "distortion_coefficients": res.camera.dist.tolist()}
        if refined else None,
        "timings_s": res.timings_s, "T_out_map": T_out_map.tolist(), "T_map_out": invert_T(T_out_map).tolist(),
    }
