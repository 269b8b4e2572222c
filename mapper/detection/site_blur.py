"""The blur of each site of a camera's 2 x 2 colour mosaic, measured from a video's own marker edges, for the
edge fit to model instead of one blur for every pixel.

Why: a demosaiced pixel's grey level mixes the colour its site measured with colours interpolated from its
neighbours, so each of the four sites sees an edge through its own blur, and that blur depends on the edge's
direction (a green site of a red row takes red from its left and right). One blur fitted to all of an edge's
pixels moves the edge wherever one site's pixels lie more on one side than the other: 0.015-0.02 px RMS per
edge through OpenCV's bilinear demosaicing on long synthetic edges, 0.0036 px on a grey sensor. A blur per
site and edge, fitted freely, takes that away (0.003-0.009 px) but costs the small edges of far markers
their precision (the stations' corners' noise 0.019 -> 0.047 px on the linear sensor). The blurs are the
camera's, not the edge's: sigma_c^2 = sigma^2 + n' V_c n for site c and edge normal n, V_c a symmetric 2 x 2
(zero mean over the sites: the mean goes into each edge's sigma), the same for every edge of every frame
(blurs add as variances, so V_c does not depend on the lens's blur). On synthetic edges that model explains
the freely fitted site variances to 0.007 px^2 RMS over all directions, and fitting with it leaves 0.004 px
with no extra parameter per edge.

``estimate`` fits a video's first frames with a free blur per site and solves V_c by least squares over the
edges with pixels enough at every site. A grey sensor, a camera that scales its image or one with another
mosaic gives V_c near zero, which changes nothing: the estimate needs no knowledge of the camera.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import Callable, Iterable, Iterator

import numpy as np

from mapper.camera.rays import undistort_pixels
from mapper.detection.edge_groups import N_BLUR

SAMPLE_FRAMES = 6         # a video's first frames, fitted freely for the estimate (about 60 usable edges each)
MIN_SITE_PIXELS = 12      # an edge takes part when every site has this many pixels in its fit
MIN_EDGES = 40            # fewer usable edges than this: no estimate (every site blurs alike)
MAX_LOG_BLUR_DEV = 1.0    # a site's log blur this far from its edge's mean is a failed fit, left out


@dataclass(frozen=True)
class SiteBlur:
    """The mosaic sites' blur variance offsets, px^2: var (N_BLUR,3) rows (Vxx, Vxy, Vyy) of V_c for the
    sites (even row, even column), (even, odd), (odd, even), (odd, odd); the edges and frames they come
    from, and the RMS residual of the fit, px^2."""

    var_px2: np.ndarray
    edges: int
    frames: int
    residual_px2: float

    def as_json(self) -> dict:
        return {"var_px2": np.round(self.var_px2, 4).tolist(), "rows": "Vxx Vxy Vyy", "edges": self.edges,
                "frames": self.frames, "residual_px2": round(self.residual_px2, 4)}

    def describe(self) -> str:
        if self.edges == 0:
            return f"pixel sites' blur: too few edges in the first {self.frames} frames to measure, taken as alike"
        spread = float(np.ptp(self.var_px2[:, [0, 2]], axis=0).max())
        return (f"pixel sites' blur: up to {spread:.2f} px^2 apart across the 2 x 2 colour mosaic, modelled in "
                f"the corner fit (measured on {self.edges} edges of {self.frames} frames, residual "
                f"{self.residual_px2:.3f} px^2)")


def estimate(refiner, samples: Iterable[tuple[np.ndarray, np.ndarray, np.ndarray]]) -> SiteBlur:
    """V_c from (gray, ids, corners (n,4,2) px) of a video's frames: each marker refined with a free blur per
    site, each usable edge's site variances about their mean regressed on its normal's (nx^2, 2 nx ny, ny^2)."""
    m = refiner.dictionary.modules
    rows, targets, frames = [], [], 0
    for gray, ids, corners in samples:
        if len(ids) == 0:
            continue
        r = refiner.measure(gray, ids, corners, free_blur=True)
        frames += 1
        for i in np.flatnonzero(r.ok):
            cu = undistort_pixels(refiner.camera, r.corners[i])
            for g in range(4 * (m - 1)):
                if r.site_pixels[i, g].min() < MIN_SITE_PIXELS:
                    continue
                lb = r.log_blur[i, g]
                if not np.isfinite(lb).all() or np.abs(lb - lb.mean()).max() > MAX_LOG_BLUR_DEV:
                    continue
                side = g // (m - 1)
                d = cu[(side + 1) % 4] - cu[side]          # inner edges run parallel to their side
                n = np.array([-d[1], d[0]]) / np.hypot(d[0], d[1])
                v = np.exp(2.0 * lb)
                rows.append([n[0] ** 2, 2.0 * n[0] * n[1], n[1] ** 2])
                targets.append(v - v.mean())
    if len(rows) < MIN_EDGES:
        return SiteBlur(np.zeros((N_BLUR, 3)), 0, frames, 0.0)
    X, Y = np.array(rows), np.array(targets)
    sol = np.linalg.lstsq(X, Y, rcond=None)[0]          # (3, N_BLUR): one regression per site
    resid = float(np.sqrt(np.mean((X @ sol - Y) ** 2)))
    return SiteBlur(sol.T - sol.T.mean(axis=0), len(rows), frames, resid)


def primed(refiner, frames: Iterable[tuple[int, np.ndarray]],
           detect: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]) -> Iterator[tuple[int, np.ndarray]]:
    """``frames`` (k, grey) unchanged, once the refiner's ``site_blur`` is measured from the first
    SAMPLE_FRAMES of them (markers found by ``detect``: grey -> (ids, corners (n,4,2) px)); a refiner that
    already has one keeps it."""
    if refiner.site_blur is not None:
        return iter(frames)
    it = iter(frames)
    head = list(itertools.islice(it, SAMPLE_FRAMES))
    refiner.site_blur = estimate(refiner, [(g, *detect(g)) for _, g in head])
    return itertools.chain(head, it)
