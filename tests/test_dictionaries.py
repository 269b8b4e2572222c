"""Dictionaries across libraries, checked by decoding: which OpenCV dictionary each ArUco library name is (and
in which rotation), ArUco's custom dictionary files written and read back, and exports that rebuild."""

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from ramdesign import aruco_dictionary_file
from ramdesign.dictionaries import known_dictionaries, resolve_dictionary
from ramdesign.markermap import MarkerMap

DATA = Path(__file__).parent / "data"


def _bits(code: int, nbits: int) -> np.ndarray:
    """ArUco's code as cells, row by row from the top-left (bit nbits-1), 1 white."""
    b = int(round(nbits ** 0.5))
    return np.array([(code >> (nbits - 1 - j)) & 1 for j in range(nbits)], np.uint8).reshape(b, b)


@pytest.mark.parametrize("name", sorted(json.loads((DATA / "aruco_dictionary_codes.json").read_text())
                                        ["dictionaries"]))
def test_aruco_library_codes_are_opencvs_turned_as_the_table_says(name):
    entry = json.loads((DATA / "aruco_dictionary_codes.json").read_text())["dictionaries"][name]
    d = resolve_dictionary(name)
    cells = aruco_dictionary_file.cells(d)
    for marker_id, code in entry["codes"].items():
        aruco = _bits(int(code, 16), entry["nbits"])
        # ArUco's marker, turned by aruco_turns quarter turns, is OpenCV's marker of the same id
        assert np.array_equal(np.rot90(aruco, -d.aruco_turns), cells[int(marker_id)]), (name, marker_id)
        assert int(marker_id) < d.aruco_ids


def _marker_cells_from_image(d, marker_id: int) -> np.ndarray:
    """OpenCV's printed marker, sampled cell by cell (its border dropped): what a reader decodes."""
    px = 10
    img = cv2.aruco.generateImageMarker(d.cv_dictionary(), marker_id, px * d.modules)
    centres = (np.arange(d.modules) * px + px // 2)[1:-1]
    return (img[np.ix_(centres, centres)] > 127).astype(np.uint8)


@pytest.mark.parametrize("cv_name", known_dictionaries())
def test_dictionary_file_decodes_every_sampled_marker_image_to_its_id(cv_name, tmp_path):
    d = resolve_dictionary(cv_name)
    path = tmp_path / "dict.txt"
    path.write_text(aruco_dictionary_file.to_text(d))
    name, nbits, codes = aruco_dictionary_file.parse(path.read_text(), str(path))
    assert name == cv_name and nbits == d.marker_bits ** 2 and len(codes) == d.n_markers
    assert aruco_dictionary_file.load(path) == d
    rng = np.random.default_rng(3)
    for marker_id in {0, d.n_markers - 1, *rng.integers(0, d.n_markers, 10).tolist()}:
        cells = _marker_cells_from_image(d, int(marker_id))
        assert aruco_dictionary_file.decode(cells, codes) == (marker_id, 0)
        assert aruco_dictionary_file.decode(np.rot90(cells), codes)[0] == marker_id


def test_dictionary_file_with_other_codes_is_refused(tmp_path):
    from ramdesign.errors import UserError

    text = aruco_dictionary_file.to_text(resolve_dictionary("DICT_4X4_50")).splitlines()
    text[5] = "".join("1" if c == "0" else "0" for c in text[5])
    path = tmp_path / "dict.txt"
    path.write_text("\n".join(text) + "\n")
    with pytest.raises(UserError, match="not those of DICT_4X4_50"):
        aruco_dictionary_file.load(path)


def _square_map(dictionary: str) -> MarkerMap:
    c = np.array([[0, 0, 0], [0.05, 0, 0], [0.05, -0.05, 0], [0, -0.05, 0]], float)
    return MarkerMap(dictionary, {1: c, 3: c + [0.1, 0, 0], 4: c + [0, 0.1, 0.01]})


@pytest.mark.parametrize("cv_name,aruco_dict", [("DICT_6X6_250", None), ("DICT_APRILTAG_36h11", "TAG36h11"),
                                                ("DICT_ARUCO_MIP_36h12", "ARUCO_MIP_36h12")])
def test_aruco_export_names_what_aruco_knows_and_loads_back(cv_name, aruco_dict, tmp_path):
    from estimator.export import dictionary_file_for, run_export

    src = tmp_path / "map.yml"
    mm = _square_map(resolve_dictionary(cv_name).file_name)
    mm.save(src)
    out = tmp_path / "aruco.yml"
    run_export(src, "aruco", out, quiet=True)
    fs = cv2.FileStorage(str(out), cv2.FILE_STORAGE_READ)
    written = fs.getNode("aruco_bc_dict").string()
    first = np.array([[fs.getNode("aruco_bc_markers").at(0).getNode("corners").at(k).at(j).real()
                       for j in range(3)] for k in range(4)])
    fs.release()
    if aruco_dict is None:      # a dictionary file beside the map, named by its absolute path
        assert Path(written) == dictionary_file_for(out).resolve() and Path(written).is_file()
        assert aruco_dictionary_file.load(Path(written)).cv_name == cv_name
    else:
        assert written == aruco_dict and not dictionary_file_for(out).exists()
        # corners renumbered as ArUco numbers that marker's corners
        turns = resolve_dictionary(cv_name).aruco_turns
        assert np.allclose(first, np.roll(mm.corners_m[1], -turns, axis=0))
    back = MarkerMap.load(out)
    assert resolve_dictionary(back.dictionary).cv_name == cv_name
    for i in mm.ids:
        assert np.allclose(back.corners_m[i], mm.corners_m[i])


@pytest.mark.parametrize("cv_name", known_dictionaries())
def test_opencv_export_rebuilds_the_board_for_every_dictionary(cv_name, tmp_path):
    """The two lines of estimator/export.py's docstring, on every dictionary: same codes, ids and corners."""
    from estimator.export import export_text

    mm = _square_map(resolve_dictionary(cv_name).file_name)
    path = tmp_path / "map_opencv.yml"
    path.write_text(export_text(mm, "opencv"))
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    board = cv2.aruco.Board(fs.getNode("obj_points").mat().reshape(-1, 4, 3),
                            cv2.aruco.getPredefinedDictionary(int(fs.getNode("dictionary_id").real())),
                            fs.getNode("ids").mat().ravel())
    fs.release()
    assert np.array_equal(board.getDictionary().bytesList, resolve_dictionary(cv_name).cv_dictionary().bytesList)
    assert list(board.getIds().ravel()) == mm.ids
    assert np.allclose(np.array(board.getObjPoints()).reshape(-1, 3), mm.all_corners_m(), atol=1e-7)
