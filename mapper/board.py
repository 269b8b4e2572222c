"""The ChArUco calibration board: its description (``board.yml``), the OpenCV board, and the exact-scale PDF.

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
from ramdesign.filestorage import open_filestorage, read_text


@dataclass(frozen=True)
class BoardConfig:
    """squares_x x squares_y chessboard squares of ``square_mm``; markers of ``marker_mm`` in the white ones."""

    squares_x: int = 7
    squares_y: int = 5
    square_mm: float = 30.0
    marker_mm: float = 22.0
    dictionary: str = "DICT_5X5_100"
    legacy_pattern: bool = False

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
                          f"legacy_pattern: {int(self.legacy_pattern)}", ""])

    def save(self, path: Path) -> None:
        write_text(Path(path), self.to_yaml())

    @classmethod
    def load(cls, path: Path) -> "BoardConfig":
        fs = open_filestorage(read_text(path, "board file", "ram board writes one"), str(path))
        try:
            vals = {}
            for key in ("squares_x", "squares_y", "square_mm", "marker_mm", "dictionary"):
                node = fs.getNode(key)
                if node.empty():
                    raise UserError(f"{path}: key {key} is missing: not a ram board file")
                vals[key] = node.string() if key == "dictionary" else node.real()
            legacy = fs.getNode("legacy_pattern")
            return cls(int(vals["squares_x"]), int(vals["squares_y"]), float(vals["square_mm"]),
                       float(vals["marker_mm"]), vals["dictionary"],
                       bool(int(legacy.real())) if not legacy.empty() else False).validate()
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


def write_board_pdf(cfg: BoardConfig, path: Path, paper_mm: tuple[float, float]) -> None:
    """The board at exact scale, centred on the page (landscape if it fits better), with a check bar."""
    from reportlab.pdfgen import canvas

    from ramdesign.marker_image import marker_cells
    from ramdesign.sheets import MM, draw_check_bar, draw_marker_cells

    bw, bh = cfg.squares_x * cfg.square_mm, cfg.squares_y * cfg.square_mm
    pw, ph = paper_mm
    if (bw > bh) != (pw > ph):
        pw, ph = ph, pw
    margin = 10.0
    if bw > pw - 2 * margin or bh > ph - 2 * margin - 20:
        raise UserError(f"the {bw:g} x {bh:g} mm board does not fit on the paper: use fewer or smaller squares")
    c = canvas.Canvas(str(path), pagesize=(pw * MM, ph * MM), invariant=1)
    c.setViewerPreference("PrintScaling", "None")
    c.setTitle("ChArUco calibration board")
    x0 = (pw - bw) / 2.0
    y_top = ph - margin - (ph - 2 * margin - 20 - bh) / 2.0
    black = cfg.black_squares()
    c.setFillGray(0.0)
    p = c.beginPath()
    for r in range(cfg.squares_y):
        for q in range(cfg.squares_x):
            if black[r, q]:
                p.rect((x0 + q * cfg.square_mm) * MM, (y_top - (r + 1) * cfg.square_mm) * MM,
                       cfg.square_mm * MM, cfg.square_mm * MM)
    c.drawPath(p, stroke=0, fill=1)
    d = cfg.dict_info
    for mid, corners in cfg.markers():
        tl = corners[0] * 1000.0                      # board mm, y down
        module = cfg.marker_mm / d.modules
        draw_marker_cells(c, marker_cells(d, mid), x0 + tl[0], y_top - tl[1] - cfg.marker_mm, module)
    c.setFont("Helvetica", 8)
    c.drawString(margin * MM, (ph - margin + 2) * MM,
                 f"ChArUco {cfg.squares_x}x{cfg.squares_y}, squares {cfg.square_mm:g} mm, markers {cfg.marker_mm:g} mm, "
                 f"{d.cv_name}{', legacy pattern' if cfg.legacy_pattern else ''}. Glue it flat to a rigid board.")
    draw_check_bar(c, pw)
    c.showPage()
    c.save()


def board_layer(cfg: BoardConfig, *, albedo_white: float = 0.9, albedo_black: float = 0.05):
    """The board as a renderer layer (``mapper.render``): a grid texture in a frame with x along the board's
    x, y up (against the board's y, which runs down the page) and z out of the printed face.

    Returns (Layer, T_layer_board): the layer, and the (4,4) map from board coordinates into the layer frame.
    """
    from .render import GridTexture, Layer

    s = cfg.square_mm / 1000.0
    d = cfg.dict_info
    mod = cfg.marker_mm / 1000.0 / d.modules
    xs = {round(q * s, 12) for q in range(cfg.squares_x + 1)}
    ys = {round(r * s, 12) for r in range(cfg.squares_y + 1)}
    from ramdesign.marker_image import marker_cells

    cells = {}
    for mid, c in cfg.markers():
        tl = c[0]
        cells[mid] = (tl, marker_cells(d, mid))
        for k in range(d.modules + 1):
            xs.add(round(tl[0] + k * mod, 12))
            ys.add(round(tl[1] + k * mod, 12))
    bx = np.array(sorted(xs))
    by_down = np.array(sorted(ys))
    # value at the centre of every grid region, in board coordinates (y down)
    cx = np.r_[bx[0] - 1.0, 0.5 * (bx[:-1] + bx[1:]), bx[-1] + 1.0]
    cy = np.r_[by_down[0] - 1.0, 0.5 * (by_down[:-1] + by_down[1:]), by_down[-1] + 1.0]
    X, Y = np.meshgrid(cx, cy, indexing="ij")
    inside = (X > 0) & (X < bx[-1]) & (Y > 0) & (Y < by_down[-1])
    black_sq = cfg.black_squares()
    qx = np.clip((X / s).astype(int), 0, cfg.squares_x - 1)
    qy = np.clip((Y / s).astype(int), 0, cfg.squares_y - 1)
    val = np.where(black_sq[qy, qx], albedo_black, albedo_white)
    for mid, (tl, cl) in cells.items():
        u = ((X - tl[0]) / mod).astype(int)
        v = ((Y - tl[1]) / mod).astype(int)
        inm = (X > tl[0]) & (Y > tl[1]) & (u < d.modules) & (v < d.modules)
        val = np.where(inm, np.where(cl[np.clip(v, 0, d.modules - 1), np.clip(u, 0, d.modules - 1)],
                                     albedo_black, albedo_white), val)
    val = np.where(inside, val, 0.0)
    # flip y: layer y = -board y, so reverse the y regions
    by = -by_down[::-1]
    val = val[:, ::-1]
    cover = inside[:, ::-1].astype(float)
    T_layer_board = np.diag([1.0, -1.0, -1.0, 1.0])
    return Layer("board", np.eye(4), GridTexture(bx, by, val, cover)), T_layer_board
