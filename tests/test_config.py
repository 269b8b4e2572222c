"""Design parameter validation, dictionary names, and the as-designed map."""

import numpy as np
import pytest

from ramdesign.config import DesignConfig
from ramdesign.dictionaries import known_dictionaries, resolve_dictionary
from ramdesign.errors import UserError
from ramdesign.geometry import MARKER_FACES


@pytest.mark.parametrize("name", known_dictionaries())
def test_dictionary_table_matches_opencv(name):
    import cv2

    d = resolve_dictionary(name)
    cv = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, d.cv_name))
    assert cv.markerSize == d.marker_bits
    assert cv.bytesList.shape[0] == d.n_markers


@pytest.mark.parametrize("spelling,expected", [
    ("ARUCO_MIP_36h12", "DICT_ARUCO_MIP_36h12"), ("dict_aruco_mip_36h12", "DICT_ARUCO_MIP_36h12"),
    ("6x6_250", "DICT_6X6_250"), ("DICT_6X6_250", "DICT_6X6_250"), ("TAG36h11", "DICT_APRILTAG_36h11"),
    ("aruco", "DICT_ARUCO_ORIGINAL"), ("DICT_APRILTAG_16H5", "DICT_APRILTAG_16h5"),
])
def test_dictionary_spellings(spelling, expected):
    assert resolve_dictionary(spelling).cv_name == expected


def test_file_names_use_aruco_library_names_where_the_markers_are_the_same():
    assert resolve_dictionary("DICT_ARUCO_MIP_36h12").file_name == "ARUCO_MIP_36h12"
    # ArUco stores the AprilTag families turned half way round: our files keep OpenCV's name and numbering,
    # the ArUco export writes TAG36h11 with the corners renumbered
    d = resolve_dictionary("DICT_APRILTAG_36h11")
    assert d.file_name == "DICT_APRILTAG_36h11" and d.aruco_name == "TAG36h11" and d.aruco_turns == 2
    assert resolve_dictionary("DICT_6X6_250").file_name == "DICT_6X6_250"


@pytest.mark.parametrize("kwargs,match", [
    (dict(marker_mm=100.0), "quiet zone"),
    (dict(marker_mm=0.0), "positive"),
    (dict(edge_mm=-110.0), "positive"),
    (dict(dictionary="DICT_9X9_1"), "unknown dictionary"),
    (dict(first_id=240), "do not fit"),
    (dict(dictionary="DICT_4X4_50", first_id=40), "do not fit"),
    (dict(first_id=-1), "do not fit"),
    (dict(wall_mm=40.0), "too thick"),
    (dict(paper="A3"), "A4 or letter"),
    (dict(edge_mm=25.0, marker_mm=16.0), "flange"),
    (dict(edge_mm=250.0, marker_mm=200.0), "does not fit on A4"),
])
def test_rejects(kwargs, match):
    with pytest.raises(UserError, match=match):
        DesignConfig(**kwargs).validate()


def test_quiet_zone_limit_is_three_quarters_of_a_module():
    # 107 mm tile, 8 modules: the largest marker m with (107 - m)/2 >= 0.75 m/8 is 107/1.1875 = 90.105
    DesignConfig(marker_mm=90.1).validate()
    with pytest.raises(UserError):
        DesignConfig(marker_mm=90.2).validate()


def test_design_map_markers_sit_centred_on_their_faces(any_config):
    cfg = any_config
    m = cfg.design_map()
    ids = cfg.marker_ids()
    assert m.ids == list(range(cfg.first_id, cfg.first_id + 13))
    for face_name in MARKER_FACES:
        face = cfg.geometry.by_name[face_name]
        c = m.corners_m[ids[face_name]] * 1000.0
        offset = cfg.sticker_mm - cfg.pocket_depth_mm      # the sticker's surface, down in its pocket
        np.testing.assert_allclose(c.mean(axis=0), face.centre_mm + offset * face.normal, atol=1e-6)
        # normal from the corners (TL, TR, BR, BL clockwise from the front) is the outward face normal
        n = np.cross(c[1] - c[0], c[0] - c[3])
        np.testing.assert_allclose(n / np.linalg.norm(n), face.normal, atol=1e-9)
        sides = np.linalg.norm(c - np.roll(c, -1, axis=0), axis=1)
        np.testing.assert_allclose(sides, cfg.marker_mm, rtol=1e-9)
        # every corner lies in the plane of the sticker surface, parallel to the face
        np.testing.assert_allclose((c - face.centre_mm) @ face.normal, offset, atol=1e-9)
