"""The target as the simulator sees it: body faces and stickers as renderable layers, as designed or as built.

"As built" perturbs what fabrication perturbs: each sticker lands off its pocket centre and turned in its
plane, each pocket floor (and so each sticker) is tilted a little, and the print may be scaled. The true
marker corners (the simulator's ground truth) follow from the perturbed sticker poses.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from ramdesign.config import DesignConfig
from ramdesign.errors import UserError
from ramdesign.geometry import MARKER_FACES, marker_corners_local
from ramdesign.marker_image import marker_cells
from ramdesign.markermap import MarkerMap
from ramdesign.transforms import R_from_r, transform_points

from mapper.sim.render import GridTexture, Layer, PolygonTexture

ALBEDO_BODY = 0.62      # light grey PLA
ALBEDO_PAPER = 0.90
ALBEDO_INK = 0.05


def sticker_texture(cells: np.ndarray, marker_m: float, tile_m: float, *, under: float) -> GridTexture:
    """A printed tile as a grid texture: paper with ink cells, as changes over a surface of albedo ``under``.

    cells: (m,m) bool, True = ink, row 0 at the marker's top (largest y). The table is indexed
    [x region, y region], regions ordered by increasing coordinate.
    """
    m = cells.shape[0]
    mod = marker_m / m
    b = np.r_[-tile_m / 2, -marker_m / 2 + mod * np.arange(m + 1), tile_m / 2]
    val = np.zeros((m + 4, m + 4))
    val[1:-1, 1:-1] = ALBEDO_PAPER - under
    val[2:-2, 2:-2] = np.where(cells[::-1, :].T, ALBEDO_INK - under, ALBEDO_PAPER - under)
    return GridTexture(b, b, val, np.zeros_like(val))


@dataclass(frozen=True)
class Sticker:
    """One printed marker tile: pose of its frame in the RAM frame (meters), sizes in meters, cell pattern."""

    marker_id: int
    face: str
    T_ram_marker: np.ndarray
    marker_m: float
    tile_m: float
    cells: np.ndarray

    def corners_m(self) -> np.ndarray:
        """(4,3) true corners in the RAM frame, order TL TR BR BL."""
        return transform_points(self.T_ram_marker, marker_corners_local(self.marker_m))


@dataclass(frozen=True)
class TargetModel:
    """Body (from the design parameters) plus stickers; ``scale`` is the print's scale factor."""

    config: DesignConfig
    stickers: tuple[Sticker, ...]
    scale: float = 1.0

    @classmethod
    def from_design(cls, design_yml: Path) -> "TargetModel":
        """Load ``design.yml`` and the ``design.json`` beside it (``ram design`` writes both)."""
        design_yml = Path(design_yml)
        dj = design_yml.with_name("design.json")
        if not design_yml.is_file():
            raise UserError(f"design map {design_yml} not found: give the design.yml that ram design wrote")
        mm = MarkerMap.load(design_yml)          # first: a file of another kind is named as such
        if not dj.is_file():
            raise UserError(f"{dj} not found: the simulator needs the design.json that ram design writes beside "
                            f"{design_yml.name}")
        try:
            params = json.loads(dj.read_text())["parameters"]
            params["bed_mm"] = tuple(params["bed_mm"])
            cfg = DesignConfig(**params).validate()
        except (ValueError, KeyError, TypeError) as e:
            raise UserError(f"{dj}: not a ram design summary ({e})") from None
        return cls.from_map(cfg, mm)

    @classmethod
    def from_map(cls, cfg: DesignConfig, mm: MarkerMap) -> "TargetModel":
        """Stickers where a marker map puts them (each on the square face its centre lies on)."""
        d = cfg.dict_info
        faces = {name: cfg.geometry.by_name[name] for name in MARKER_FACES}
        stickers = []
        for mid in mm.ids:
            c = mm.corners_m[mid]
            x = c[1] - c[0]
            y = c[0] - c[3]
            side = float(np.mean(np.linalg.norm(c - np.roll(c, -1, axis=0), axis=1)))
            x /= np.linalg.norm(x)
            y -= (y @ x) * x
            y /= np.linalg.norm(y)
            T = np.eye(4)
            T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, np.cross(x, y), c.mean(axis=0)
            centre_mm = T[:3, 3] * 1000.0
            face = min(faces, key=lambda n: np.linalg.norm(faces[n].centre_mm - centre_mm))
            if mid >= d.n_markers:
                raise UserError(f"marker id {mid} is not in {d.cv_name} (ids 0..{d.n_markers - 1})")
            stickers.append(Sticker(mid, face, T, side, cfg.tile_mm / 1000.0, marker_cells(d, mid)))
        return cls(cfg, tuple(stickers))

    def true_map(self) -> MarkerMap:
        return MarkerMap(self.config.dict_info.file_name, {s.marker_id: s.corners_m() for s in self.stickers})

    def as_built(self, rng: np.random.Generator, *, offset_rms_mm: float, turn_rms_deg: float,
                 tilt_rms_deg: float | None = None, scale: float = 1.0) -> "TargetModel":
        """A fabricated copy: per sticker an in-plane offset (RMS ``offset_rms_mm``), a turn about its normal
        (RMS ``turn_rms_deg``), a tilt about a random in-plane axis (RMS ``tilt_rms_deg``, default half of
        ``turn_rms_deg``), and the whole body scaled by ``scale``."""
        tilt = 0.5 * turn_rms_deg if tilt_rms_deg is None else tilt_rms_deg
        out = []
        for s in self.stickers:
            off = rng.normal(0.0, offset_rms_mm / math.sqrt(2.0), 2) / 1000.0
            turn = math.radians(rng.normal(0.0, turn_rms_deg))
            axis_angle = rng.uniform(0, 2 * math.pi)
            tilt_rad = math.radians(rng.normal(0.0, tilt))
            r_local = np.array([math.cos(axis_angle) * tilt_rad, math.sin(axis_angle) * tilt_rad, turn])
            D = np.eye(4)
            D[:3, :3] = R_from_r(r_local)
            D[:2, 3] = off
            T = s.T_ram_marker.copy()
            T[:3, 3] *= scale
            out.append(replace(s, T_ram_marker=T @ D))
        return replace(self, stickers=tuple(out), scale=self.scale * scale)

    def layers(self) -> list[Layer]:
        """Body faces (PLA) and stickers (paper and ink, as changes over the face they lie on)."""
        layers = []
        g = self.config.geometry
        k = self.scale / 1000.0
        for f in g.faces:
            z = f.normal
            x = f.vertices_mm[1] - f.vertices_mm[0]
            x /= np.linalg.norm(x)
            y = np.cross(z, x)
            T = np.eye(4)
            T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, f.centre_mm * k
            local = (f.vertices_mm - f.centre_mm) @ np.column_stack([x, y]) * k
            if f.kind == "square":
                h = float(np.max(np.abs(local)))
                b = np.array([-h, h])
                tab = np.zeros((3, 3))
                tab[1, 1] = 1.0
                tex = GridTexture(b, b, tab * ALBEDO_BODY, tab.copy())
                # a square's local axes follow its edges, so its outline is axis-aligned
            else:
                tex = PolygonTexture(local, ALBEDO_BODY)
            layers.append(Layer(f.name, T, tex))
        for s in self.stickers:
            tex = sticker_texture(s.cells, s.marker_m, s.tile_m, under=ALBEDO_BODY)
            layers.append(Layer(f"marker{s.marker_id}", s.T_ram_marker, tex))
        return layers

    def contains(self, p_ram_m: np.ndarray, margin_m: float = 0.0) -> bool:
        """Whether a point (RAM frame, meters) lies inside the body grown by ``margin_m``."""
        hs = self.config.geometry.halfspaces()
        d = hs[:, :3] @ (np.asarray(p_ram_m) * 1000.0 / self.scale) - hs[:, 3]
        return bool(np.all(d <= margin_m * 1000.0))
