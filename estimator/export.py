"""``ram export``: a marker map in the formats other estimators read.

- ``aruco``: an ArUco MarkerMap YAML the ArUco library and MarkerMapper load as it is. Its ``aruco_bc_dict`` is
  ArUco's own name where ArUco has the dictionary (ARUCO_MIP_36h12, ARUCO, and the AprilTag families, whose
  markers ArUco stores turned half way round: their corners are renumbered to match); for any other dictionary
  (OpenCV's DICT_6X6_250, say) ArUco's custom dictionary file is written beside the map
  (``<name>_dictionary.txt``, ``ramdesign.aruco_dictionary_file``) and named by its absolute path, because
  ArUco opens it relative to its own working directory.
- ``opencv``: a FileStorage file that rebuilds a ``cv2.aruco.Board`` in two lines::

      fs = cv2.FileStorage("map_opencv.yml", cv2.FILE_STORAGE_READ)
      board = cv2.aruco.Board(fs.getNode("obj_points").mat().reshape(-1, 4, 3), cv2.aruco.getPredefinedDictionary(int(fs.getNode("dictionary_id").real())), fs.getNode("ids").mat().ravel())

- ``json``: {"dictionary", "units": "m", "markers": {id: [[x, y, z] x 4]}}.
- ``csv``: one row per corner: id, corner (0 = top-left ... 3 = bottom-left), x_m, y_m, z_m.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from ramdesign.atomic import check_output_file, staged_files
from ramdesign.dictionaries import resolve_dictionary
from ramdesign.markermap import MarkerMap

FORMATS = ("aruco", "opencv", "json", "csv")


def dictionary_file_for(out: Path) -> Path:
    """Where the ArUco export of a map ArUco has no dictionary name for puts the dictionary file."""
    out = Path(out)
    return out.with_name(f"{out.stem}_dictionary.txt")


def export_files(mm: MarkerMap, fmt: str, out: Path) -> dict[Path, str]:
    """{path: text} of every file the export of ``mm`` as ``fmt`` to ``out`` writes."""
    out = Path(out)
    if fmt == "aruco":
        from ramdesign import aruco_dictionary_file

        d = resolve_dictionary(mm.dictionary)
        if d.aruco_name and max(mm.ids) < d.aruco_ids:      # (to_yaml numbers the corners as ArUco does)
            return {out: MarkerMap(d.aruco_name, mm.corners_m).to_yaml()}
        dict_path = dictionary_file_for(out).resolve()
        return {out: MarkerMap(str(dict_path), mm.corners_m).to_yaml(),
                dict_path: aruco_dictionary_file.to_text(d)}
    return {out: export_text(mm, fmt)}


def export_text(mm: MarkerMap, fmt: str) -> str:
    """The text of the one-file formats (opencv, json, csv)."""
    if fmt == "json":
        return json.dumps({"dictionary": mm.dictionary, "units": "m",
                           "markers": {str(i): mm.corners_m[i].tolist() for i in mm.ids}}, indent=2) + "\n"
    if fmt == "csv":
        lines = ["id,corner,x_m,y_m,z_m"]
        for i in mm.ids:
            for k, p in enumerate(mm.corners_m[i]):
                lines.append(f"{i},{k},{p[0]:.9g},{p[1]:.9g},{p[2]:.9g}")
        return "\n".join(lines) + "\n"
    if fmt == "opencv":
        import cv2

        d = resolve_dictionary(mm.dictionary)
        fs = cv2.FileStorage("map.yml", cv2.FILE_STORAGE_WRITE | cv2.FILE_STORAGE_MEMORY)
        fs.write("dictionary", d.cv_name)
        fs.write("dictionary_id", int(getattr(cv2.aruco, d.cv_name)))
        fs.write("ids", np.array(mm.ids, np.int32).reshape(1, -1))
        fs.write("obj_points", mm.all_corners_m().astype(np.float32))
        return fs.releaseAndGetString()
    if fmt == "aruco":
        return mm.to_yaml()
    raise ValueError(f"unknown format {fmt}")


def run_export(map_path: Path, fmt: str, out: Path, *, force: bool = False, quiet: bool = False) -> None:
    mm = MarkerMap.load(Path(map_path))
    files = export_files(mm, fmt, Path(out))
    for path in files:
        check_output_file(path, force=force, flag="--out " if path == Path(out) else "")
    paths = list(files)
    with staged_files(paths) as tmps:
        for tmp, path in zip(tmps, paths):
            tmp.write_text(files[path])
    if not quiet:
        d = resolve_dictionary(mm.dictionary)
        what = {"aruco": "ArUco MarkerMap", "opencv": "OpenCV Board FileStorage", "json": "JSON", "csv": "CSV"}[fmt]
        extra = f" and ArUco's dictionary file {paths[1]}" if len(paths) > 1 else ""
        print(f"ram export: wrote {out} ({what}, {len(mm.ids)} markers, {d.cv_name}){extra}", file=sys.stderr)

