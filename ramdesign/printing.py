"""Placing each part on the printer bed: choose the flat face it rests on and its rotation on the bed.

Works on the part's triangle mesh (trimesh): candidate supports are its largest planar facets; the chosen one
is the largest that lets the part fit inside the bed volume (with margins) after an in-plane rotation.
"""

from __future__ import annotations

import math

import numpy as np

from .errors import UserError
from .split import BED_MARGIN_MM, fit_angle_deg


def _rotation_to_minus_z(n: np.ndarray) -> np.ndarray:
    """(3,3) rotation taking unit vector n onto (0,0,-1)."""
    target = np.array([0.0, 0.0, -1.0])
    v = np.cross(n, target)
    c = float(n @ target)
    if np.linalg.norm(v) < 1e-12:
        return np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + vx + vx @ vx * (1.0 / (1.0 + c))


def place_on_bed(mesh, bed_mm: tuple[float, float, float], *, name: str = "part"):
    """Return (T_print_part (4,4), support area mm^2) placing ``mesh`` on the bed; UserError if none fits.

    The result puts the support facet on z = 0 and the footprint's bounding box centred at the bed centre.
    """
    bw, bd, bh = bed_mm
    order = np.argsort(mesh.facets_area)[::-1][:12]
    for k in order:
        n = mesh.facets_normal[k]
        R = _rotation_to_minus_z(n / np.linalg.norm(n))
        v = mesh.vertices @ R.T
        if np.ptp(v[:, 2]) > bh - BED_MARGIN_MM:
            continue
        # The facet must be the lowest thing: nothing below its plane.
        zf = float((mesh.vertices[mesh.faces[mesh.facets[k][0]][0]] @ R.T)[2])
        if v[:, 2].min() < zf - 1e-6:
            continue
        ang = fit_angle_deg(v[:, :2], bw, bd)
        if ang is None:
            continue
        a = math.radians(ang)
        Rz = np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])
        Rt = Rz @ R
        w = mesh.vertices @ Rt.T
        lo, hi = w.min(axis=0), w.max(axis=0)
        T = np.eye(4)
        T[:3, :3] = Rt
        T[:3, 3] = [bw / 2 - (lo[0] + hi[0]) / 2, bd / 2 - (lo[1] + hi[1]) / 2, -lo[2]]
        return T, float(mesh.facets_area[k])
    ext = np.ptp(mesh.vertices, axis=0)
    raise UserError(f"{name} ({ext[0]:.0f}x{ext[1]:.0f}x{ext[2]:.0f} mm) fits the "
                    f"{'x'.join(f'{v:g}' for v in bed_mm)} mm bed in no orientation: give a larger --bed-mm")
