"""Scoring a measured map against the truth (the simulator's as-built corners): the figures the benchmarks,
the demo and the tests report."""

from __future__ import annotations

import numpy as np

from ramdesign.markermap import MarkerMap
from ramdesign.transforms import rigid_fit


def map_errors(mm: MarkerMap, truth: dict[int, np.ndarray]) -> dict:
    """Rigid alignment (no scale) of the map onto the truth over their common markers.

    truth: id -> (4,3) corners, meters. Returns rms_mm, scale_ppm (map size over true size, minus one),
    markers, and the aligned errors (n,3) in meters (marker by marker, corners TL TR BR BL) with their ids.
    """
    ids = [i for i in mm.ids if i in truth]
    A = np.vstack([mm.corners_m[i] for i in ids])
    B = np.vstack([np.asarray(truth[i], float) for i in ids])
    T = rigid_fit(A, B)
    E = A @ T[:3, :3].T + T[:3, 3] - B
    scale = np.sum(np.linalg.norm(A - A.mean(0), axis=1)) / np.sum(np.linalg.norm(B - B.mean(0), axis=1)) - 1.0
    return {"rms_mm": float(np.sqrt(np.mean(np.sum(E ** 2, axis=1))) * 1000.0), "scale_ppm": float(scale * 1e6),
            "markers": len(ids), "errors_m": E, "ids": ids, "R_truth_map": T[:3, :3]}


def truth_markers(truth_json: dict) -> dict[int, np.ndarray]:
    """id -> (4,3) from a ``truth.json`` dictionary."""
    return {int(k): np.asarray(v, float) for k, v in truth_json["markers"].items()}
