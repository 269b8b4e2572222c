"""The design parameters (one frozen config) and the layout they imply: which marker sits where, how big.

``DesignConfig.validate()`` raises UserError for any combination that cannot be built or printed, so a
command fails before it writes anything.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from functools import cached_property

import numpy as np

from .dictionaries import MarkerDictionary, resolve_dictionary
from .errors import UserError
from .geometry import (MARKER_FACES, RamGeometry, T_ram_face, inset_polyhedron, marker_corners_local,
                       cut_rhombicuboctahedron)
from .transforms import transform_points
from .markermap import MarkerMap

PAPER_MM = {"A4": (210.0, 297.0), "LETTER": (215.9, 279.4)}
PLA_DENSITY_G_CM3 = 1.24
MIN_QUIET_MODULES = 0.75

# ISO 9409-1-50-4-M6, the UR5 / UR5e tool flange.
FLANGE_PCD_MM = 50.0
FLANGE_BOLT_CLEARANCE_MM = 6.6    # M6 medium clearance (ISO 273)
FLANGE_BOLT_HEAD_MM = 11.0        # counterbore for an M6 socket head inside the body
FLANGE_RECESS_MM = 31.5
FLANGE_RECESS_DEPTH_MM = 1.5
FLANGE_DOWEL_MM = 6.0
FLANGE_DOWEL_DEPTH_MM = 6.0


@dataclass(frozen=True)
class DesignConfig:
    """Every parameter of ``ram design`` (millimetres)."""

    edge_mm: float = 110.0
    marker_mm: float = 88.0
    dictionary: str = "ARUCO_MIP_36h12"
    first_id: int = 0
    paper: str = "A4"
    wall_mm: float = 4.0
    base_mm: float = 8.0            # base plate with the flange interface and the seam pins
    pocket_depth_mm: float = 0.5    # sticker pocket on each square face
    pocket_rim_mm: float = 1.5      # material left between a pocket and the face edges
    sticker_mm: float = 0.1         # printed tile thickness (paper + adhesive): the marker plane sits
                                    # pocket_depth_mm - sticker_mm below the face
    bed_mm: tuple[float, float, float] = (250.0, 210.0, 210.0)
    pin_mm: float = 3.0             # alignment dowel pins across seams (3 mm steel dowel or filament)
    print_markers: bool = False     # markers printed into the faces in a second filament, not stickers
    nozzle_mm: float = 0.4          # with print_markers: a module must be at least three nozzle widths
    inlay_mm: float = 0.6           # with print_markers: depth of the dark cells, flush with the face

    @cached_property
    def dict_info(self) -> MarkerDictionary:
        return resolve_dictionary(self.dictionary)

    @property
    def tile_mm(self) -> float:
        """Printed tile (marker plus its white quiet zone) = sticker pocket size."""
        return self.edge_mm - 2.0 * self.pocket_rim_mm

    @property
    def module_mm(self) -> float:
        return self.marker_mm / self.dict_info.modules

    @property
    def quiet_mm(self) -> float:
        return (self.tile_mm - self.marker_mm) / 2.0

    @property
    def paper_mm(self) -> tuple[float, float]:
        return PAPER_MM[self.paper.upper()]

    def validate(self) -> "DesignConfig":
        """Raise UserError naming the first problem; return self when buildable."""
        for name in ("edge_mm", "marker_mm", "wall_mm", "base_mm", "pocket_depth_mm", "pocket_rim_mm", "pin_mm"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise UserError(f"--{name.replace('_', '-')} must be a positive number of millimetres, got {v}")
        if self.print_markers:
            if not (math.isfinite(self.nozzle_mm) and self.nozzle_mm > 0):
                raise UserError(f"--nozzle-mm must be a positive size in mm, got {self.nozzle_mm}")
            if self.module_mm < 3.0 * self.nozzle_mm:
                raise UserError(f"a {self.module_mm:.2f} mm marker module is narrower than three {self.nozzle_mm:g} mm "
                                f"nozzle widths: use --marker-mm {3 * self.nozzle_mm * self.dict_info.modules:.1f} "
                                "or more, or a finer --nozzle-mm")
            if not (0 < self.inlay_mm < self.wall_mm):
                raise UserError(f"the {self.inlay_mm:g} mm marker inlay must be thinner than the {self.wall_mm:g} mm wall")
        if not (math.isfinite(self.sticker_mm) and 0 <= self.sticker_mm <= 3.0):
            raise UserError(f"--sticker-mm must be between 0 and 3 mm, got {self.sticker_mm}")
        if len(self.bed_mm) != 3 or not all(math.isfinite(v) and v > 0 for v in self.bed_mm):
            raise UserError(f"--bed-mm must be three positive sizes WxDxH in mm, got {self.bed_mm}")
        if self.paper.upper() not in PAPER_MM:
            raise UserError(f"--paper must be A4 or letter, got {self.paper!r}")
        d = self.dict_info
        if self.first_id < 0 or self.first_id + len(MARKER_FACES) > d.n_markers:
            raise UserError(f"ids {self.first_id}..{self.first_id + len(MARKER_FACES) - 1} do not fit "
                            f"{d.cv_name} (ids 0..{d.n_markers - 1}): choose --first-id between 0 and "
                            f"{d.n_markers - len(MARKER_FACES)}")
        if self.tile_mm <= 0 or self.quiet_mm < MIN_QUIET_MODULES * self.module_mm:
            most = self.tile_mm / (1.0 + 2.0 * MIN_QUIET_MODULES / d.modules)
            raise UserError(f"--marker-mm {self.marker_mm:g} leaves a white quiet zone of {self.quiet_mm:.2f} mm on "
                            f"the {self.tile_mm:g} mm tile, under {MIN_QUIET_MODULES} of a {self.module_mm:.2f} mm "
                            f"module: use --marker-mm {math.floor(most * 10) / 10:g} or less, or a larger --edge-mm")
        printable = min(self.paper_mm) - 2 * 12.0
        if self.tile_mm > printable:
            raise UserError(f"the {self.tile_mm:g} mm tile does not fit on {self.paper} paper with margins "
                            f"({printable:g} mm): use a smaller --edge-mm or larger paper")
        if self.pocket_depth_mm >= self.wall_mm * 0.5:
            raise UserError(f"--pocket-depth-mm {self.pocket_depth_mm:g} must be under half the wall "
                            f"({self.wall_mm:g} mm)")
        geom = self.geometry
        offsets = np.array([self.base_mm if f.kind == "base" else self.wall_mm for f in geom.faces])
        inner = inset_polyhedron(geom.halfspaces(), offsets)
        if not inner or self.wall_mm > 0.2 * self.edge_mm or self.base_mm > 0.5 * geom.height_mm:
            raise UserError(f"--wall-mm {self.wall_mm:g} / base {self.base_mm:g} mm is too thick for a "
                            f"{self.edge_mm:g} mm body: use at most {0.2 * self.edge_mm:.1f} mm")
        if self.base_mm < self.pin_mm + 2.0 * 1.2:
            raise UserError(f"the {self.base_mm:g} mm base plate is too thin for {self.pin_mm:g} mm seam pins")
        # The flange bolts and their heads must sit inside the base's inner octagon.
        need = FLANGE_PCD_MM / 2.0 + FLANGE_BOLT_HEAD_MM / 2.0 + 1.0
        inner_apothem = (geom.width_mm / 2.0 - self.wall_mm) * math.cos(math.pi / 8)
        if need > inner_apothem:
            least = (need / math.cos(math.pi / 8) + self.wall_mm) * 2.0 / (1.0 + math.sqrt(2.0))
            raise UserError(f"--edge-mm {self.edge_mm:g} is too small for the ISO 9409-1-50 flange: "
                            f"use at least {math.ceil(least * 10) / 10:g} mm")
        return self

    @cached_property
    def geometry(self) -> RamGeometry:
        return cut_rhombicuboctahedron(self.edge_mm)

    def marker_ids(self) -> dict[str, int]:
        """Face name -> marker id."""
        return {face: self.first_id + i for i, face in enumerate(MARKER_FACES)}

    @property
    def marker_offset_mm(self) -> float:
        """Height of the printed marker's surface above its face plane (negative: inside the pocket).
        Printed-in markers are flush with the face."""
        return 0.0 if self.print_markers else self.sticker_mm - self.pocket_depth_mm

    def T_ram_marker(self, face_name: str) -> np.ndarray:
        """(4,4) pose of a marker's frame in the RAM frame, millimetres: its face frame, moved to the sticker."""
        T = T_ram_face(self.geometry.by_name[face_name]).copy()
        T[:3, 3] += T[:3, 2] * self.marker_offset_mm
        return T

    def design_map(self) -> MarkerMap:
        """The as-designed marker map, meters, RAM frame."""
        corners = {}
        local = marker_corners_local(self.marker_mm)
        for face_name, mid in self.marker_ids().items():
            corners[mid] = transform_points(self.T_ram_marker(face_name), local) / 1000.0
        return MarkerMap(dictionary=self.dict_info.file_name, corners_m=corners)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["bed_mm"] = list(self.bed_mm)
        return d
