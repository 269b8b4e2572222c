"""``ram estimate``: the pose of the mapped target in every frame, as CSV (file or streamed to stdout)."""

from __future__ import annotations

import csv
import io
import json
import sys
from pathlib import Path

import numpy as np

from mapper.camera import Camera
from mapper.detection.video import VideoSource, open_input
from ramdesign.atomic import check_output_file, final_path, staged_files
from ramdesign.errors import UserError
from ramdesign.markermap import MarkerMap
from ramdesign.provenance import provenance

from estimator import poses_csv

def run_estimate(input_spec: str, map_path: Path, camera_path: Path, out: str, *, force: bool = False,
                 quiet: bool = False, handeye: Path | None = None, tcp_offset_m=None, refine: bool = True,
                 max_frames: int | None = None, tone_curve: bool = False) -> dict:
    from ramdesign.progress import bar as progress_bar

    if max_frames is not None and max_frames < 1:
        raise UserError(f"--max-frames must be at least 1, got {max_frames}")
    mm = MarkerMap.load(Path(map_path))
    camera = Camera.load(camera_path)
    source = open_input(str(input_spec))
    camera.check_image_size(source.size, camera_file=camera_path, input_name=f"{input_spec}")
    T_base_tcp = None
    if handeye is not None:
        from estimator.handeye import HandEye, tcp_transform

        he = HandEye.load(handeye)
        T_base_tcp = tcp_transform(he, np.zeros(3) if tcp_offset_m is None else np.asarray(tcp_offset_m, float))
    to_stdout = out == "-"
    if not to_stdout:
        check_output_file(Path(out), force=force)
    import cv2

    fps = 30.0
    if isinstance(source, VideoSource) and source.video:
        cap = cv2.VideoCapture(source.video)
        fps = cap.get(cv2.CAP_PROP_FPS) or 30.0
        cap.release()
    cv2.setNumThreads(1)     # one frame at a time on small crops: OpenCV's thread pool costs more than it gives
    frames = iter(source)    # a file's frames start decoding now, while the compiled kernels load
    from estimator.tracker import Tracker
    from mapper.detection.corners import say_if_compiling

    if refine and not quiet:
        say_if_compiling()
    tracker = Tracker(mm, camera, refine=refine, tone_curve=tone_curve)
    frames = tracker.primed(frames)
    stats: dict[int, list[float]] = {m: [] for m in mm.ids}
    n_pose = 0
    n_predicted = 0
    rows = 0
    buf = io.StringIO() if not to_stdout else None
    writer = csv.writer(sys.stdout if to_stdout else buf, lineterminator="\n")
    writer.writerow(poses_csv.header(tcp=T_base_tcp is not None))
    bar = progress_bar(total=source.count or None, desc="tracking", enabled=not (quiet or to_stdout))
    try:
        for k, gray in frames:
            if max_frames is not None and rows >= max_frames:
                break
            res = tracker.track(k, gray)
            tcp = T_base_tcp(res.pose.T_cam_map) if T_base_tcp is not None and res.pose is not None else None
            writer.writerow(poses_csv.pose_row(k, k / fps, res.pose, res.ids, tcp, tcp=T_base_tcp is not None))
            rows += 1
            if to_stdout:
                sys.stdout.flush()
            n_predicted += bool(res.predicted)
            if res.pose is not None:
                n_pose += 1
                for m, v in res.pose.per_marker_rms_px.items():
                    stats[m].append(v)
            bar.update(1)
    finally:
        bar.close()
        getattr(frames, "close", lambda: None)()     # stop decoding ahead, release a live camera
    damaged = source.check_complete() if isinstance(source, VideoSource) and max_frames is None else None
    if damaged:
        print(damaged, file=sys.stderr, flush=True)
    if n_pose == 0 and rows:
        print(f"warning: none of the map's {len(mm.ids)} markers ({mm.dictionary}) gave a pose in {rows} frames: "
              "is it the map and camera of this video?", file=sys.stderr, flush=True)
    summary = {"provenance": provenance(), "input": final_path(input_spec), "map": final_path(map_path), "frames": rows, "frames_with_pose": n_pose,
               # markers taken where the last poses predicted them (checked by their codes), no detection
               "frames_tracked_by_prediction": n_predicted,
               "markers": {str(m): {"frames": len(v), "median_rms_px": float(np.median(v)) if v else None,
                                    "p95_rms_px": float(np.percentile(v, 95)) if v else None}
                           for m, v in stats.items()}}
    ref = tracker.refiner
    if ref is not None and ref.sharpening is not None:      # what the refiner measured of the camera, as map.json
        summary["sharpening"] = ref.sharpening.as_json()
    if ref is not None and ref.site_blur is not None:
        summary["pixel_site_blur"] = ref.site_blur.as_json()
    if ref is not None and ref.tone is not None:
        summary["tone_curve"] = ref.tone.as_json()
    if not to_stdout:
        side = Path(out).with_suffix(".json")
        with staged_files([Path(out), side]) as (t_csv, t_json):
            t_csv.write_text(buf.getvalue())
            t_json.write_text(json.dumps(summary, indent=2) + "\n")
        if not quiet:
            print(f"wrote {final_path(out)}: {rows} frames, {n_pose} with a pose", file=sys.stderr)
    return summary
