"""Whether the image shows a marker's own code where a prediction puts it: the one check behind tracking by
prediction, in ``ram estimate`` (markers predicted from the last poses) and in ``ram map`` (from the last
frames' corners).

The image is sampled four times a cell, a quarter module from each cell centre, and each sample compared
with the colour its cell must have, thresholded halfway between the marker's own black and white samples.
A prediction a quarter module or more off puts samples in the neighbouring cell wherever the colour
changes, which breaks many of them; a clean check allows MAX_CELL_ERRORS (glare, a speck of dust).
"""

from __future__ import annotations

import numpy as np

from mapper.detection import marker_kernel

MAX_CELL_ERRORS = 2           # samples allowed to read wrong (glare, a speck); a misprediction breaks many
MIN_CONTRAST = 12.0           # grey levels between the black and the white cells' means
EDGE_MARGIN_PX = 4.0          # predicted corners this close to the image border are not used


def inside_image(corners_px: np.ndarray, width: int, height: int) -> np.ndarray:
    """(n,) bool: every corner of each predicted marker (n,4,2) px at least EDGE_MARGIN_PX inside the image."""
    return (np.all(corners_px >= EDGE_MARGIN_PX, axis=(1, 2))
            & np.all(corners_px[..., 0] <= width - 1 - EDGE_MARGIN_PX, axis=1)
            & np.all(corners_px[..., 1] <= height - 1 - EDGE_MARGIN_PX, axis=1))


def cell_samples(m: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The sample points of an m x m marker (border included), four a cell: (s, t, row, col) each (4 m^2,),
    s along TL->TR and t along TL->BL as fractions of the side, and the cell (row along TL->BL, col along
    TL->TR) each lies in."""
    cell, q = np.divmod(np.arange(m * m * 4), 4)
    r, c = np.divmod(cell, m)
    du, dv = np.array([-0.25, 0.25, -0.25, 0.25])[q], np.array([-0.25, -0.25, 0.25, 0.25])[q]
    return (c + 0.5 + du) / m, (r + 0.5 + dv) / m, r, c


def codes_match_px(gray: np.ndarray, uv: np.ndarray, black: np.ndarray) -> np.ndarray:
    """(n,) bool: the image at each marker's sample points uv (n,S,2) px shows the colours black (n,S) bool
    (True for black) asks for."""
    if len(uv) == 0:
        return np.zeros(0, bool)
    v = bilinear(gray, uv)
    nb, nw = black.sum(axis=1), (~black).sum(axis=1)
    mean_b = np.where(black, v, 0).sum(axis=1) / np.maximum(nb, 1)
    mean_w = np.where(~black, v, 0).sum(axis=1) / np.maximum(nw, 1)
    thr = 0.5 * (mean_b + mean_w)[:, None]
    errors = np.sum(np.where(black, v > thr, v < thr), axis=1)
    return (nb > 0) & (nw > 0) & (mean_w - mean_b >= MIN_CONTRAST) & (errors <= MAX_CELL_ERRORS)


def bilinear(gray: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Grey levels at sub-pixel positions uv (...,2) (pixel centres at integer coordinates), clamped to the
    image (``marker_kernel.bilinear``)."""
    uv = np.asarray(uv, float)
    flat = np.ascontiguousarray(uv.reshape(1, -1, 2))
    out = np.empty(flat.shape[:2])
    marker_kernel.bilinear(np.ascontiguousarray(gray, None if gray.dtype == np.uint8 else float), flat, out)
    return out.reshape(uv.shape[:-1])
