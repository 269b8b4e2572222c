"""Pure geometry of the RAM body, a rhombicuboctahedron cut at its base: vertices, faces, marker frames, dihedral angles.

All lengths in millimetres, all poses as (4,4) homogeneous matrices named ``T_a_b`` (maps b-coordinates
into frame a), in the RAM frame of ``docs/conventions.md``: origin at the centre of the octagonal base,
+z up through the top square, +x through the centre of the equatorial face ``E000``.

The solid is a rhombicuboctahedron (18 squares, 8 triangles) with its lowest ring and bottom square cut
away at the bottom of the equatorial band: 13 squares, 4 triangles and a regular octagon as the base.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np


SQRT2 = math.sqrt(2.0)

# Marker order on the faces; marker id = first_id + index in this tuple.
MARKER_FACES = ("TOP", "U000", "U090", "U180", "U270",
                "E000", "E045", "E090", "E135", "E180", "E225", "E270", "E315")


@dataclass(frozen=True)
class Face:
    """One planar face.

    name: ``TOP``, ``U<az>`` (upper ring square), ``E<az>`` (equatorial square), ``T<az>`` (triangle) or
        ``BASE``; ``<az>`` is the azimuth of the outward normal in degrees from +x towards +y.
    kind: ``square``, ``triangle`` or ``base``.
    vertices_mm: (n,3) float, counter-clockwise seen from outside (right-handed about ``normal``).
    normal: (3,) float, unit, outward.
    """

    name: str
    kind: str
    vertices_mm: np.ndarray
    normal: np.ndarray

    @property
    def centre_mm(self) -> np.ndarray:
        return self.vertices_mm.mean(axis=0)

    @property
    def area_mm2(self) -> float:
        v = self.vertices_mm
        return 0.5 * float(np.linalg.norm(np.sum(np.cross(v, np.roll(v, -1, axis=0)), axis=0)))


@dataclass(frozen=True)
class RamGeometry:
    """The cut rhombicuboctahedron of edge ``edge_mm`` in the RAM frame."""

    edge_mm: float
    faces: tuple[Face, ...] = field(repr=False)

    # Analytic dimensions (tested against the vertex data).
    @property
    def width_mm(self) -> float:
        """Across the flats of the octagonal base and equatorial band: a(1 + sqrt 2)."""
        return self.edge_mm * (1.0 + SQRT2)

    @property
    def height_mm(self) -> float:
        """Base to top square: a(1 + sqrt(2)/2)."""
        return self.edge_mm * (1.0 + SQRT2 / 2.0)

    @property
    def width_across_corners_mm(self) -> float:
        return self.width_mm / math.cos(math.pi / 8.0)

    @property
    def volume_mm3(self) -> float:
        """Solid volume: half the full rhombicuboctahedron plus half the octagonal prism of the band."""
        a = self.edge_mm
        full = (12.0 + 10.0 * SQRT2) / 3.0 * a ** 3
        band = 2.0 * (1.0 + SQRT2) * a ** 2 * a
        return 0.5 * (full + band)

    @cached_property
    def by_name(self) -> dict[str, Face]:
        return {f.name: f for f in self.faces}

    def squares(self) -> list[Face]:
        return [f for f in self.faces if f.kind == "square"]

    def halfspaces(self) -> np.ndarray:
        """(n,4) float: rows (nx, ny, nz, d) with n . x <= d inside, one per face."""
        return np.array([[*f.normal, float(f.normal @ f.vertices_mm[0])] for f in self.faces])


def _vertices(edge_mm: float) -> np.ndarray:
    s = edge_mm / 2.0
    c = s * (1.0 + SQRT2)
    pts = set()
    for perm in set(itertools.permutations((s, s, c))):
        for signs in itertools.product((-1, 1), repeat=3):
            p = tuple(sign * v for sign, v in zip(signs, perm))
            if p[2] >= -s - 1e-9:  # drop the lowest ring: the cut at the bottom of the band
                pts.add(p)
    v = np.array(sorted(pts), dtype=float)
    v[:, 2] += s  # base plane at z = 0
    return v


def _azimuth_deg(n: np.ndarray) -> int:
    return int(round(math.degrees(math.atan2(n[1], n[0])))) % 360


def _ccw(points: np.ndarray, normal: np.ndarray) -> np.ndarray:
    c = points.mean(axis=0)
    u = points[0] - c
    u /= np.linalg.norm(u)
    v = np.cross(normal, u)
    ang = np.arctan2((points - c) @ v, (points - c) @ u)
    return points[np.argsort(ang)]


def polyhedron_faces(points: np.ndarray, *, tol: float = 1e-6) -> list[tuple[np.ndarray, np.ndarray]]:
    """Faces of the convex hull of ``points`` (n,3) as (vertices CCW from outside, outward unit normal)."""
    from scipy.spatial import ConvexHull

    hull = ConvexHull(points)
    groups: dict[tuple, set[int]] = {}
    normals: dict[tuple, np.ndarray] = {}
    scale = max(1.0, float(np.abs(points).max()))
    for simplex, eq in zip(hull.simplices, hull.equations):
        key = tuple(np.round(np.r_[eq[:3], eq[3] / scale] / tol).astype(np.int64))
        groups.setdefault(key, set()).update(int(i) for i in simplex)
        normals[key] = eq[:3] / np.linalg.norm(eq[:3])
    out = []
    for key, idx in groups.items():
        n = normals[key]
        out.append((_ccw(points[sorted(idx)], n), n))
    return out


def cut_rhombicuboctahedron(edge_mm: float) -> RamGeometry:
    """Build the RAM body geometry for edge length ``edge_mm`` (> 0)."""
    if not (edge_mm > 0 and math.isfinite(edge_mm)):
        raise ValueError(f"edge_mm must be a positive number, got {edge_mm!r}")
    faces = []
    for verts, n in polyhedron_faces(_vertices(edge_mm)):
        k = len(verts)
        if k == 8:
            name, kind = "BASE", "base"
        elif k == 3:
            name, kind = f"T{_azimuth_deg(n):03d}", "triangle"
        elif n[2] > 0.99:
            name, kind = "TOP", "square"
        elif abs(n[2]) < 1e-9:
            name, kind = f"E{_azimuth_deg(n):03d}", "square"
        else:
            name, kind = f"U{_azimuth_deg(n):03d}", "square"
        faces.append(Face(name=name, kind=kind, vertices_mm=verts, normal=n))
    order = {name: i for i, name in enumerate(MARKER_FACES)}
    faces.sort(key=lambda f: (order.get(f.name, 99), f.name))
    return RamGeometry(edge_mm=float(edge_mm), faces=tuple(faces))


def T_ram_face(face: Face) -> np.ndarray:
    """(4,4) pose of a face's marker frame in the RAM frame.

    Origin at the face centre, z along the outward normal, y "up the face": the projection of the RAM +z
    axis onto the face plane; on the horizontal TOP face y is RAM +x. x = y cross z (right-handed).
    """
    z = face.normal / np.linalg.norm(face.normal)
    up = np.array([0.0, 0.0, 1.0]) if abs(z[2]) < 0.99 else np.array([1.0, 0.0, 0.0])
    y = up - (up @ z) * z
    y /= np.linalg.norm(y)
    x = np.cross(y, z)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, face.centre_mm
    return T


def marker_corners_local(side: float) -> np.ndarray:
    """(4,3) corners of a square of side ``side`` in its own frame, ArUco order TL, TR, BR, BL."""
    h = side / 2.0
    return np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])


def dihedral_angles_deg(geom: RamGeometry) -> list[tuple[str, str, float]]:
    """Interior dihedral angle at every edge: (face a, face b, degrees), faces sharing two vertices."""
    out = []
    tol = 1e-6 * geom.edge_mm
    for fa, fb in itertools.combinations(geom.faces, 2):
        d = np.linalg.norm(fa.vertices_mm[:, None, :] - fb.vertices_mm[None, :, :], axis=2)
        if int((d < tol).sum()) == 2:
            cosang = float(np.clip(fa.normal @ fb.normal, -1.0, 1.0))
            out.append((fa.name, fb.name, 180.0 - math.degrees(math.acos(cosang))))
    return out


def inset_polyhedron(halfspaces: np.ndarray, offsets_mm: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """Faces of the convex polyhedron whose planes move inward by ``offsets_mm`` (one per half-space).

    Returns [] when the offsets leave no interior (a wall too thick for the body).
    """
    from scipy.optimize import linprog
    from scipy.spatial import HalfspaceIntersection

    A = halfspaces[:, :3]
    b = halfspaces[:, 3] - np.asarray(offsets_mm, dtype=float)
    # Chebyshev centre: the interior point farthest from every plane.
    res = linprog(c=[0, 0, 0, -1], A_ub=np.c_[A, np.ones(len(A))], b_ub=b, bounds=[(None, None)] * 3 + [(0, None)])
    if not res.success or res.x[3] <= 1e-6:
        return []
    hs = HalfspaceIntersection(np.c_[A, -b], res.x[:3])
    return polyhedron_faces(hs.intersections)


def polygon_volume_mm3(faces: list[tuple[np.ndarray, np.ndarray]]) -> float:
    """Volume of a closed polyhedron from CCW faces (divergence theorem)."""
    vol = 0.0
    for verts, _ in faces:
        for i in range(1, len(verts) - 1):
            vol += float(np.dot(verts[0], np.cross(verts[i], verts[i + 1]))) / 6.0
    return vol
