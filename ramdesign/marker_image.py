"""The cell pattern of one marker, shared by the PDF sheets, the preview and the renderer."""

from __future__ import annotations

import numpy as np

from .dictionaries import MarkerDictionary


def marker_cells(d: MarkerDictionary, marker_id: int) -> np.ndarray:
    """(m,m) bool, True where the printed module is black; row 0 is the marker's top (TL-TR) edge.

    m = d.modules: the data bits plus a one-module black border on each side.
    """
    import cv2

    img = cv2.aruco.generateImageMarker(d.cv_dictionary(), int(marker_id), d.modules, borderBits=1)
    return img < 128


def ink_runs(cells: np.ndarray) -> list[tuple[int, int, int]]:
    """(row, first column, one past the last column) of every horizontal run of ink cells; rows from the top."""
    runs = []
    m = cells.shape[1]
    for r in range(cells.shape[0]):
        col = 0
        while col < m:
            if not cells[r, col]:
                col += 1
                continue
            start = col
            while col < m and cells[r, col]:
                col += 1
            runs.append((r, start, col))
    return runs


def marker_tile_image(d: MarkerDictionary, marker_id: int, marker_px: int, quiet_px: int) -> np.ndarray:
    """(n,n) uint8 image: the marker (``marker_px`` wide, nearest-neighbour cells) in a white margin."""
    cells = marker_cells(d, marker_id)
    m = cells.shape[0]
    idx = (np.arange(marker_px) * m) // marker_px
    mk = np.where(cells[np.ix_(idx, idx)], 0, 255).astype(np.uint8)
    return np.pad(mk, quiet_px, constant_values=255)
