"""The ChArUco board as a layer of the simulator's renderer, for rendering calibration views with exact truth."""

from __future__ import annotations

import numpy as np

from ramdesign.marker_image import marker_cells

from mapper.calibration.board import BoardConfig
from mapper.sim.render import GridTexture, Layer


def board_layer(cfg: BoardConfig, *, albedo_white: float = 0.9, albedo_black: float = 0.05):
    """The board as a renderer layer (``mapper.sim.render``): a grid texture in a frame with x along the board's
    x, y up (against the board's y, which runs down the page) and z out of the printed face.

    Returns (Layer, T_layer_board): the layer, and the (4,4) map from board coordinates into the layer frame.
    """
    s = cfg.square_mm / 1000.0
    d = cfg.dict_info
    mod = cfg.marker_mm / 1000.0 / d.modules
    xs = {round(q * s, 12) for q in range(cfg.squares_x + 1)}
    ys = {round(r * s, 12) for r in range(cfg.squares_y + 1)}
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
