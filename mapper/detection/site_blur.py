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
edges with pixels enough at every site. It is modelled only on evidence: the twelve components differ from
zero significantly (chi2), the sites' blurs differ materially (MIN_SPREAD_PX2), and the edges fit better with
it. Measured spreads (while the simulator blurred whole pixels, which exaggerated them: bilinear demosaicing
alone 0.5 -> 0.29 px^2 with the lens's blur ahead of the pixel's integration): simulated webcam 0.63 px^2,
phone 0.30, filmic 0.14, random cameras 0.34 and 0.087 (the last fits 1 % better with it, its worst station
moved 0.004 mm); the linear sensor 0.016 (chi2 12: alike); caliscope's four real webcams 0.016-0.067 px^2
(chi2 5-148), where the one whose pattern was significant (cam 3, 0.067 px^2: sharpened edges of 0.2-0.4 px
blur, on which a free blur per site is unstable) lost accuracy with it (corners 0.33 -> 0.43 px from the
board's saddle points): below 0.1 px^2 the sites are modelled alike. A grey sensor, a camera that scales its
image or one with another mosaic shows no pattern and keeps the plain fit: the estimate needs no knowledge of
the camera.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import Callable, Iterable, Iterator

import numpy as np

from mapper.camera.rays import undistort_pixels
from mapper.detection import tone_curve
from mapper.detection.edge_groups import N_BLUR

SAMPLE_FRAMES = 6         # a video's first frames, fitted freely for the estimate (20-60 usable edges each)
MIN_SITE_PIXELS = 12      # an edge takes part when every site has this many pixels in its fit
MIN_EDGES = 40            # fewer usable edges than this: no estimate (every site blurs alike)
MAX_LOG_BLUR_DEV = 1.0    # a site's log blur this far from its edge's mean is a failed fit, left out
OUTLIER_FACTOR = 3.0      # edges this many times the median distance off the first fit are left out
SIGNIFICANT_CHI2 = 33.0   # the twelve V_c components against zero (p = 0.001): alike below it
MIN_SPREAD_PX2 = 0.1      # sites whose blurs differ by less are modelled alike (see ``estimate``)


@dataclass(frozen=True)
class SiteBlur:
    """The mosaic sites' blur variance offsets, px^2, what the edge fit uses: var_px2 (N_BLUR,3) rows (Vxx,
    Vxy, Vyy) of V_c for the sites (even row, even column), (even, odd), (odd, even), (odd, odd); zero unless
    the evidence for the measurement, measured_px2, holds (``estimate``); the edges and frames it comes
    from, the RMS residual of its fit, px^2, its chi2 against zero and its fit gain."""

    var_px2: np.ndarray
    measured_px2: np.ndarray
    edges: int
    frames: int
    residual_px2: float
    chi2: float
    gain: float = 0.0         # ``_fit_gain`` of the measurement (0: not tried)

    @property
    def modelled(self) -> bool:
        return bool(np.any(self.var_px2))

    @property
    def spread_px2(self) -> float:
        return spread_px2(self.measured_px2)

    def as_json(self) -> dict:
        return {"var_px2": np.round(self.var_px2, 4).tolist(),
                "measured_px2": np.round(self.measured_px2, 4).tolist(),
                "rows": "Vxx Vxy Vyy", "modelled": self.modelled, "chi2": round(self.chi2, 1),
                "edge_residual_gain": round(self.gain, 3), "edges": self.edges,
                "frames": self.frames, "residual_px2": round(self.residual_px2, 4)}

    def describe(self) -> str:
        if self.edges < MIN_EDGES:
            return (f"pixel sites' blur: too few edges in the first {self.frames} frames to measure "
                    f"({self.edges}), taken as alike")
        spread = self.spread_px2
        how = (f"on {self.edges} edges of {self.frames} frames, chi2 {self.chi2:.0f} of 12 components, residual "
               f"{self.residual_px2:.3f} px^2")
        if self.chi2 <= SIGNIFICANT_CHI2 or spread < MIN_SPREAD_PX2:
            return (f"pixel sites' blur: alike within the measurement ({spread:.2f} px^2 apart, {how}), "
                    f"not modelled")
        if not self.modelled:
            return (f"pixel sites' blur: {spread:.2f} px^2 apart ({how}), not modelled: the markers' edges fit "
                    f"no better with it")
        return (f"pixel sites' blur: up to {spread:.2f} px^2 apart across the 2 x 2 colour mosaic, modelled in "
                f"the corner fit ({how}; the edges' residuals {100 * self.gain:.0f} % smaller)")


def spread_px2(V: np.ndarray) -> float:
    """How far apart the sites' blur variances V (N_BLUR,3) are, px^2: the largest range over the sites of
    Vxx or of Vyy."""
    return float(np.ptp(V[:, [0, 2]], axis=0).max())


def estimate(refiner, samples: Iterable[tuple[np.ndarray, np.ndarray, np.ndarray]]) -> SiteBlur:
    """V_c from (gray, ids, corners (n,4,2) px) of a video's frames: each marker refined with a free blur
    per site, each usable edge's site variances about their mean regressed on its normal's (nx^2, 2 nx ny,
    ny^2)."""
    m = refiner.dictionary.modules
    samples = [s for s in samples if len(s[1])]
    rows, targets, frames = [], [], len(samples)
    # each sample fitted with a free blur per site (the frames are refined up to three times in all)
    for r in refiner.measure_each((*s, {"site_var": np.zeros((0, 3))}) for s in samples):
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
        return SiteBlur(np.zeros((N_BLUR, 3)), np.zeros((N_BLUR, 3)), len(rows), frames, 0.0, 0.0)
    X, Y = np.array(rows), np.array(targets)
    keep = np.ones(len(X), bool)
    for _ in range(2):                      # then again without the edges far off the first fit
        sol = np.linalg.lstsq(X[keep], Y[keep], rcond=None)[0]      # (3, N_BLUR): one regression per site
        off = np.linalg.norm(X @ sol - Y, axis=1)
        keep = off <= OUTLIER_FACTOR * np.median(off)
    R = X[keep] @ sol - Y[keep]
    s2 = np.sum(R ** 2, axis=0) / max(int(keep.sum()) - 3, 1)              # (N_BLUR,) per site
    se = np.sqrt(np.outer(np.diag(np.linalg.inv(X[keep].T @ X[keep])), s2))   # (3, N_BLUR)
    chi2 = float(np.sum((sol / se) ** 2))
    V = sol.T - sol.T.mean(axis=0)
    material = spread_px2(V) >= MIN_SPREAD_PX2
    gain = _fit_gain(refiner, samples, V) if chi2 > SIGNIFICANT_CHI2 and material else 0.0
    return SiteBlur(V if gain > 0.0 else np.zeros_like(V), V, int(keep.sum()), frames,
                    float(np.sqrt(np.mean(R ** 2))), chi2, gain)


def _fit_gain(refiner, samples, V: np.ndarray) -> float:
    """How much better the samples' edges fit with V modelled than with the sites alike: 1 - the ratio of
    their sums of squared residuals, over the markers refined both ways (simulated webcam 0.25, phone 0.09,
    filmic 0.009)."""
    runs = refiner.measure_each((*s, {"site_var": var}) for var in (V, np.zeros_like(V)) for s in samples)
    rs = [runs[:len(samples)], runs[len(samples):]]             # one call: each sample's pixels scanned once
    both = [a.ok & b.ok for a, b in zip(*rs)]                  # the markers refined either way
    rss = [sum(float(r.edge_rss[k].sum()) for r, k in zip(x, both)) for x in rs]
    return 1.0 - rss[0] / rss[1] if rss[1] > 0 else 0.0


def primed(refiner, frames: Iterable[tuple[int, np.ndarray]],
           detect: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]], *,
           tone: bool = False) -> Iterator[tuple[int, np.ndarray]]:
    """``frames`` (k, grey) unchanged, once the camera's processing is measured from the first
    SAMPLE_FRAMES of them (markers found by ``detect``: grey -> (ids, corners (n,4,2) px)): with ``tone``
    its tone curve first (``tone_curve``), then its sharpening (``sharpening``), then, through both, its
    pixel sites' blur; what the refiner has already it keeps."""
    from mapper.detection import sharpening

    want_tone = tone and refiner.tone is None
    if refiner.site_blur is not None and refiner.sharpening is not None and not want_tone:
        return iter(frames)
    it = iter(frames)
    head = list(itertools.islice(it, SAMPLE_FRAMES))
    samples = [(g, *detect(g)) for _, g in head]
    if want_tone:
        refiner.tone = tone_curve.estimate(refiner, samples)
    if refiner.sharpening is None:
        refiner.sharpening = sharpening.estimate(refiner, samples)
    if refiner.site_blur is None:
        refiner.site_blur = estimate(refiner, samples)
    return itertools.chain(head, it)
