"""The printable body as a build123d solid: hollow shell, sticker pockets, flange interface, seam pin holes.

Built from the analytic geometry of ``geometry.py`` (planar faces stitched into a shell) so the CAD and the
marker map come from the same numbers. Millimetres throughout.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .config import (FLANGE_BOLT_CLEARANCE_MM, FLANGE_DOWEL_DEPTH_MM, FLANGE_DOWEL_MM, FLANGE_PCD_MM,
                     FLANGE_RECESS_DEPTH_MM, FLANGE_RECESS_MM, DesignConfig)
from .geometry import T_ram_face, inset_polyhedron

PIN_CLEARANCE_MM = 0.2
PIN_DEPTH_MM = 8.0   # per side of a seam


@dataclass(frozen=True)
class PinSite:
    """A dowel pin across a seam: centre (3,) mm and unit axis (3,) (the seam plane's normal)."""

    centre_mm: tuple[float, float, float]
    axis: tuple[float, float, float]


def _solid_from_faces(faces):
    from build123d import Face, Shell, Solid, Wire

    bfaces = [Face(Wire.make_polygon([tuple(map(float, p)) for p in verts], close=True)) for verts, _ in faces]
    return Solid(Shell(bfaces))


def _plane(origin, x_dir, z_dir):
    from build123d import Plane

    return Plane(origin=tuple(map(float, origin)), x_dir=tuple(map(float, x_dir)), z_dir=tuple(map(float, z_dir)))


def outer_solid(cfg: DesignConfig):
    g = cfg.geometry
    return _solid_from_faces([(f.vertices_mm, f.normal) for f in g.faces])


def build_body(cfg: DesignConfig, pins: list[PinSite]):
    """The full single-piece body (before splitting), as a build123d Solid."""
    from build123d import Box, Cylinder, Location

    g = cfg.geometry
    outer = outer_solid(cfg)
    offsets = np.array([cfg.base_mm if f.kind == "base" else cfg.wall_mm for f in g.faces])
    inner = _solid_from_faces(inset_polyhedron(g.halfspaces(), offsets))
    body = outer - inner

    cutters = []
    for f in (g.squares() if not cfg.print_markers else []):   # sticker pockets; printed markers need none
        T = T_ram_face(f)
        loc = Location(_plane(T[:3, 3], T[:3, 0], T[:3, 2]))
        cutters.append(loc * Box(cfg.tile_mm, cfg.tile_mm, 2.0 * cfg.pocket_depth_mm))
    if cfg.print_markers:
        cutters.append(marker_inlays(cfg))
    # ISO 9409-1-50-4-M6: bolts at 45 + 90k degrees, the dowel between two of them at 0 degrees (on +x).
    r = FLANGE_PCD_MM / 2.0
    for k in range(4):
        a = math.radians(45.0 + 90.0 * k)
        cutters.append(Location((r * math.cos(a), r * math.sin(a), cfg.base_mm / 2.0))
                       * Cylinder(FLANGE_BOLT_CLEARANCE_MM / 2.0, cfg.base_mm + 2.0))
    cutters.append(Location((0, 0, 0)) * Cylinder(FLANGE_RECESS_MM / 2.0, 2.0 * FLANGE_RECESS_DEPTH_MM))
    cutters.append(Location((r, 0, 0)) * Cylinder(FLANGE_DOWEL_MM / 2.0, 2.0 * FLANGE_DOWEL_DEPTH_MM))
    for p in pins:
        axis = np.array(p.axis)
        x_dir = np.cross(axis, [0.0, 0.0, 1.0]) if abs(axis[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
        loc = Location(_plane(p.centre_mm, x_dir, axis))
        cutters.append(loc * Cylinder((cfg.pin_mm + PIN_CLEARANCE_MM) / 2.0, 2.0 * PIN_DEPTH_MM))
    for c in cutters:
        body = body - c
    return body


def _inlay_boxes(cfg: DesignConfig) -> dict[str, list]:
    """Face name -> the boxes of its marker's dark cells, ``inlay_mm`` deep under the face; a run of dark
    cells along a row is one box."""
    from build123d import Box, Location

    from .marker_image import ink_runs, marker_cells

    out = {}
    mod = cfg.module_mm
    for face, mid in cfg.marker_ids().items():
        T = cfg.T_ram_marker(face)
        boxes = []
        for r, start, end in ink_runs(marker_cells(cfg.dict_info, mid)):
            cx = -cfg.marker_mm / 2 + (start + end) / 2 * mod
            cy = cfg.marker_mm / 2 - (r + 0.5) * mod
            o = T[:3, 3] + T[:3, 0] * cx + T[:3, 1] * cy - T[:3, 2] * (cfg.inlay_mm / 2)
            boxes.append(Location(_plane(o, T[:3, 0], T[:3, 2])) * Box((end - start) * mod, mod, cfg.inlay_mm))
        out[face] = boxes
    return out


def marker_inlays(cfg: DesignConfig):
    """All dark cells as one Compound of boxes: the cavity the second filament fills in the body."""
    from build123d import Compound

    return Compound([b for boxes in _inlay_boxes(cfg).values() for b in boxes])


def marker_inlay_solids(cfg: DesignConfig):
    """The inlays fused into one solid per face (touching boxes merged), for the second filament's mesh."""
    from build123d import Compound

    return Compound([b[0].fuse(*b[1:]) if len(b) > 1 else b[0] for b in _inlay_boxes(cfg).values() if b])


def export_mesh_and_step(shape, stl_path, step_path=None, *, tolerance_mm: float = 0.02) -> None:
    """Write STL (and STEP) of a build123d shape; paths should be staging paths (see atomic.py)."""
    from build123d import export_step, export_stl

    export_stl(shape, str(stl_path), tolerance=tolerance_mm, angular_tolerance=0.1)
    if step_path is not None:
        export_step(shape, str(step_path))
