"""Accuracy and repeatability at static stations, in the thesis's terms (its equations 4.34-4.52) and
ISO 9283's (pose accuracy AP, pose repeatability RP = l-bar + 3 S_l, orientation RP = +-3 S).

Pure functions over arrays of poses: positions (n,3) in meters, rotations (n,3,3).
"""

from __future__ import annotations

import numpy as np

from ramdesign.transforms import nearest_rotation, r_from_R


def mean_rotation(R: np.ndarray) -> np.ndarray:
    """Chordal mean of (n,3,3) rotations."""
    return nearest_rotation(R.sum(axis=0))


def iso9283_rp(t: np.ndarray) -> dict:
    """ISO 9283 position repeatability of (n,3) positions (m): l-bar (mean distance from the barycentre),
    S_l (its sample standard deviation) and RP = l-bar + 3 S_l, in mm."""
    l = np.linalg.norm(t - t.mean(axis=0), axis=1) * 1000.0
    S_l = float(np.std(l, ddof=1)) if len(t) > 1 else 0.0
    return {"l_bar_mm": float(l.mean()), "S_l_mm": S_l, "RP_mm": float(l.mean() + 3.0 * S_l)}


def station_stats(t: np.ndarray, R: np.ndarray, *, t_true: np.ndarray | None = None,
                  R_true: np.ndarray | None = None) -> dict:
    """Barycentre, repeatability and (with truth) accuracy of one station. Lengths in mm, angles in degrees."""
    n = len(t)
    bary = t.mean(axis=0)
    Rm = mean_rotation(R)
    ang = np.array([np.degrees(r_from_R(Rm.T @ Ri)) for Ri in R])        # (n,3) about the mean's axes
    S_ang = np.std(ang, axis=0, ddof=1) if n > 1 else np.zeros(3)
    out = {"frames": n, "barycentre_m": bary.tolist(),
           "repeatability": {**iso9283_rp(t), "RP_rot_deg": (3.0 * S_ang).tolist(), "std_xyz_mm": (np.std(t, axis=0, ddof=1) * 1000).tolist()
                             if n > 1 else [0.0, 0.0, 0.0]}}
    if t_true is not None:
        d = (bary - t_true) * 1000.0
        per = np.linalg.norm(t - t_true, axis=1) * 1000.0
        out["accuracy"] = {"PA_xyz_mm": d.tolist(), "AP_mm": float(np.linalg.norm(d)),
                           "per_frame_median_mm": float(np.median(per)), "per_frame_max_mm": float(per.max())}
        if R_true is not None:
            e = np.degrees(r_from_R(R_true.T @ Rm))
            per_rot = [float(np.degrees(np.linalg.norm(r_from_R(R_true.T @ Ri)))) for Ri in R]
            out["accuracy"].update({"AP_rot_xyz_deg": e.tolist(), "AP_rot_deg": float(np.linalg.norm(e)),
                                    "per_frame_rot_median_deg": float(np.median(per_rot))})
    return out


def find_stations(t: np.ndarray, valid: np.ndarray, *, jump_mm: float = 5.0, min_frames: int = 5) -> list[np.ndarray]:
    """Index arrays of runs of consecutive frames whose position moves less than ``jump_mm`` frame to frame."""
    runs, cur = [], []
    for k in range(len(t)):
        if not valid[k]:
            if len(cur) >= min_frames:
                runs.append(np.array(cur))
            cur = []
            continue
        if cur and np.linalg.norm(t[k] - t[cur[-1]]) * 1000.0 > jump_mm:
            if len(cur) >= min_frames:
                runs.append(np.array(cur))
            cur = []
        cur.append(k)
    if len(cur) >= min_frames:
        runs.append(np.array(cur))
    return runs
