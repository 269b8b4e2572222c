"""The marker map: ids and 3D corners of every marker, and its ArUco MarkerMap YAML file.

File format (what the ArUco library and MarkerMapper write, and ``cv2.FileStorage`` reads)::

    %YAML:1.0
    ---
    aruco_bc_dict: ARUCO_MIP_36h12
    aruco_bc_nmarkers: 13
    aruco_bc_mInfoType: 1
    aruco_bc_markers:
       - { id: 0, corners: [ [ x, y, z ], [ x, y, z ], [ x, y, z ], [ x, y, z ] ] }

Corners in meters (``aruco_bc_mInfoType: 1``), in ArUco's order TL, TR, BR, BL (see docs/conventions.md).
PyYAML cannot parse this flavour (``%YAML:1.0``), so reading goes through OpenCV's FileStorage.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .atomic import write_text
from .errors import UserError
from .filestorage import open_filestorage
from .transforms import r_from_R, rigid_fit
from .userfiles import read_text

INFO_TYPE_METERS = 1


def check_corners(corners, *, what: str = "corners") -> np.ndarray:
    """Return ``corners`` as a (4,3) float64 array or raise ValueError naming the shape received."""
    a = np.asarray(corners, dtype=float)
    if a.shape != (4, 3):
        raise ValueError(f"{what}: expected 4 corners of 3 coordinates, shape (4, 3); got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{what}: corners must be finite numbers")
    return a


@dataclass(frozen=True)
class MarkerMap:
    """Markers of a rigid target: ``corners_m[id]`` is (4,3) float in meters, order TL, TR, BR, BL.

    dictionary: the name written as ``aruco_bc_dict`` (resolve with ``ramdesign.dictionaries``).
    """

    dictionary: str
    corners_m: dict[int, np.ndarray] = field(repr=False)

    def __post_init__(self):
        for mid, c in self.corners_m.items():
            check_corners(c, what=f"marker {mid}")

    def validate(self, source: str = "map") -> "MarkerMap":
        """Raise UserError unless the map has markers, a dictionary this tool knows and ids inside it."""
        from .dictionaries import resolve_dictionary

        try:
            d = resolve_dictionary(self.dictionary)
        except UserError:
            raise UserError(f"{source}: aruco_bc_dict {self.dictionary!r} is not a dictionary this tool knows: "
                            "write an OpenCV name such as DICT_6X6_250 or an ArUco one such as ARUCO_MIP_36h12"
                            ) from None
        if not self.corners_m:
            raise UserError(f"{source}: the map has no markers")
        bad = [i for i in self.ids if not 0 <= i < d.n_markers]
        if bad:
            raise UserError(f"{source}: marker ids {bad} do not exist in {d.cv_name} (ids 0..{d.n_markers - 1})")
        return self

    @property
    def ids(self) -> list[int]:
        return sorted(self.corners_m)

    def marker_side_m(self, marker_id: int) -> float:
        """Mean edge length of one marker."""
        c = self.corners_m[marker_id]
        return float(np.mean(np.linalg.norm(c - np.roll(c, -1, axis=0), axis=1)))

    def all_corners_m(self) -> np.ndarray:
        """(4n,3) corners of all markers in id order."""
        return np.vstack([self.corners_m[i] for i in self.ids])

    # --- files -------------------------------------------------------------------------------------
    def to_yaml(self) -> str:
        """The MarkerMap YAML; corners numbered as the library that knows ``dictionary`` by that name numbers
        them (an ArUco AprilTag name: ArUco's numbering, ``_opencv_order`` undoes it on reading)."""
        from .dictionaries import aruco_turns

        turns = aruco_turns(self.dictionary)
        lines = ["%YAML:1.0", "---", f"aruco_bc_dict: {self.dictionary}",
                 f"aruco_bc_nmarkers: {len(self.corners_m)}", f"aruco_bc_mInfoType: {INFO_TYPE_METERS}",
                 "aruco_bc_markers:"]
        for mid in self.ids:
            pts = ", ".join("[ " + ", ".join(f"{v:.9g}" for v in p) + " ]"
                            for p in np.roll(self.corners_m[mid], -turns, axis=0))
            lines.append(f"   - {{ id: {mid}, corners: [ {pts} ] }}")
        return "\n".join(lines) + "\n"

    def save(self, path: Path) -> None:
        """Write the ArUco MarkerMap YAML atomically."""
        write_text(Path(path), self.to_yaml())

    @classmethod
    def load(cls, path: Path) -> "MarkerMap":
        """Read and validate an ArUco MarkerMap YAML (ours, ArUco's or MarkerMapper's); UserError on bad content."""
        text = read_text(path, "map file", "give the path of a marker map .yml (ram map or ram design writes one)")
        return cls.from_yaml(text, source=str(path)).validate(str(path))

    @classmethod
    def from_yaml(cls, text: str, *, source: str = "<map>") -> "MarkerMap":
        import cv2

        fs = open_filestorage(text, source, "a marker map .yml (ram map or ram design writes one)")
        try:
            dict_node = fs.getNode("aruco_bc_dict")
            dictionary = dict_node.string() if not dict_node.empty() else ""
            info = fs.getNode("aruco_bc_mInfoType")
            if info.empty():
                raise UserError(f"{source}: no aruco_bc_mInfoType: not an ArUco marker map")
            if int(info.real()) != INFO_TYPE_METERS:
                raise UserError(f"{source}: aruco_bc_mInfoType is {int(info.real())}, not 1 (meters): "
                                "map the target again with 3D (meter) units")
            node = fs.getNode("aruco_bc_markers")
            if node.empty() or not node.isSeq() or node.size() == 0:
                raise UserError(f"{source}: aruco_bc_markers is missing or empty: the map has no markers")
            corners: dict[int, np.ndarray] = {}
            for i in range(node.size()):
                m = node.at(i)
                idn, cn = m.getNode("id"), m.getNode("corners")
                if idn.empty() or cn.empty():
                    raise UserError(f"{source}: marker entry {i} lacks id or corners")
                mid = int(idn.real())
                pts = []
                for k in range(cn.size()):
                    p = cn.at(k)
                    pts.append([p.at(j).real() for j in range(p.size())])
                try:
                    corners[mid] = check_corners(pts, what=f"{source}: marker {mid}")
                except ValueError as e:
                    raise UserError(str(e)) from None
            dictionary, corners = _opencv_order(dictionary, corners, source)
            return cls(dictionary=dictionary, corners_m=corners)
        except cv2.error as e:
            raise UserError(f"{source}: unreadable marker map ({str(e).strip().splitlines()[-1]})") from None
        finally:
            fs.release()


def _opencv_order(dictionary: str, corners: dict[int, np.ndarray], source: str):
    """(dictionary, corners) of a map file in OpenCV's terms: an ArUco library name whose markers are OpenCV's
    turned (its AprilTag families) has its corners renumbered as OpenCV numbers them, and a custom dictionary
    file (``ram export --format aruco`` writes one beside maps ArUco has no name for) becomes the OpenCV
    dictionary it holds."""
    from .dictionaries import aruco_turns, resolve_dictionary

    turns = aruco_turns(dictionary)
    if turns:
        return resolve_dictionary(dictionary).cv_name, {i: np.roll(c, turns, axis=0) for i, c in corners.items()}
    try:
        resolve_dictionary(dictionary)
        return dictionary, corners
    except UserError:
        pass
    for path in (Path(source).parent / dictionary, Path(dictionary)):
        if dictionary and path.is_file():
            from .aruco_dictionary_file import load

            return load(path).cv_name, corners
    return dictionary, corners


def marker_normal(corners: np.ndarray) -> np.ndarray:
    """Unit outward normal of a marker from its (4,3) corners (TL, TR, BR, BL: clockwise seen from outside)."""
    c = np.asarray(corners, float)
    n = np.cross(c[1] - c[0], c[0] - c[3])
    return n / np.linalg.norm(n)


def deviations(mapped: dict[int, np.ndarray], design: dict[int, np.ndarray]) -> dict[int, dict]:
    """Per marker in both corner sets (id -> (4,3) m): the centre offset of the measured marker from its design
    pose (mm, and its x y z) and its rotation (deg); what map.json records as each marker's as-built deviation."""
    out = {}
    for mid, a in mapped.items():
        if mid not in design:
            continue
        b = design[mid]
        d_mm = (a.mean(axis=0) - b.mean(axis=0)) * 1000.0
        T = rigid_fit(b, a)
        out[mid] = {"offset_mm": float(np.linalg.norm(d_mm)), "offset_xyz_mm": d_mm.tolist(),
                    "rotation_deg": float(np.degrees(np.linalg.norm(r_from_R(T[:3, :3]))))}
    return out
