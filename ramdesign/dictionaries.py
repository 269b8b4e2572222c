"""Marker dictionaries: one name resolver for OpenCV's predefined dictionaries and the ArUco library's names.

Users name a dictionary as OpenCV does (``DICT_6X6_250``), without the prefix (``6x6_250``), in any case, or
as the ArUco library and its MarkerMap files do (``ARUCO_MIP_36h12``, ``TAG36h11``, ``ARUCO``).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

from .errors import UserError

# ArUco library name -> (OpenCV predefined dictionary, quarter turns): the two hold the same codes, ArUco's
# marker k being OpenCV's marker k turned by that many quarter turns, so that a corner ArUco numbers j is the
# one OpenCV numbers (j + turns) % 4. Checked by decoding ArUco's own codes (tests/test_dictionaries.py): the
# AprilTag families are stored turned half way round in ArUco, and ArUco's ARUCO lacks OpenCV's id 1023
# (symmetric under a half turn).
_ARUCO_LIB = {
    "ARUCO": ("DICT_ARUCO_ORIGINAL", 0),
    "ARUCO_MIP_36H12": ("DICT_ARUCO_MIP_36h12", 0),
    "TAG16H5": ("DICT_APRILTAG_16h5", 2),
    "TAG25H9": ("DICT_APRILTAG_25h9", 2),
    "TAG36H10": ("DICT_APRILTAG_36h10", 2),
    "TAG36H11": ("DICT_APRILTAG_36h11", 2),
}
_ARUCO_LIB_TO_CV = {k: v for k, (v, _) in _ARUCO_LIB.items()}
_CV_TO_ARUCO_LIB = {"DICT_ARUCO_ORIGINAL": "ARUCO", "DICT_ARUCO_MIP_36h12": "ARUCO_MIP_36h12",
                    "DICT_APRILTAG_16h5": "TAG16h5", "DICT_APRILTAG_25h9": "TAG25h9",
                    "DICT_APRILTAG_36h10": "TAG36h10", "DICT_APRILTAG_36h11": "TAG36h11"}
_ARUCO_LIB_IDS = {"DICT_ARUCO_ORIGINAL": 1023}      # ids ArUco's version holds, where fewer than OpenCV's


def aruco_turns(name: str) -> int:
    """Quarter turns between an ArUco library dictionary's markers and OpenCV's (0 for other names)."""
    return _ARUCO_LIB.get(str(name).strip().upper(), ("", 0))[1]


# Codes per dictionary and marker bits, so that validation needs no OpenCV import (kept in step with
# OpenCV by tests/test_config.py::test_dictionary_table_matches_opencv).
_SIZES = {
    "DICT_4X4_50": (4, 50), "DICT_4X4_100": (4, 100), "DICT_4X4_250": (4, 250), "DICT_4X4_1000": (4, 1000),
    "DICT_5X5_50": (5, 50), "DICT_5X5_100": (5, 100), "DICT_5X5_250": (5, 250), "DICT_5X5_1000": (5, 1000),
    "DICT_6X6_50": (6, 50), "DICT_6X6_100": (6, 100), "DICT_6X6_250": (6, 250), "DICT_6X6_1000": (6, 1000),
    "DICT_7X7_50": (7, 50), "DICT_7X7_100": (7, 100), "DICT_7X7_250": (7, 250), "DICT_7X7_1000": (7, 1000),
    "DICT_ARUCO_ORIGINAL": (5, 1024), "DICT_ARUCO_MIP_36h12": (6, 250),
    "DICT_APRILTAG_16h5": (4, 30), "DICT_APRILTAG_25h9": (5, 35),
    "DICT_APRILTAG_36h10": (6, 2320), "DICT_APRILTAG_36h11": (6, 587),
}
_BY_UPPER = {k.upper(): k for k in _SIZES}


@dataclass(frozen=True)
class MarkerDictionary:
    """A resolved dictionary.

    cv_name: OpenCV's attribute name in ``cv2.aruco`` (``DICT_ARUCO_MIP_36h12``).
    file_name: the name written to ``aruco_bc_dict`` in our map files: the ArUco library's name where its
        markers are OpenCV's as they are (ARUCO_MIP_36h12, ARUCO), else OpenCV's name.
    aruco_name: the ArUco library's name of the same codes ("" if it has none); ``aruco_turns`` quarter turns
        relate its markers to OpenCV's (``aruco_turns``); ``aruco_ids`` how many ids it holds.
    marker_bits: data cells per side; a printed marker is ``marker_bits + 2`` modules wide (one-module
        black border each side).
    n_markers: how many ids the dictionary holds (0 .. n_markers - 1).
    """

    cv_name: str
    file_name: str
    marker_bits: int
    n_markers: int
    aruco_name: str = ""
    aruco_turns: int = 0
    aruco_ids: int = 0

    @property
    def modules(self) -> int:
        """Modules across a printed marker, border included."""
        return self.marker_bits + 2

    def cv_dictionary(self):
        """The ``cv2.aruco.Dictionary`` (imports OpenCV)."""
        import cv2

        return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.cv_name))


@lru_cache(maxsize=None)
def resolve_dictionary(name: str) -> MarkerDictionary:
    """Resolve a user-given or file-given dictionary name; raise UserError naming the choices if unknown."""
    key = str(name).strip().upper().replace("-", "_")
    cv = None
    if key in _ARUCO_LIB_TO_CV:
        cv = _ARUCO_LIB_TO_CV[key]
    elif key in _BY_UPPER:
        cv = _BY_UPPER[key]
    elif "DICT_" + key in _BY_UPPER:
        cv = _BY_UPPER["DICT_" + key]
    elif key.startswith("DICT_") and key[5:] in _ARUCO_LIB_TO_CV:
        cv = _ARUCO_LIB_TO_CV[key[5:]]
    if cv is None:
        raise UserError(
            f"unknown dictionary {name!r}: use an OpenCV name such as DICT_6X6_250 or ARUCO_MIP_36h12 "
            f"(known: {', '.join(sorted(_SIZES))})"
        )
    bits, n = _SIZES[cv]
    aruco = _CV_TO_ARUCO_LIB.get(cv, "")
    turns = aruco_turns(aruco)
    return MarkerDictionary(cv_name=cv, file_name=aruco if aruco and turns == 0 else cv, marker_bits=bits,
                            n_markers=n, aruco_name=aruco, aruco_turns=turns,
                            aruco_ids=_ARUCO_LIB_IDS.get(cv, n) if aruco else 0)


def known_dictionaries() -> list[str]:
    """OpenCV names of every dictionary this resolver knows."""
    return sorted(_SIZES)
