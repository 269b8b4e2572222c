"""The simulator's truth (``truth.json``: as-built marker corners and per-frame poses) read back, and a
measured map scored against it: the figures the benchmarks, the demo, ``ram check --truth`` and the tests
report."""

from __future__ import annotations

import numpy as np

from ramdesign.errors import UserError
from ramdesign.markermap import MarkerMap
from ramdesign.transforms import rigid_fit, transform_points
from ramdesign.userfiles import read_json


def load_truth(path) -> dict:
    """A ``truth.json`` of ``ram simulate``, checked: "markers" (id -> (4,3) corners, m) and "frames" (each
    with a frame number and a (4,4) T_cam_ram); UserError naming the file otherwise."""
    hint = "give the truth.json that ram simulate wrote"
    tj = read_json(path, "simulation truth file", hint)
    try:
        truth_markers(tj)
        for f in tj["frames"]:
            int(f["frame"])
            if np.asarray(f["T_cam_ram"], float).shape != (4, 4):
                raise ValueError
    except (KeyError, TypeError, ValueError):
        raise UserError(f"{path}: not a simulation truth file (markers and frames with T_cam_ram): {hint}") from None
    if not tj["frames"]:
        raise UserError(f"{path}: the truth has no frames: {hint}")
    return tj


def map_errors(mm: MarkerMap, truth: dict[int, np.ndarray]) -> dict:
    """Rigid alignment (no scale) of the map onto the truth over their common markers.

    truth: id -> (4,3) corners, meters. Returns rms_mm, scale_ppm (map size over true size, minus one),
    shape_rms_mm (the RMS once the scale error is taken out too), markers, and the aligned errors (n,3) in
    meters (marker by marker, corners TL TR BR BL) with their ids.
    """
    ids = [i for i in mm.ids if i in truth]
    A = np.vstack([mm.corners_m[i] for i in ids])
    B = np.vstack([np.asarray(truth[i], float) for i in ids])
    T = rigid_fit(A, B)
    E = A @ T[:3, :3].T + T[:3, 3] - B
    scale = np.sum(np.linalg.norm(A - A.mean(0), axis=1)) / np.sum(np.linalg.norm(B - B.mean(0), axis=1)) - 1.0
    # the shape alone: the map shrunk by its scale error first (a print's own scale is seldom known)
    As = (A - A.mean(0)) / (1.0 + scale)
    Es = transform_points(rigid_fit(As, B), As) - B
    return {"rms_mm": float(np.sqrt(np.mean(np.sum(E ** 2, axis=1))) * 1000.0), "scale_ppm": float(scale * 1e6),
            "shape_rms_mm": float(np.sqrt(np.mean(np.sum(Es ** 2, axis=1))) * 1000.0),
            "markers": len(ids), "errors_m": E, "ids": ids, "R_truth_map": T[:3, :3]}


def truth_markers(truth_json: dict) -> dict[int, np.ndarray]:
    """id -> (4,3) corners (m) from a ``truth.json`` dictionary."""
    out = {int(k): np.asarray(v, float) for k, v in truth_json["markers"].items()}
    if any(c.shape != (4, 3) for c in out.values()):
        raise ValueError("marker corners must be 4 x 3")
    return out
