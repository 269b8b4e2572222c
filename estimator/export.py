"""``ram export``: a marker map in the formats other estimators read.

- ``aruco``: ArUco MarkerMap YAML, normalised (the ArUco library and MarkerMapper read it).
- ``opencv``: a FileStorage file that rebuilds a ``cv2.aruco.Board`` in two lines::

      fs = cv2.FileStorage("map_opencv.yml", cv2.FILE_STORAGE_READ)
      board = cv2.aruco.Board(fs.getNode("obj_points").mat().reshape(-1, 4, 3), cv2.aruco.getPredefinedDictionary(int(fs.getNode("dictionary_id").real())), fs.getNode("ids").mat().ravel())

- ``json``: {"dictionary", "units": "m", "markers": {id: [[x, y, z] x 4]}}.
- ``csv``: one row per corner: id, corner (0 = top-left ... 3 = bottom-left), x_m, y_m, z_m.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ramdesign.atomic import check_output_file, staged_file
from ramdesign.dictionaries import resolve_dictionary
from ramdesign.markermap import MarkerMap

FORMATS = ("aruco", "opencv", "json", "csv")


def export_text(mm: MarkerMap, fmt: str) -> str:
    if fmt == "aruco":
        return mm.to_yaml()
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
    raise ValueError(f"unknown format {fmt}")


def run_export(map_path: Path, fmt: str, out: Path, *, force: bool = False) -> None:
    mm = MarkerMap.load(Path(map_path))
    check_output_file(Path(out), force=force)
    with staged_file(Path(out)) as tmp:
        tmp.write_text(export_text(mm, fmt))
