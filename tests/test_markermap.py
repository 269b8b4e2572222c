"""The ArUco MarkerMap file: round trip through OpenCV's FileStorage, header variants, bad content."""

import numpy as np
import pytest

from ramdesign.errors import UserError
from ramdesign.markermap import MarkerMap, check_corners


def test_round_trip_via_opencv_filestorage(tmp_path, any_config):
    import cv2

    m = any_config.design_map()
    path = tmp_path / "design.yml"
    m.save(path)
    text = path.read_text()
    assert text.startswith("%YAML:1.0\n")
    # read it with plain OpenCV, as the ArUco C++ library does
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    assert fs.getNode("aruco_bc_nmarkers").real() == 13
    assert fs.getNode("aruco_bc_mInfoType").real() == 1
    assert fs.getNode("aruco_bc_dict").string() == any_config.dict_info.file_name
    node = fs.getNode("aruco_bc_markers")
    assert node.size() == 13
    first = node.at(0)
    c = np.array([[first.getNode("corners").at(k).at(j).real() for j in range(3)] for k in range(4)])
    np.testing.assert_allclose(c, m.corners_m[int(first.getNode("id").real())], atol=1e-9)
    back = MarkerMap.load(path)
    assert back.ids == m.ids and back.dictionary == m.dictionary
    for i in m.ids:
        np.testing.assert_allclose(back.corners_m[i], m.corners_m[i], atol=1e-9)


@pytest.mark.parametrize("header", ["%YAML:1.0", "%YAML 1.0", "%YAML 1.2", ""])
def test_header_variants(header):
    m = MarkerMap("ARUCO_MIP_36h12", {3: np.eye(4, 3)})
    text = m.to_yaml().replace("%YAML:1.0\n", header + "\n" if header else "")
    assert MarkerMap.from_yaml(text).ids == [3]


@pytest.mark.parametrize("mutate,match", [
    (lambda t: t.replace("aruco_bc_mInfoType: 1", "aruco_bc_mInfoType: 0"), "meters"),
    (lambda t: t.split("aruco_bc_markers:")[0] + "aruco_bc_markers: []\n", "no markers"),
    (lambda t: t.replace(", [ 0, 0, 0 ] ]", " ]"), "shape"),
    (lambda t: "just some words\n", "mInfoType|does not parse"),
])
def test_bad_maps(mutate, match):
    m = MarkerMap("ARUCO_MIP_36h12", {3: np.eye(4, 3)})
    with pytest.raises(UserError, match=match):
        MarkerMap.from_yaml(mutate(m.to_yaml()))


def test_check_corners_names_shape():
    with pytest.raises(ValueError, match=r"shape \(3, 3\)"):
        check_corners(np.zeros((3, 3)))


def test_missing_file(tmp_path):
    with pytest.raises(UserError, match="not found"):
        MarkerMap.load(tmp_path / "nope.yml")
