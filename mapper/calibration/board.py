"""The ChArUco calibration board: its description and its file (``board.yml``), and the OpenCV board.

Board coordinates follow OpenCV's CharucoBoard: origin at the board's top-left corner, x to the right,
y down the printed page, meters.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ramdesign.atomic import write_text
from ramdesign.dictionaries import MarkerDictionary, resolve_dictionary
from ramdesign.errors import UserError
from ramdesign.filestorage import open_filestorage
from ramdesign.userfiles import read_text


@dataclass(frozen=True)
class BoardConfig:
    """squares_x x squares_y chessboard squares of ``square_mm``; markers of ``marker_mm`` in the white ones.
    ``legacy_pattern``: OpenCV's layout before 4.6 (boards of an even row count differ); ``inverted``: printed
    white on black (caliscope's boards are)."""

    squares_x: int = 7
    squares_y: int = 5
    square_mm: float = 30.0
    marker_mm: float = 22.0
    dictionary: str = "DICT_5X5_100"
    legacy_pattern: bool = False
    inverted: bool = False

    @property
    def dict_info(self) -> MarkerDictionary:
        return resolve_dictionary(self.dictionary)

    def validate(self) -> "BoardConfig":
        if self.squares_x < 2 or self.squares_y < 2:
            raise UserError(f"--squares must be at least 2x2, got {self.squares_x}x{self.squares_y}")
        for name in ("square_mm", "marker_mm"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise UserError(f"--{name.replace('_', '-')} must be a positive size in mm, got {v:g}")
        if self.marker_mm >= self.square_mm:
            raise UserError(f"--marker-mm {self.marker_mm:g} must be smaller than --square-mm {self.square_mm:g}")
        n_markers = (self.squares_x * self.squares_y) // 2
        if n_markers > self.dict_info.n_markers:
            raise UserError(f"a {self.squares_x}x{self.squares_y} board needs {n_markers} markers; "
                            f"{self.dict_info.cv_name} has {self.dict_info.n_markers}")
        return self

    def cv_board(self):
        import cv2

        b = cv2.aruco.CharucoBoard((self.squares_x, self.squares_y), self.square_mm / 1000.0,
                                   self.marker_mm / 1000.0, self.dict_info.cv_dictionary())
        b.setLegacyPattern(bool(self.legacy_pattern))
        return b

    # --- board.yml -------------------------------------------------------------------------------------
    def to_yaml(self) -> str:
        return "\n".join(["%YAML:1.0", "---", "board_type: charuco", f"squares_x: {self.squares_x}",
                          f"squares_y: {self.squares_y}", f"square_mm: {self.square_mm:.6g}",
                          f"marker_mm: {self.marker_mm:.6g}", f"dictionary: {self.dict_info.cv_name}",
                          f"legacy_pattern: {int(self.legacy_pattern)}", f"inverted: {int(self.inverted)}", ""])

    def save(self, path: Path) -> None:
        write_text(Path(path), self.to_yaml())

    @classmethod
    def load(cls, path: Path) -> "BoardConfig":
        fs = open_filestorage(read_text(path, "board file", "ram board writes one"), str(path),
                              "a board .yml (ram board writes one)")
        try:
            vals = {}
            for key in ("squares_x", "squares_y", "square_mm", "marker_mm", "dictionary"):
                node = fs.getNode(key)
                if node.empty():
                    raise UserError(f"{path}: key {key} is missing: not a ram board file")
                vals[key] = node.string() if key == "dictionary" else node.real()
            flags = {key: bool(int(fs.getNode(key).real())) if not fs.getNode(key).empty() else False
                     for key in ("legacy_pattern", "inverted")}
            return cls(int(vals["squares_x"]), int(vals["squares_y"]), float(vals["square_mm"]),
                       float(vals["marker_mm"]), vals["dictionary"], **flags).validate()
        finally:
            fs.release()

    # --- geometry --------------------------------------------------------------------------------------
    def black_squares(self) -> np.ndarray:
        """(squares_y, squares_x) bool: which chessboard squares are black, as OpenCV draws the board."""
        px = 40
        img = self.cv_board().generateImage((self.squares_x * px, self.squares_y * px), marginSize=0, borderBits=1)
        # sample near a square's corner, where no marker lies
        ys = np.arange(self.squares_y) * px + 2
        xs = np.arange(self.squares_x) * px + 2
        return img[np.ix_(ys, xs)] < 128

    def markers(self) -> list[tuple[int, np.ndarray]]:
        """(id, (4,3) corners in board coordinates, meters, TL TR BR BL) of every marker."""
        b = self.cv_board()
        return [(int(i), np.asarray(c, float).reshape(4, 3)) for i, c in zip(b.getIds().ravel(), b.getObjPoints())]
