"""``ram demo``: the whole workflow on the embedded default, without hardware, against a plain OpenCV
pipeline measured in the same run.

design -> simulate an as-built copy and an orbit video -> map it -> compare the map with the truth ->
simulate five stations -> estimate -> check -> a table and a one-page PDF report in --out.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

from ramdesign.atomic import check_output_dir, staged_dir


def _say(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def run_demo(out: Path, *, force: bool = False, orbit_frames: int = 150, station_frames: int = 20) -> dict:
    import cv2

    from mapper.camera import thesis_webcam
    from mapper.detection.detect import detect_all
    from mapper.detection.video import open_video
    from mapper.solve.mapping import MapperConfig, build_map
    from mapper.sim.simulate import SimConfig
    from mapper.sim.scoring import map_errors, truth_markers
    from mapper.sim.simulate_cmd import run_simulate
    from ramdesign.config import DesignConfig
    from ramdesign.design_cmd import run_design
    from ramdesign.dictionaries import resolve_dictionary

    from .baseline import centroid_errors, opencv_track
    from .tracker import Tracker

    out = Path(out)
    check_output_dir(out, force=force)
    t0 = time.perf_counter()
    with staged_dir(out) as tmp:
        _say("[1/6] ram design: the default target")
        cfg = DesignConfig().validate()
        run_design(cfg, tmp / "design", quiet=True)
        _say(f"[2/6] ram simulate: an as-built copy, {orbit_frames}-frame orbit video")
        truth = run_simulate(tmp / "design" / "design.yml", None, SimConfig(trajectory="orbit", frames=orbit_frames,
                                                                          seed=1, target_seed=7), tmp / "orbit", quiet=False)
        _say("[3/6] ram map: measuring the as-built target (and the plain OpenCV pipeline on the same frames)")
        cam = thesis_webcam()
        d = resolve_dictionary(cfg.dictionary)
        t = time.perf_counter()
        from mapper.solve.map_cmd import run_map

        side = run_map(str(tmp / "orbit" / "video.avi"), tmp / "orbit" / "camera.yml", None, cfg.dictionary,
                       out=tmp / "map.yml", design=tmp / "design" / "design.yml", report=tmp / "map_report",
                       quiet=True)
        map_s = time.perf_counter() - t - side["timings_s"]["report_s"]     # the map's, not its report's plots
        from ramdesign.markermap import MarkerMap

        ours_map = MarkerMap.load(tmp / "map.yml")
        t = time.perf_counter()
        dets = detect_all(open_video(tmp / "orbit" / "video.avi"), cam, d, refine=False, progress=False)
        base_map = build_map(dets, cam, MapperConfig(marker_m=cfg.marker_mm / 1000, use_refined_corners=False)) \
            .marker_map(d.file_name, cfg.marker_mm / 1000)
        base_map_s = time.perf_counter() - t
        true_corners = truth_markers(truth)
        m_ours, m_base = map_errors(ours_map, true_corners), map_errors(base_map, true_corners)
        _say(f"[4/6] ram simulate: five stations, {station_frames} frames each")
        st_truth = run_simulate(tmp / "design" / "design.yml", None,
                                SimConfig(trajectory="stations", frames=5 * station_frames, seed=2, target_seed=7), tmp / "stations",
                                quiet=True)
        _say("[5/6] ram estimate with the measured map (and OpenCV's detector + SQPnP + LM on the same frames)")
        from .estimate_cmd import run_estimate

        t = time.perf_counter()
        run_estimate(str(tmp / "stations" / "video.avi"), tmp / "map.yml", tmp / "stations" / "camera.yml",
                     str(tmp / "poses.csv"), quiet=True)
        est_s = time.perf_counter() - t
        cv2.setNumThreads(1)   # as ram estimate does; both pipelines timed on one core
        tracker = Tracker(ours_map, cam)
        cap = cv2.VideoCapture(str(tmp / "stations" / "video.avi"))
        frames = []
        while True:
            ok, f = cap.read()
            if not ok:
                break
            frames.append(cv2.cvtColor(f, cv2.COLOR_BGR2GRAY))
        p_ours, t_ours = [], []
        for k, g in tracker.primed(enumerate(frames)):
            tt = time.perf_counter()
            r = tracker.track(k, g)
            t_ours.append(time.perf_counter() - tt)
            p_ours.append(r.pose.T_cam_map if r.pose else None)
        p_cv, t_cv = opencv_track(frames, base_map, cam)
        st_corners = truth_markers(st_truth)
        s_ours = centroid_errors(p_ours, st_truth["frames"], ours_map, st_corners)
        s_cv = centroid_errors(p_cv, st_truth["frames"], base_map, st_corners)
        for s_ in (s_ours, s_cv):
            del s_["per_frame_mm"]
        _say("[6/6] ram check and the report")
        from .check_cmd import run_check

        run_check(tmp / "poses.csv", truth=tmp / "stations" / "truth.json", report=tmp / "check_report", quiet=True,
                  map_path=tmp / "map.yml")
        from ramdesign.provenance import provenance

        summary = {
            "provenance": provenance(),
            "map": {"ours": {"rms_mm": m_ours["rms_mm"], "scale_ppm": m_ours["scale_ppm"], "time_s": map_s},
                    "opencv": {"rms_mm": m_base["rms_mm"], "scale_ppm": m_base["scale_ppm"], "time_s": base_map_s}},
            "stations": {"ours": s_ours | {"ms_per_frame": float(np.median(t_ours) * 1000)},
                         "opencv": s_cv | {"ms_per_frame": float(np.median(t_cv) * 1000)}},
            "estimate_command_s": est_s, "total_s": time.perf_counter() - t0}
        table = _table(summary)
        (tmp / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
        (tmp / "summary.txt").write_text(table + "\n")
        _report_pdf(tmp, summary)
    print(table)
    _say(f"wrote {out}/ (summary.txt, report.pdf, design/, orbit/, map.yml, stations/, poses.csv) in "
         f"{summary['total_s']:.0f} s")
    return summary


def _rows(s: dict) -> list[tuple[str, float, float, str]]:
    m, st = s["map"], s["stations"]
    return [("map RMS error vs truth, mm", m["ours"]["rms_mm"], m["opencv"]["rms_mm"], ".4f"),
            ("map scale error, ppm", m["ours"]["scale_ppm"], m["opencv"]["scale_ppm"], ".0f"),
            ("mapping time, s", m["ours"]["time_s"], m["opencv"]["time_s"], ".1f"),
            ("per-frame position error, median mm", st["ours"]["per_frame_median_mm"],
             st["opencv"]["per_frame_median_mm"], ".3f"),
            ("worst station barycentre error, mm", st["ours"]["max_barycentre_error_mm"],
             st["opencv"]["max_barycentre_error_mm"], ".3f"),
            ("worst station repeatability RP, mm", max(st["ours"]["RP_mm"].values()), max(st["opencv"]["RP_mm"].values()),
             ".3f"),
            ("rotation error, median deg", st["ours"]["rotation_median_deg"], st["opencv"]["rotation_median_deg"], ".4f"),
            ("time per frame, ms", st["ours"]["ms_per_frame"], st["opencv"]["ms_per_frame"], ".1f")]


def _table(s: dict) -> str:
    rows = _rows(s)
    w = max(len(r[0]) for r in rows)
    lines = [f"{'':{w}}  {'RAM toolkit':>12}  {'plain OpenCV':>12}"]
    for name, a, b, f in rows:
        lines.append(f"{name:{w}}  {format(a, f):>12}  {format(b, f):>12}")
    return "\n".join(lines)


BASELINE = ("The baseline, \"plain OpenCV\", is what a competent user builds from OpenCV alone on the same frames: "
            "cv2.aruco.ArucoDetector with sub-pixel corner refinement, the same bundle adjustment for the map, and "
            "SQPnP then Levenberg-Marquardt (cv2.solvePnPRefineLM) on every frame for tracking. The RAM toolkit "
            "replaces the corners by its tone-invariant edge fit, weights each marker by its measured noise and "
            "tracks by predicting the markers from the last pose. The video is simulated through a consumer "
            "webcam's processing (tone curve, demosaicing, sharpening, JPEG), so the truth is exact.")


def _report_pdf(folder: Path, summary: dict) -> None:
    """Two A4 pages: what was run and the figures (a table), then the pictures at a size worth reading."""
    import textwrap

    from ramdesign.report_pages import A4_IN, pyplot, table

    plt = pyplot()
    import matplotlib.image as mpimg
    from matplotlib.backends.backend_pdf import PdfPages

    def picture(fig, rect, path, title):
        ax = fig.add_axes(rect)
        ax.imshow(mpimg.imread(str(folder / path)), interpolation="lanczos")
        ax.set_title(title, fontsize=9.5, loc="left")
        ax.axis("off")

    with PdfPages(folder / "report.pdf") as pdf:
        fig = plt.figure(figsize=A4_IN)
        fig.text(0.07, 0.955, "RAM toolkit demo: design, simulate, map, track, check", fontsize=14, weight="bold")
        fig.text(0.07, 0.93, textwrap.fill(BASELINE, 105), fontsize=8.5, va="top")
        rows = [[name, format(a, f), format(b, f)] for name, a, b, f in _rows(summary)]
        table(fig.add_axes([0.07, 0.6, 0.86, 0.24]), ["", "RAM toolkit", "plain OpenCV"], rows, fontsize=9,
              col_widths=[0.56, 0.22, 0.22])
        picture(fig, [0.05, 0.34, 0.9, 0.27], "orbit/preview.png", "frames of the simulated mapping video")
        picture(fig, [0.2, 0.03, 0.6, 0.28], "design/preview.png", "the designed target (ram design)")
        pdf.savefig(fig)
        plt.close(fig)
        fig = plt.figure(figsize=A4_IN)
        picture(fig, [0.04, 0.6, 0.92, 0.36], "map_report/deviation_net.png",
                "the measured map: each marker's as-built deviation from the design (ram map --design)")
        picture(fig, [0.04, 0.1, 0.92, 0.46], "check_report/stations.png",
                "tracking at five static stations (ram estimate, ram check)")
        pdf.savefig(fig)
        plt.close(fig)
