"""``poses.csv``, the file ``ram estimate`` writes and ``ram check``, ``ram handeye`` and the viewer read: its
columns, one row per frame, and the reader.

One row per frame: ``frame, time_s, n_markers, marker_ids, reproj_rms_px``, then ``T_cam_map`` as the
translation ``tx_m ty_m tz_m`` and the unit quaternion ``qw qx qy qz`` (a map point X lands in the camera at
R(q) X + t), then ``sigma_pos_mm`` (RMS over the axes of the position's 1-sigma) and ``sigma_rot_deg``. With
a hand-eye calibration, the TCP pose in the robot base follows (``tcp_x_m`` ... ``tcp_qz``). The pose fields
are empty when a frame has no pose; ``marker_ids`` then lists the markers seen.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ramdesign.errors import UserError
from ramdesign.transforms import R_from_quat, quat_from_R
from ramdesign.userfiles import read_text

COLUMNS = ["frame", "time_s", "n_markers", "marker_ids", "reproj_rms_px", "tx_m", "ty_m", "tz_m",
           "qw", "qx", "qy", "qz", "sigma_pos_mm", "sigma_rot_deg"]
TCP_COLUMNS = ["tcp_x_m", "tcp_y_m", "tcp_z_m", "tcp_qw", "tcp_qx", "tcp_qy", "tcp_qz"]


def header(*, tcp: bool) -> list[str]:
    return COLUMNS + (TCP_COLUMNS if tcp else [])


def pose_row(k: int, time_s: float, pose, seen_ids, T_base_tcp: np.ndarray | None = None, *,
             tcp: bool = False) -> list:
    """One row: frame k at ``time_s``; ``pose`` an ``estimator.pnp.PoseEstimate`` or None; ``seen_ids`` the
    markers seen (written when there is no pose); ``T_base_tcp`` the TCP pose (columns present when ``tcp``)."""
    row = [k, f"{time_s:.6f}", len(pose.used_ids) if pose else 0,
           " ".join(map(str, pose.used_ids if pose else seen_ids))]
    if pose is None:
        return row + [""] * (len(COLUMNS) - 4) + ([""] * len(TCP_COLUMNS) if tcp else [])
    T = pose.T_cam_map
    row += [f"{pose.rms_px:.5f}", *(f"{v:.7f}" for v in T[:3, 3]), *(f"{v:.9f}" for v in quat_from_R(T[:3, :3])),
            f"{pose.sigma_pos_mm:.5f}", f"{pose.sigma_rot_deg:.6f}"]
    if tcp:
        row += [*(f"{v:.7f}" for v in T_base_tcp[:3, 3]), *(f"{v:.9f}" for v in quat_from_R(T_base_tcp[:3, :3]))]
    return row


@dataclass(frozen=True)
class Poses:
    """The rows of a poses.csv as arrays: frames (n,), valid (n,) bool (a pose in that row), t (n,3) m and
    R (n,3,3) of T_cam_map (identity where not valid), n_markers (n,), sigma_pos_mm (n,) (NaN where not valid)."""

    path: Path
    frames: np.ndarray
    valid: np.ndarray
    t: np.ndarray
    R: np.ndarray
    n_markers: np.ndarray
    sigma_pos_mm: np.ndarray

    def T_cam_map(self, k: int) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = self.R[k], self.t[k]
        return T


def read_poses(path: Path) -> Poses:
    """Read a poses.csv; UserError naming the file and the first bad line for anything else."""
    path = Path(path)
    text = read_text(path, "poses CSV", "give the poses CSV that ram estimate wrote")
    try:
        rows = list(csv.DictReader(text.splitlines()))
    except csv.Error:
        raise UserError(f"{path}: not a CSV file: give the poses CSV that ram estimate wrote") from None
    if not rows or any(c not in rows[0] for c in COLUMNS):
        raise UserError(f"{path}: not a ram estimate poses CSV (it needs the columns {', '.join(COLUMNS)})")
    n = len(rows)
    frames = np.zeros(n, int)
    valid = np.zeros(n, bool)
    t = np.zeros((n, 3))
    R = np.tile(np.eye(3), (n, 1, 1))
    n_markers = np.zeros(n, int)
    sigma = np.full(n, np.nan)
    for k, r in enumerate(rows):
        try:
            frames[k] = int(r["frame"])
            n_markers[k] = int(r["n_markers"] or 0)
            if r["tx_m"] not in ("", None):
                t[k] = [float(r["tx_m"]), float(r["ty_m"]), float(r["tz_m"])]
                q = np.array([float(r[c]) for c in ("qw", "qx", "qy", "qz")])
                if not (np.all(np.isfinite(q)) and np.all(np.isfinite(t[k])) and abs(np.linalg.norm(q) - 1) < 1e-3):
                    raise ValueError("not a unit quaternion")
                R[k] = R_from_quat(q)
                sigma[k] = float(r["sigma_pos_mm"]) if r["sigma_pos_mm"] else np.nan
                valid[k] = True
        except (TypeError, ValueError) as e:
            raise UserError(f"{path}, line {k + 2}: not a valid pose row ({e})") from None
    return Poses(path, frames, valid, t, R, n_markers, sigma)
