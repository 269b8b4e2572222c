"""What ``ram view`` shows, read from the toolkit's files into plain arrays: the markers (as designed and as
measured), their deviations and uncertainty, the mapping video's camera poses, and the stations of a poses
file. No drawing here (``server.py`` draws), so the test of what is shown needs no browser.

Everything is in meters in the map's frame (the RAM frame for a map made with ``--design``); stations are
``T_cam_map`` poses, as ``ram estimate`` writes them.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ramdesign.errors import UserError
from ramdesign.markermap import MarkerMap, deviations, marker_normal


@dataclass
class MarkerView:
    """One marker: corners (4,3) m as measured (or designed, for a design), and what the map says of it."""

    id: int
    corners_m: np.ndarray
    design_m: np.ndarray | None = None        # (4,3) the design's corners, when a design is known
    observations: int | None = None
    rms_px: float | None = None               # weighted RMS residual (map.json's weighted_rms_px)
    sigma_mm: float | None = None             # RMS 1-sigma of its corners, per axis
    cov_mm2: np.ndarray | None = None         # (4,3,3) corner covariances
    deviation: dict | None = None             # markermap.deviations' entry for it, when a design is known

    @property
    def centre_m(self) -> np.ndarray:
        return self.corners_m.mean(axis=0)

    @property
    def normal(self) -> np.ndarray:
        """Unit outward normal."""
        return marker_normal(self.corners_m)

    @property
    def offset_m(self) -> np.ndarray | None:
        """(3,) the centre's offset from the design, m (None without a design)."""
        return None if self.deviation is None else np.asarray(self.deviation["offset_xyz_mm"]) / 1000.0

    @property
    def deviation_mm(self) -> float | None:
        """Centre offset from the design, mm (the figure ``ram map --design`` reports)."""
        return None if self.deviation is None else self.deviation["offset_mm"]

    def centre_cov_mm2(self) -> np.ndarray | None:
        """(3,3) covariance of the centre, taking the corners as fully correlated (an upper bound; the
        map's file keeps no cross-corner terms)."""
        if self.cov_mm2 is None:
            return None
        return np.mean(self.cov_mm2, axis=0)


@dataclass
class Station:
    """A static station of a poses file: its frames, mean pose T_cam_map and ISO 9283 RP."""

    frames: np.ndarray
    T_cam_map: np.ndarray
    rp_mm: float
    rp_rot_deg: float


@dataclass
class ViewScene:
    title: str
    markers: list[MarkerView]
    kind: str                                  # "design" or "map"
    frame: str                                 # what the scene's frame is
    mesh_glb: Path | None = None               # the design's textured body, meters, RAM frame
    camera_poses: list[np.ndarray] = field(default_factory=list)   # T_map_cam of the mapping video
    image_size: tuple[int, int] | None = None
    K: np.ndarray | None = None
    stations: list[Station] = field(default_factory=list)
    summary: dict = field(default_factory=dict)

    @property
    def has_deviations(self) -> bool:
        return any(m.design_m is not None for m in self.markers)

    def deviations_mm(self) -> np.ndarray:
        return np.array([m.deviation_mm for m in self.markers if m.deviation_mm is not None])

    def describe(self) -> str:
        """One line the page shows first (and the tests read)."""
        n = len(self.markers)
        if self.kind == "design":
            return f"{n} markers, as designed"
        text = f"{n} markers mapped"
        if self.has_deviations:
            d = self.deviations_mm()
            text += f", deviation from the design {np.median(d):.3f} mm median, {d.max():.3f} mm max"
        return text


def is_design(path: Path) -> bool:
    """A design map is the design.yml that ``ram design`` writes beside its design.json."""
    return path.name == "design.yml" or (path.with_name("design.json").is_file()
                                         and not path.with_suffix(".json").is_file())


def load_scene(path: Path, *, design: Path | None = None, poses: Path | None = None) -> ViewScene:
    """The scene for a map or design file, with ``--design`` and ``--poses`` when given; UserError for
    files that are not what they should be."""
    path = Path(path)
    mm = MarkerMap.load(path)
    if is_design(path):
        scene = ViewScene(f"design {path}", [MarkerView(i, mm.corners_m[i]) for i in mm.ids], "design",
                          "RAM frame", mesh_glb=_glb_beside(path))
    else:
        scene = _map_scene(path, mm, design)
    if poses is not None:
        scene.stations = load_stations(poses)
    return scene


def _glb_beside(design_yml: Path) -> Path | None:
    glb = design_yml.with_name("ram.glb")
    return glb if glb.is_file() else None


def _map_scene(path: Path, mm: MarkerMap, design: Path | None) -> ViewScene:
    sidecar = path.with_suffix(".json")
    info = {}
    if sidecar.is_file():
        try:
            info = json.loads(sidecar.read_text())
        except json.JSONDecodeError:
            raise UserError(f"{sidecar}: not JSON: give the map.json ram map wrote beside {path.name}, or "
                            "remove it") from None
    if design is None and info.get("design"):
        recorded = path.parent / info["design"]     # the design the map was aligned to, relative to the map
        if recorded.is_file():
            design = recorded
    design_map = MarkerMap.load(design) if design is not None else None
    frame = info.get("frame", "the map's frame")
    if design_map is not None and not str(frame).startswith("RAM"):
        raise UserError(f"{path} is not in the RAM frame (it was mapped without --design), so it cannot be "
                        f"compared with {design}: map again with --design {design}")
    per = info.get("markers", {})
    devs = deviations(mm.corners_m, design_map.corners_m) if design_map is not None else {}
    markers = []
    for i in mm.ids:
        m = per.get(str(i), {})
        cov = m.get("corner_covariance_mm2")
        markers.append(MarkerView(i, mm.corners_m[i],
                                  design_m=None if design_map is None else design_map.corners_m.get(i),
                                  observations=m.get("observations"),
                                  rms_px=m.get("weighted_rms_px", m.get("reprojection_rms_px")),
                                  sigma_mm=m.get("corner_sigma_mm"),
                                  cov_mm2=None if cov is None else np.asarray(cov, float), deviation=devs.get(i)))
    cams = [np.asarray(T, float) for T in info.get("camera_poses", {}).get("T_map_cam", [])]
    scene = ViewScene(f"map {path}", markers, "map", frame, mesh_glb=_glb_beside(design) if design else None,
                      camera_poses=cams, summary=info)
    cp = info.get("camera_poses", {})
    if "image_size" in cp:
        scene.image_size = tuple(cp["image_size"])
        scene.K = np.asarray(cp["camera_matrix"], float)
    return scene


def load_stations(poses: Path) -> list[Station]:
    """The static stations of a poses.csv (as ``ram check`` finds them) with their RP."""
    from estimator.accuracy import find_stations, mean_rotation, station_stats
    from estimator.poses_csv import read_poses

    p = read_poses(poses)
    out = []
    for run in find_stations(p.t, p.valid):
        st = station_stats(p.t[run], p.R[run])
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = mean_rotation(p.R[run]), p.t[run].mean(axis=0)
        rep = st["repeatability"]
        out.append(Station(p.frames[run], T, rep["RP_mm"], float(np.max(rep["RP_rot_deg"]))))
    if not out:
        raise UserError(f"{poses}: no static station (5 or more frames holding still) to show")
    return out
