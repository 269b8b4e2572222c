"""``ram estimate``: the pose of the mapped target in every frame, as CSV (file or streamed to stdout)."""

from __future__ import annotations

import csv
import io
import json
import sys
from pathlib import Path

import numpy as np

from mapper.camera import Camera
from mapper.frames import FrameSource, open_frames
from ramdesign.atomic import check_output_file, staged_files
from ramdesign.dictionaries import resolve_dictionary
from ramdesign.errors import UserError
from ramdesign.markermap import MarkerMap
from ramdesign.transforms import quat_from_R

COLUMNS = ["frame", "time_s", "n_markers", "marker_ids", "reproj_rms_px", "tx_m", "ty_m", "tz_m",
           "qw", "qx", "qy", "qz", "sigma_pos_mm", "sigma_rot_deg"]
TCP_COLUMNS = ["tcp_x_m", "tcp_y_m", "tcp_z_m", "tcp_qw", "tcp_qx", "tcp_qy", "tcp_qz"]


class LiveSource:
    """A camera by index or device path; frames until it stops or Ctrl-C."""

    def __init__(self, spec: str):
        import cv2

        self.cap = cv2.VideoCapture(int(spec) if spec.isdigit() else spec)
        if not self.cap.isOpened():
            raise UserError(f"cannot open camera {spec}: check the device index or path")
        ok, frame = self.cap.read()
        if not ok:
            raise UserError(f"camera {spec} gives no frames")
        self.first = frame
        self.size = (frame.shape[1], frame.shape[0])
        self.count = 0
        self.description = f"camera {spec}"

    def __iter__(self):
        import cv2

        frame, k = self.first, 0
        while frame is not None:
            yield k, cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY) if frame.ndim == 3 else frame
            k += 1
            ok, frame = self.cap.read()
            if not ok:
                break


def open_input(spec: str):
    if spec.isdigit() or spec.startswith("/dev/video"):
        return LiveSource(spec)
    return open_frames(spec)


def load_map(path: Path) -> MarkerMap:
    mm = MarkerMap.load(path)
    try:
        d = resolve_dictionary(mm.dictionary)
    except UserError:
        raise UserError(f"{path}: aruco_bc_dict {mm.dictionary!r} is not a dictionary this tool knows") from None
    if not mm.ids:
        raise UserError(f"{path}: the map has no markers")
    bad = [i for i in mm.ids if not 0 <= i < d.n_markers]
    if bad:
        raise UserError(f"{path}: marker ids {bad} do not exist in {d.cv_name} (ids 0..{d.n_markers - 1})")
    return mm


def pose_row(k: int, fps: float, res, T_out=None) -> list:
    row = [k, f"{k / fps:.6f}", len(res.pose.used_ids) if res.pose else 0,
           " ".join(map(str, res.pose.used_ids)) if res.pose else " ".join(map(str, res.ids))]
    if res.pose is None:
        return row + [""] * (len(COLUMNS) - 4) + ([""] * len(TCP_COLUMNS) if T_out is not None else [])
    T = res.pose.T_cam_map
    q = quat_from_R(T[:3, :3])
    row += [f"{res.pose.rms_px:.5f}", *(f"{v:.7f}" for v in T[:3, 3]), *(f"{v:.9f}" for v in q),
            f"{res.pose.sigma_pos_mm:.5f}", f"{res.pose.sigma_rot_deg:.6f}"]
    if T_out is not None:
        Tt = T_out(T)
        row += [*(f"{v:.7f}" for v in Tt[:3, 3]), *(f"{v:.9f}" for v in quat_from_R(Tt[:3, :3]))]
    return row


def run_estimate(input_spec: str, map_path: Path, camera_path: Path, out: str, *, force: bool = False,
                 quiet: bool = False, handeye: Path | None = None, tcp_offset_m=None, refine: bool = True) -> dict:
    from tqdm import tqdm

    mm = load_map(Path(map_path))
    camera = Camera.load(camera_path)
    source = open_input(str(input_spec))
    if tuple(source.size) != (camera.width, camera.height):
        raise UserError(f"{camera_path} is for {camera.width}x{camera.height} images but the input is "
                        f"{source.size[0]}x{source.size[1]}: use the camera file of this camera and resolution")
    T_out = None
    if handeye is not None:
        from .handeye import HandEye, tcp_transform

        he = HandEye.load(handeye)
        T_out = tcp_transform(he, np.zeros(3) if tcp_offset_m is None else np.asarray(tcp_offset_m, float))
    to_stdout = out == "-"
    if not to_stdout:
        check_output_file(Path(out), force=force)
    import cv2

    fps = 30.0
    if isinstance(source, FrameSource) and source.video:
        cap = cv2.VideoCapture(source.video)
        fps = cap.get(cv2.CAP_PROP_FPS) or 30.0
        cap.release()
    cv2.setNumThreads(1)     # one frame at a time on small crops: OpenCV's thread pool costs more than it gives
    frames = iter(source)    # a file's frames start decoding now, while the compiled kernels load
    from .tracker import Tracker

    tracker = Tracker(mm, camera, refine=refine)
    header = COLUMNS + (TCP_COLUMNS if T_out is not None else [])
    stats: dict[int, list[float]] = {m: [] for m in mm.ids}
    n_pose = 0
    n_predicted = 0
    rows = 0
    buf = io.StringIO() if not to_stdout else None
    writer = csv.writer(sys.stdout if to_stdout else buf, lineterminator="\n")
    writer.writerow(header)
    bar = tqdm(total=source.count or None, desc="tracking", unit="frame", disable=quiet or to_stdout, file=sys.stderr)
    try:
        for k, gray in frames:
            res = tracker.track(k, gray)
            writer.writerow(pose_row(k, fps, res, T_out))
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
    summary = {"frames": rows, "frames_with_pose": n_pose,
               # markers taken where the last poses predicted them (checked by their codes), no detection
               "frames_tracked_by_prediction": n_predicted,
               "markers": {str(m): {"frames": len(v), "median_rms_px": float(np.median(v)) if v else None,
                                    "p95_rms_px": float(np.percentile(v, 95)) if v else None}
                           for m, v in stats.items()}}
    if not to_stdout:
        side = Path(out).with_suffix(".json")
        with staged_files([Path(out), side]) as (t_csv, t_json):
            t_csv.write_text(buf.getvalue())
            t_json.write_text(json.dumps(summary, indent=2) + "\n")
        if not quiet:
            print(f"wrote {out}: {rows} frames, {n_pose} with a pose", file=sys.stderr)
    return summary
