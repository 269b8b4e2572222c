"""Splitting the body into parts that fit a printer bed, along face edges so no sticker crosses a seam.

The seams lie on the four vertical planes x = +-a/2 and y = +-a/2 (a = edge): each of them runs exactly
along edges of the solid (the top square's edges, the upper ring's square-triangle edges and the vertical
edges of the equatorial band), so every marker face lies wholly inside one of the 3 x 3 grid cells.
Neighbouring cells are then merged greedily while the merged part still fits the bed standing upright.
Pins across each seam (in the base plate) align the parts; see ``parts/README.md`` written by the designer.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .cad import PIN_DEPTH_MM, PinSite
from .config import DesignConfig
from .errors import UserError

BED_MARGIN_MM = 3.0
BIG = 1.0e4

Cell = tuple[int, int]   # (i, j): i indexes x bands, j y bands; 0 = negative side, 1 = centre, 2 = positive


def bands(s: float) -> list[tuple[float, float]]:
    return [(-BIG, -s), (-s, s), (s, BIG)]


def _octagon_xy(cfg: DesignConfig) -> np.ndarray:
    base = cfg.geometry.by_name["BASE"]
    return base.vertices_mm[:, :2]


def _clip(poly: np.ndarray, x0: float, x1: float, y0: float, y1: float) -> np.ndarray:
    """Sutherland-Hodgman clip of a convex polygon (n,2) by an axis-aligned rectangle."""
    def clip_edge(pts, inside, cross):
        out = []
        for k in range(len(pts)):
            p, q = pts[k - 1], pts[k]
            if inside(q):
                if not inside(p):
                    out.append(cross(p, q))
                out.append(q)
            elif inside(p):
                out.append(cross(p, q))
        return out

    def at_x(x):
        return lambda p, q: np.array([x, p[1] + (q[1] - p[1]) * (x - p[0]) / (q[0] - p[0])])

    def at_y(y):
        return lambda p, q: np.array([p[0] + (q[0] - p[0]) * (y - p[1]) / (q[1] - p[1]), y])

    pts = list(poly)
    for inside, cross in ((lambda p: p[0] >= x0, at_x(x0)), (lambda p: p[0] <= x1, at_x(x1)),
                          (lambda p: p[1] >= y0, at_y(y0)), (lambda p: p[1] <= y1, at_y(y1))):
        pts = clip_edge(pts, inside, cross)
        if not pts:
            return np.zeros((0, 2))
    return np.array(pts)


def footprint_xy(cfg: DesignConfig, cells: frozenset[Cell]) -> np.ndarray:
    """(n,2) corner points of the upright footprint of a group of cells."""
    cell_bands = bands(cfg.edge_mm / 2.0)
    oct_xy = _octagon_xy(cfg)
    pts = [_clip(oct_xy, *cell_bands[i], *cell_bands[j]) for i, j in cells]
    return np.vstack([p for p in pts if len(p)])


def fit_angle_deg(points_xy: np.ndarray, bed_w: float, bed_d: float) -> float | None:
    """Smallest in-plane rotation (degrees, 0.5 degree steps) that fits the points in the bed, or None."""
    centred = points_xy - points_xy.mean(axis=0)
    for step in range(0, 360):
        a = math.radians(step * 0.5)
        R = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
        q = centred @ R.T
        w, d = np.ptp(q[:, 0]), np.ptp(q[:, 1])
        if w <= bed_w - 2 * BED_MARGIN_MM and d <= bed_d - 2 * BED_MARGIN_MM:
            return step * 0.5
    return None


def _fits_upright(cfg: DesignConfig, cells: frozenset[Cell]) -> bool:
    w, d, h = cfg.bed_mm
    if cfg.geometry.height_mm > h - BED_MARGIN_MM:
        return False
    return fit_angle_deg(footprint_xy(cfg, cells), w, d) is not None


def _adjacent(a: frozenset[Cell], b: frozenset[Cell]) -> bool:
    return any(abs(p[0] - q[0]) + abs(p[1] - q[1]) == 1 for p in a for q in b)


def group_cells(cfg: DesignConfig) -> list[frozenset[Cell]]:
    """Partition the 3 x 3 cells into as few bed-fitting groups as the greedy merge finds (deterministic)."""
    groups = [frozenset({(i, j)}) for i in range(3) for j in range(3)]
    all_cells = frozenset(c for g in groups for c in g)
    if _fits_upright(cfg, all_cells):
        return [all_cells]
    for g in groups:
        if not _fits_upright(cfg, g):
            need = np.ptp(footprint_xy(cfg, g), axis=0)
            raise UserError(f"--bed-mm {'x'.join(f'{v:g}' for v in cfg.bed_mm)} is too small for any part of a "
                            f"{cfg.edge_mm:g} mm body: a part needs about {need[0]:.0f}x{need[1]:.0f}x"
                            f"{cfg.geometry.height_mm:.0f} mm (plus {BED_MARGIN_MM:g} mm margins)")
    while True:
        best = None
        for ia in range(len(groups)):
            for ib in range(ia + 1, len(groups)):
                a, b = groups[ia], groups[ib]
                if not _adjacent(a, b):
                    continue
                u = a | b
                if not _fits_upright(cfg, u):
                    continue
                area = _hull_area(footprint_xy(cfg, u))
                key = (len(u), area, sorted(u))
                if best is None or key < best[0]:
                    best = (key, ia, ib)
        if best is None:
            break
        _, ia, ib = best
        merged = groups[ia] | groups[ib]
        groups = [g for k, g in enumerate(groups) if k not in (ia, ib)] + [merged]
    return sorted(groups, key=lambda g: sorted(g))


def _hull_area(pts: np.ndarray) -> float:
    from scipy.spatial import ConvexHull

    return float(ConvexHull(pts).volume)


def seam_pins(cfg: DesignConfig, groups: list[frozenset[Cell]]) -> list[PinSite]:
    """Two dowel pins in the base plate across every seam segment between different groups."""
    s = cfg.edge_mm / 2.0
    c = cfg.geometry.width_mm / 2.0
    owner = {cell: k for k, g in enumerate(groups) for cell in g}
    ranges = [(-c, -s), (-s, s), (s, c)]   # the extent of each band inside the body
    z = cfg.base_mm / 2.0
    pins = []
    for (i, j), k in sorted(owner.items()):
        for di, dj in ((1, 0), (0, 1)):
            nb = (i + di, j + dj)
            if nb not in owner or owner[nb] == k:
                continue
            if di:   # seam on x = const, runs along y in band j
                x = ranges[i][1]
                y0, y1 = ranges[j]
                pts = [(x, y0 + f * (y1 - y0)) for f in (0.3, 0.7)]
                axis = (1.0, 0.0, 0.0)
            else:
                y = ranges[j][1]
                x0, x1 = ranges[i]
                pts = [(x0 + f * (x1 - x0), y) for f in (0.3, 0.7)]
                axis = (0.0, 1.0, 0.0)
            for px, py in pts:
                if _pin_inside(cfg, px, py, axis):
                    pins.append(PinSite((px, py, z), axis))
    return pins


def _pin_inside(cfg: DesignConfig, x: float, y: float, axis) -> bool:
    """A pin hole fits when both its ends stay a wall's width inside the octagon."""
    octagon = [f for f in cfg.geometry.faces if f.kind == "square" and abs(f.normal[2]) < 1e-9]
    r = (cfg.pin_mm + 1.0) / 2.0
    for sgn in (-1.0, 1.0):
        p = np.array([x + sgn * PIN_DEPTH_MM * axis[0], y + sgn * PIN_DEPTH_MM * axis[1], 0.0])
        for f in octagon:
            if f.normal @ (p - f.centre_mm * np.array([1, 1, 0])) > -(cfg.wall_mm + r):
                return False
    return True


@dataclass(frozen=True)
class Part:
    """One printable part: its file name, the cells it covers, the marker faces it carries, its print pose."""

    name: str
    cells: tuple[Cell, ...]
    faces: tuple[str, ...]
    T_print_ram: np.ndarray     # (4,4): RAM coordinates -> printer bed coordinates (mm)
    size_mm: tuple[float, float, float]
    support_face: str           # which flat face rests on the bed


def cell_of_point(cfg: DesignConfig, p: np.ndarray) -> Cell:
    s = cfg.edge_mm / 2.0
    return (0 if p[0] < -s else 1 if p[0] <= s else 2, 0 if p[1] < -s else 1 if p[1] <= s else 2)
