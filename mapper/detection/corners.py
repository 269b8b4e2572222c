"""Marker corners to a few hundredths of a pixel through a camera's tone curve: the edges of each marker's
black border stripe fitted as blurred steps, and the marker's homography solved from them with a tone bias
per side, in undistorted coordinates.

Why not fit only the outer border edges (the first method here, kept as ``tone_invariant=False``): a blurred
step a + b Phi((n.x - rho)/sigma) is exactly the linear sensor's edge, but a camera's tone curve makes the
profile asymmetric and the fitted edge moves towards the dark side by a few tenths of a pixel (about 0.4 px
through a webcam's gamma 2.2): every border shrinks, and on a simulated webcam the corners were 0.63 px off
with -7000 ppm of perimeter, which scales the whole map. Why not OpenCV's ``cornerSubPix``: it looks at a
small window round each corner, lands 0.2-0.6 px off on oblique markers and is biased the same way.

The invariance: an edge with black on one side moves by the same amount towards black whatever its
orientation, for any monotone tone curve, symmetric blur or ink spread (they act across the edge, not along
the marker). The border stripe has edges facing both ways: the outer edge (black inside) and its inner
edges, where a white data cell meets the border or a deeper run of black cells ends (black outside). Each
fitted edge is modelled as the image, under the marker's homography H, of its known line in the marker,
moved towards black by a bias d_s per side. Edges facing both ways separate H from d_s, so H, and the
corners H (0,0), H (m,0), H (m,m), H (0,m), come out unbiased, with perspective exact (the image of a
stripe's midline is not the midpoint of its edges' images: 0.07 px at 45 degrees and 0.5 m). A side with no
inner edge that fits (none in its code, or none whose fit passed) borrows the other sides' mean bias, to
within their measured spread (SIDE_BIAS_SPREAD_PX3), which its corners' covariance carries. Measured on
simulated webcam, phone, filmic and random camera profiles: corners 0.03-0.05 px RMS, perimeter within
30 ppm, where the outer-edge fit is 0.3-0.7 px and -3000 to -7800 ppm (``bench/bench_corners.py``).

What a camera does to every edge alike is measured from the video's first frames and put into the edge
model rather than undone on the pixels: its pixel sites' blurs (``site_blur``) and its unsharp mask
(``sharpening``).

Pixel selection is done in marker coordinates through the current H (``edge_groups``): half a module
each side of every edge (a symmetric window: the blurred step is not the exact pixel-integrated profile, and
an asymmetric window turns that mismatch into a bias), outer edges away from the marker's corners, inner
edges away from where the black run's depth changes (2D corners). Each marker is refined in passes until its
corners move less than SETTLE_PX: a detector's corners are often a pixel off, a prediction's are not.
A marker is left unrefined when its modules are under MIN_MODULE_PX, its box leaves the image, an outer edge
will not fit, or its edges disagree (chi2); it is then used with the detector's corners and a larger noise.
"""

from __future__ import annotations

import functools
import sys
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from ramdesign.dictionaries import MarkerDictionary
from ramdesign.marker_image import marker_cells

from mapper import jit
from mapper.camera import Camera
from mapper.camera.rays import LazyRays, RayMap
from mapper.detection import edge_groups, edgefit_kernel, marker_kernel, refine_kernel

if TYPE_CHECKING:
    from mapper.detection.sharpening import Sharpening
    from mapper.detection.site_blur import SiteBlur
    from mapper.detection.tone_curve import ToneCurveFit

MIN_MODULE_PX = 2.5          # below this the stripe has too few pixels (at 2.5-3 px: 0.06 px linear, 0.14 px
                             # through a webcam, against OpenCV's 0.7-1.2 px)
HALF_WINDOW_MODULES = 0.5    # pixels this far either side of an edge take part (see the module docstring)
END_MODULES = 1.15           # outer edges: leave out this much next to the marker's corners
JUNCTION_MODULES = 0.25      # inner edges: leave out this much next to a change of the black run's depth
MIN_PIXELS_PER_EDGE = 20
MAX_PIXELS_PER_EDGE = 1200   # a fine pass's pixels an edge: bigger edges use every n-th pixel along the edge (all
                             # across it). Each frame's corners for themselves (tracking, ram detect): 300 left
                             # the orbits' corners 20-30 % noisier (webcam 0.041 -> 0.031 px, held-out seed 34
                             # 0.062 -> 0.048 px with 1200; 0.030 and 0.046 with 2400), the close-range poses
                             # 30-40 % (docs/benchmarks.md), at 7 % more time a close frame
MAPPING_PIXELS_PER_EDGE = 300  # ... and ram map's: a map averages hundreds of frames, and its error is their
                             # view-dependent biases more than their noise: with 1200, 12 of 16 orbits' maps were
                             # closer to the truth, but its 2-sigma held 94.3 % of the corners against 95.8 %
                             # (filmic 0.0040 -> 0.0056 mm, its coverage 100 -> 88 %), at 5-9 % more detection
COARSE_PIXELS_PER_EDGE = 100  # the first pass, which only has to bring the windows close
WIDE_MODULES = 0.25          # candidates for the passes: windows this much wider than the fits'
REJECT_SIGMAS = 4.0          # an inner edge this far from the homography's line is dropped
SIDE_BIAS_SPREAD_PX3 = 0.5   # the sides' tone biases differ by about this over the squared module (px):
                             # a side with no inner edge borrows the others' mean to within it (station
                             # videos, each side's bias averaged over 30 frames: 0.002-0.012 px between
                             # sides at modules over 6 px, 0.02-0.08 px under 4 px on five processed
                             # cameras, 0.001-0.007 px on the linear sensor)
MAX_CHI2 = 9.0               # the marker's edges disagree with one homography: not refined
LEVEL_TOLERANCE = 0.6        # edges whose ink or paper level is off the outer edges' by this share of the contrast
                             # (real light varies across a marker: 0.35 refused half the markers of real webcams)
SETTLE_PX = 0.15             # refine again while the corners move more than this (undistorted px). A pass's
                             # windows are then at most 0.15 px off centre; on the webcam orbit the coarse-to-fine
                             # move is 0.085 px median, and stopping there (81 % of markers, not 27 % at 0.05 px)
                             # left the corners 0.012 px RMS and 1 ppm of perimeter from converged, the six
                             # profiles' maps within noise, and cut refinement from 8.7 to 7.1 ms a frame
ACCEPT_PX = 0.15             # a marker whose last pass still moved this much is not refined (unless within
                             # four times its own noise, and under DETECTOR_NOISE_FLOOR_PX)
SETTLE_PREDICTED_PX = 0.15   # predicted corners: one pass when it moves them less than this
MAX_PASSES = 4
MAX_MOVE_MODULES = 1.0     # a refinement this far from where it started has latched onto something else
UNIT_SQUARE = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
SIGMA_FLOOR_PX = 0.0075     # added (per axis, in quadrature) to every refined corner's fitted sigma: a camera's
                             # processing (demosaicing, sharpening, JPEG blocks) leaves errors correlated along an
                             # edge that do not average down over its pixels. Chosen so that the 2-sigma ellipses
                             # hold 95.45 % of the corners pooled over the six named profiles' orbits (95.7 %;
                             # 98.2 % with 0.015 px, 86-97 % per profile with none); the ten held-out cameras
                             # then 95.5 % (98.0 %). Being isotropic and independent a corner, the floor also
                             # blurs the joint shape the pose weighs a marker by: 0.015 px cost the far stations
                             # 10-25 % (docs/benchmarks.md, the corners section)
DETECTOR_SIGMA_PX = 0.3      # what a detector's (OpenCV's sub-pixel) corners are weighed as, for markers not
                             # refined, and what sets them apart from refined ones; their noise is larger
                             # (``detector_sigma_px``, which ``mapping._detector_noise`` reports them with)
REASON_SMALL, REASON_BORDER, REASON_FIT = 1, 2, 3     # the first two as marker_kernel.prepare returns them
REASONS = {REASON_SMALL: f"modules under {MIN_MODULE_PX:g} px", REASON_BORDER: "cut by the image border",
           REASON_FIT: "edges that would not fit one marker: blur, glare, occlusion, a grazing view"}
# the noise of a detector's corners where the refiner left a marker out (``detector_sigma_px``): OpenCV's corners
# grow worse as a marker is foreshortened, a flat quadrilateral's corners being poorly placed along its short
# direction. Measured per marker (RMS per coordinate): on the benchmark's 12 simulated orbits (six profiles, six
# held-out cameras; 726 unrefined markers against the exact corners, 582 of them foreshortened under 0.25) and
# on the real prints of bench_real.py (4 caliscope webcams and the OpenCV tutorial photos; 176 markers against the
# board's prediction, which is itself 0.20-0.34 px from our refined corners): under this model the median of
# each marker's squared errors over its variance is 0.39-1.61 on the orbits (by the refiner's reason) and
# 0.57-2.52 on the prints; under DETECTOR_SIGMA_PX alone 4.9 on the orbits and 1.6-5.7 on the prints.
DETECTOR_NOISE_FLOOR_PX = 0.45       # a marker seen squarely
DETECTOR_FORESHORTENING_PX = 0.25    # divided by the foreshortening (smallest over largest module size)


def foreshortening(corners_px: np.ndarray) -> np.ndarray:
    """(n,) each quadrilateral's (n,4,2) px smallest over largest image size of a module at its centre (1: seen
    squarely, near 0: edge on, 0 where the homography is not finite): ``marker_kernel.foreshortenings`` of the
    homographies from the unit square (``homographies``, which the refiner's start already solved for the same
    corners, so a degenerate quadrilateral never gets here)."""
    H = homographies(UNIT_SQUARE, corners_px)
    out = np.empty(len(H))
    marker_kernel.foreshortenings(np.ascontiguousarray(H), out)
    return out


def detector_sigma_px(corners_px: np.ndarray) -> np.ndarray:
    """(n,) px: the noise per coordinate of OpenCV's corners (n,4,2) of markers the refiner left out, by how
    foreshortened each is (the constants above; 10 px where the foreshortening is 0)."""
    with np.errstate(divide="ignore"):
        s = np.maximum(DETECTOR_NOISE_FLOOR_PX, DETECTOR_FORESHORTENING_PX / foreshortening(corners_px))
    return np.where(np.isfinite(s), s, 10.0)


@dataclass(frozen=True)
class Refinement:
    """What the refiner measured: corners (n,4,2) px (the input where not refined), ok (n,) bool,
    covariance (n,4,2,2) px^2 of each corner (zero where not refined), bias (n,4) px (the tone bias each
    side's edges showed towards black), chi2 (n,) per residual of the homography fit, passes (n,) made,
    reason (n,) why a marker was not refined (REASONS; 0 where it was), module_px (n,) its smallest module;
    log_blur (n,G,N_BLUR) each edge group's fitted log blur of each pixel site, site_pixels (n,G,N_BLUR)
    its pixels there and edge_rss (n,G) its fit's sum of squared residuals, grey levels^2 (zero where not
    fitted; ``site_blur`` reads them); corner_cov (n,8,8) px^2 the four corners' joint covariance (x0 y0 x1
    y1 ..., zero where not refined), of which ``covariance`` holds the diagonal blocks."""

    corners: np.ndarray
    ok: np.ndarray
    covariance: np.ndarray
    bias: np.ndarray
    chi2: np.ndarray
    passes: np.ndarray
    reason: np.ndarray
    module_px: np.ndarray
    log_blur: np.ndarray
    site_pixels: np.ndarray
    edge_rss: np.ndarray
    corner_cov: np.ndarray

    @property
    def sigma_px(self) -> np.ndarray:
        """(n,) RMS over corners and axes of each refined marker's corner standard deviation (NaN if not)."""
        s = np.sqrt(np.einsum("nkii->n", self.covariance) / 8.0)
        return np.where(self.ok, s, np.nan)


@dataclass
class EdgeRefiner:
    """Refines detected marker corners in one camera's images (holds the camera's undistorted rays)."""

    camera: Camera
    rays: RayMap | LazyRays
    dictionary: MarkerDictionary
    tone_invariant: bool = True
    site_blur: "SiteBlur | None" = None   # the camera's blur at each pixel site (``site_blur``), None: not
                                          # measured, every site blurs alike
    tone: "ToneCurveFit | None" = None    # the camera's tone curve (``tone_curve``), undone before the fit
                                          # where modelled; None: not measured, grey levels taken as linear
    sharpening: "Sharpening | None" = None  # the camera's unsharp mask (``sharpening``), in the edge model
                                            # where modelled; None: not measured, edges taken as unsharpened
    keep_corner_cov: bool = False         # detections keep each marker's joint 8 x 8 corner covariance (ram
                                          # detect writes it; mapping does not need the 18 MB at 10000 frames)
    max_pixels_per_edge: int = MAX_PIXELS_PER_EDGE  # a fine pass's pixels an edge (MAPPING_PIXELS_PER_EDGE: ram map)

    def __post_init__(self):
        import threading

        self._lock = threading.RLock()      # detection threads share one refiner and its caches

    @classmethod
    def for_camera(cls, camera: Camera, dictionary: MarkerDictionary, rays: RayMap | LazyRays | None = None, *,
                   tone_invariant: bool = True, max_pixels_per_edge: int = MAX_PIXELS_PER_EDGE) -> "EdgeRefiner":
        """``rays``: a renderer's full ray map to share; by default the rays are undistorted as bands need them.
        ``tone_invariant=False``: fit the outer edges only (exact on a linear sensor, biased by tone curves).
        ``max_pixels_per_edge``: a fine pass's pixels an edge (MAPPING_PIXELS_PER_EDGE for a map's frames)."""
        return cls(camera, rays or LazyRays(camera), dictionary, tone_invariant,
                   max_pixels_per_edge=max_pixels_per_edge)

    def cells(self, marker_id: int) -> np.ndarray:
        """(m,m) bool, True for black: the marker's cells, border included (cached)."""
        cache = self.__dict__.setdefault("_cell_cache", {})
        if marker_id not in cache:
            cache[marker_id] = marker_cells(self.dictionary, marker_id)
        return cache[marker_id]

    def depths(self, marker_id: int) -> np.ndarray:
        """(4, m-2) depth of the black run from each side's outer edge, per data cell (``edge_groups``)."""
        cache = self.__dict__.setdefault("_depth_cache", {})
        if marker_id not in cache:
            cache[marker_id] = edge_groups.depths(self.cells(marker_id))
        return cache[marker_id]

    def group_table(self, marker_id: int, *, wide: bool = False) -> np.ndarray:
        """The marker's edge group at every point of its plane (``edge_groups.group_table``, cached);
        ``wide``: every window WIDE_MODULES wider, no gaps at junctions, overlaps kept (-2): where candidate
        pixels are taken, so that the passes' windows always lie inside."""
        cache = self.__dict__.setdefault("_table_cache", {})
        key = (marker_id, wide)
        with self._lock:
            if key in cache:
                return cache[key]
            extra = WIDE_MODULES if wide else 0.0
            cache[key] = edge_groups.group_table(self.depths(marker_id), self.dictionary.modules,
                                                 END_MODULES - extra, HALF_WINDOW_MODULES + extra,
                                                 0.0 if wide else JUNCTION_MODULES, wide)
            return cache[key]

    def _bank(self, ids) -> tuple[tuple[np.ndarray, np.ndarray, np.ndarray], np.ndarray]:
        """The tables of every marker id seen so far, stacked once (re-stacked only when a new id appears,
        not per frame: each is 200 x 200), and each of ``ids``' row in them. Detection threads share the
        refiner: the lock keeps a row index from outrunning the stack it points into."""
        key = tuple(ids.tolist())
        with self._lock:
            last = self.__dict__.get("_bank_last")
            if last is not None and last[0] == key:
                return last[2], last[1]                # a tracked target: the same markers frame after frame
            rows = self.__dict__.setdefault("_bank_rows", {})
            new = [int(i) for i in ids if int(i) not in rows]
            if new or "_bank_tables" not in self.__dict__:
                for i in new:
                    rows[i] = len(rows)
                order = sorted(rows, key=rows.get)
                wides = np.stack([self.group_table(i, wide=True) for i in order])
                G = 4 * (self.dictionary.modules - 1)
                self._bank_tables = (np.stack([self.group_table(i) for i in order]), wides,
                                     np.stack([edge_groups.group_areas(w, G) for w in wides]))
            which = np.array([rows[int(i)] for i in ids], np.int64)
            self._bank_last = (key, which, self._bank_tables)
            return self._bank_tables, which

    def refine(self, gray: np.ndarray, ids: np.ndarray, corners_px: np.ndarray, *, predicted: bool = False):
        """Refine (n,4,2) pixel corners of markers ``ids`` in ``gray``: (corners (n,4,2), ok (n,) bool).
        A marker that cannot be refined comes back unchanged with ok False. ``predicted``: the corners come
        from a prediction (within a few hundredths of a pixel), not a detector: no coarse first pass."""
        r = self.measure(gray, ids, corners_px, predicted=predicted)
        return r.corners, r.ok

    def measure(self, gray: np.ndarray, ids: np.ndarray, corners_px: np.ndarray, *,
                predicted: bool = False, site_var: np.ndarray | None = None,
                lut: np.ndarray | None = None, usm: np.ndarray | None = None) -> Refinement:
        """``refine`` with each corner's covariance, each side's tone bias and why a marker was not refined.
        ``site_var``: the pixel sites' blur variances (N_BLUR,3) to use instead of the camera's
        ``site_blur``, or an empty (0,3) array to fit each site's blur per edge (``site_blur.estimate``);
        ``lut``: grey level -> fitted level to use instead of the camera's ``tone`` (empty: none); ``usm``:
        (amount, sigma^2 px^2) of an unsharp mask to model instead of the camera's ``sharpening``."""
        start = self._start(gray, ids, corners_px, predicted)
        return self._finish(start, None, gray, ids, predicted=predicted, site_var=site_var, lut=lut, usm=usm)

    def measure_each(self, calls) -> list[Refinement]:
        """``measure`` of each (gray, ids, corners, keywords) of ``calls``, in order, on every core (the compiled
        refinement releases the GIL; the caches are shared under the refiner's lock): the trial fits by which
        ``site_blur`` and ``sharpening`` measure a camera from a video's first frames. Calls that repeat the
        same (gray, ids, corners) objects under other keywords share one scan of their candidate pixels
        (``refine_kernel.scan_markers``): the same results, the scan done once instead of up to 17 times."""
        import os
        from concurrent.futures import ThreadPoolExecutor

        calls = list(calls)
        keys = [(id(g), id(ids), id(c), bool(kw.get("predicted", False))) for g, ids, c, kw in calls]
        firsts = dict(zip(keys, calls))        # a call of each key: its calls share the same objects

        def scan(call):
            g, ids, c, kw = call
            return self._scanned(g, ids, c, bool(kw.get("predicted", False)))

        def finish(key, call):
            g, ids, _, kw = call
            return self._finish(*scanned[key], g, ids, **kw)

        with ThreadPoolExecutor(max_workers=max(1, min(len(calls), os.cpu_count() or 1, 8))) as pool:
            scanned = dict(zip(firsts, pool.map(scan, firsts.values())))
            return list(pool.map(finish, keys, calls))

    def _start(self, gray: np.ndarray, ids: np.ndarray, corners_px: np.ndarray, predicted: bool) -> dict:
        """What every refinement of these markers in ``gray`` starts from, whatever its edge model: the corners,
        each marker's homography (marker modules -> undistorted px x fx), its smallest module in the image (a
        marker seen edge-on has long sides and a thin width) and the box its windows can reach (a start a pixel
        off included), or why it is not refined (small, or cut by the image border); the tables, outlines and
        passes' caps of those to refine."""
        corners = np.asarray(corners_px, float).reshape(-1, 4, 2).copy()
        n = len(corners)
        m = self.dictionary.modules
        fx = float(self.camera.K[0, 0])
        H, W = gray.shape[:2]
        Hs, mods, boxes = np.empty((n, 3, 3)), np.empty(n), np.empty((n, 4), np.int64)
        reason = marker_kernel.prepare(corners, UNIT_SQUARE * m, self.camera.K, self.camera.dist14, float(m),
                                       HALF_WINDOW_MODULES + WIDE_MODULES + 0.25, 3.0, MIN_MODULE_PX, W, H, Hs,
                                       mods, boxes)
        start = {"corners": corners, "Hs": Hs, "mods": mods, "boxes": boxes, "reason": reason, "fx": fx}
        if n and (reason == 0).any():
            self.rays.ensure(boxes[reason == 0])
            first = [] if predicted else [COARSE_PIXELS_PER_EDGE]
            start |= {"bank": self._bank(ids), "polys": self.outlines(Hs, fx, m),
                      "caps": np.array(first + [self.max_pixels_per_edge] * (MAX_PASSES - len(first)), np.int64)}
        return start

    def _scanned(self, gray: np.ndarray, ids: np.ndarray, corners_px: np.ndarray, predicted: bool):
        """(``_start``, its markers' candidate pixels (``refine_kernel.scan_markers``; None: none to refine))."""
        s = self._start(gray, ids, corners_px, predicted)
        if "bank" not in s:
            return s, None
        bank, which = s["bank"]
        return s, refine_kernel.scan_markers(self.rays.x, self.rays.y, np.ascontiguousarray(gray), s["fx"], s["Hs"],
                                             s["boxes"], s["polys"], bank, which, s["mods"], s["reason"] == 0,
                                             int(s["caps"][-1]))

    def _finish(self, start: dict, scans, gray: np.ndarray, ids: np.ndarray, *, predicted: bool = False,
                site_var: np.ndarray | None = None, lut: np.ndarray | None = None,
                usm: np.ndarray | None = None) -> Refinement:
        """The refinement of ``_start`` under the edge model the keywords give (``measure``), from the candidates
        ``scans`` if given (else scanned here)."""
        corners, reason, mods = start["corners"], start["reason"].copy(), start["mods"]
        n = len(corners)
        m = self.dictionary.modules
        G = 4 * (m - 1)
        priors = np.full((n, G, edgefit_kernel.NP - 2), np.nan)
        site_pixels = np.zeros((n, G, edge_groups.N_BLUR), np.int64)
        edge_rss = np.zeros((n, G))
        if n == 0:
            return Refinement(corners, np.zeros(0, bool), np.zeros((0, 4, 2, 2)), np.zeros((0, 4)), np.zeros(0),
                              np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0), priors[..., 2:],
                              site_pixels, edge_rss, np.zeros((0, 8, 8)))
        ok = reason == 0
        out = corners.copy()
        bias, chi2, cov = np.zeros((n, 4)), np.zeros(n), np.zeros((n, 8, 8))
        passes = np.zeros(n, np.int64)
        tried = ok.copy()
        if ok.any():
            Hs, fx = start["Hs"].copy(), start["fx"]
            bank, which = start["bank"]
            params = np.array([MIN_PIXELS_PER_EDGE, REJECT_SIGMAS, MAX_CHI2, LEVEL_TOLERANCE,
                               SIDE_BIAS_SPREAD_PX3])
            # a tracked marker's edges look as they did a frame ago: its levels and blur start the fit there
            last = self.__dict__.setdefault("_last_levels", {})
            if predicted:
                for k, i in enumerate(ids):
                    if int(i) in last:
                        priors[k] = last[int(i)]
            bias, chi2, cov, passes = refine_kernel.refine_frame(
                self.rays.x, self.rays.y, np.ascontiguousarray(gray), *self._lut(lut, gray), fx, Hs, start["boxes"],
                start["polys"], bank, which, mods, ok, params, self.tone_invariant, self._site_var(site_var),
                self._usm(usm), start["caps"], SETTLE_PX, ACCEPT_PX, SETTLE_PREDICTED_PX if predicted else 0.0, priors,
                site_pixels, edge_rss, DETECTOR_NOISE_FLOOR_PX, refine_kernel.NO_SCANS if scans is None else scans)
            if predicted:
                for k, i in enumerate(ids):
                    if ok[k]:
                        last[int(i)] = priors[k]
            if ok.any():
                out[ok] = marker_points_px(self.camera, Hs[ok], _corner_points(m), fx)
                moved = np.linalg.norm(out - corners, axis=2).max(axis=1)
                far = ok & ~(moved < MAX_MOVE_MODULES * mods)   # over a module from the detector's: latched elsewhere
                ok &= ~far
                out[far] = corners[far]
        reason[tried & ~ok] = REASON_FIT
        cov = np.where(ok[:, None, None], cov + SIGMA_FLOOR_PX ** 2 * np.eye(8), 0.0)
        blocks = np.stack([cov[:, 2 * k:2 * k + 2, 2 * k:2 * k + 2] for k in range(4)], axis=1)
        return Refinement(out, ok, blocks, np.where(ok[:, None], bias, 0.0),
                          np.where(ok, chi2, 0.0), passes, reason, mods, priors[..., 2:],
                          np.where(ok[:, None, None], site_pixels, 0), np.where(ok[:, None], edge_rss, 0.0), cov)

    def _lut(self, given: np.ndarray | None, gray: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The tone curve's tables for the kernel, (level, sqrt weight) of each grey level: ``given`` (the
        levels; weights from its slope), else the camera's; empty (none) unless the image is 8-bit."""
        none = np.zeros(0), np.zeros(0)
        if gray.dtype != np.uint8:
            return none
        if given is None:
            return none if self.tone is None or self.tone.lut.size == 0 else (self.tone.lut, self.tone.weights)
        if given.size == 0:
            return none
        from mapper.detection.tone_curve import weights_of     # tone_curve imports this module

        return np.ascontiguousarray(given, float), weights_of(given)

    def _usm(self, given: np.ndarray | None) -> np.ndarray:
        """The edge model's unsharp mask (amount, sigma^2 px^2): ``given``, else the camera's; (0, 0): none."""
        if given is not None:
            return np.ascontiguousarray(given, float)
        if self.sharpening is None or not self.sharpening.modelled:
            return np.zeros(2)
        return np.array([self.sharpening.amount, self.sharpening.sigma_px ** 2])

    def _site_var(self, given: np.ndarray | None) -> np.ndarray:
        """The edge fit's blur classes: ``given``, else the camera's (N_BLUR,3)."""
        if given is not None:
            return np.ascontiguousarray(given, float)
        if self.site_blur is None:
            return np.zeros((edge_groups.N_BLUR, 3))
        return np.ascontiguousarray(self.site_blur.var_px2, float)

    def outlines(self, Hs: np.ndarray, fx: float, m: int) -> np.ndarray:
        """(n,16,2) px: the outline of each marker's group table ([-1, m+1]^2 in modules, four points a side
        so that lens distortion bends it little between them) in the image, where its candidates can be."""
        return marker_points_px(self.camera, Hs, _outline_points(m), fx)


def say_if_compiling() -> None:
    """One line on stderr before the kernels compile on a machine's first run (``jit.cold_kernels``)."""
    from mapper.jit import cold_kernels

    if cold_kernels():
        print("compiling the toolkit's kernels for this machine: once, about a minute "
              "(`python -m mapper.warm` does it ahead)", file=sys.stderr, flush=True)


def load_kernels(camera: Camera, dictionary: MarkerDictionary):
    """Load the refinement's compiled kernels from numba's cache on a thread of their own, and return it.

    Why: the first call of a compiled kernel in a process loads it, and numba sets up its compiler with it (0.42-0.5
    s on this machine, 0.2 s of it numba's BLAS probe importing scipy, now skipped: ``jit.without_blas_probe``),
    which ``ram map`` otherwise waits for with one core idle. Started before the video is opened, it runs while the
    main thread reads the first frames and OpenCV detects their markers (which release the GIL). It refines one
    marker of ``dictionary`` on a blank image of a 96 x 96 copy of ``camera`` (the same argument types as every real
    call, so the very machine code the run will use is loaded); any error is left for the real call."""
    import threading

    def work():
        try:
            jit.without_blas_probe()
            K = camera.K.copy()
            K[0, 2] = K[1, 2] = 48.0
            small = Camera(96, 96, K, camera.dist)
            ref = EdgeRefiner.for_camera(small, dictionary)
            m = dictionary.modules
            square = np.array([[24.0, 24.0], [72.0, 24.0], [72.0, 72.0], [24.0, 72.0]])
            gray = np.full((96, 96), 128, np.uint8)
            ref.measure(gray, np.array([0]), square[None])
            ref._scanned(gray, np.array([0]), square[None], False)       # the estimates' shared scans
            from mapper.detection.codes import codes_match_px

            codes_match_px(gray, square[None], np.zeros((1, 4), bool))
        except Exception:             # an optimisation only: the run's own first call reports any problem
            pass

    th = threading.Thread(target=work, name="load-kernels", daemon=True)
    th.start()
    return th


def marker_points_px(camera: Camera, Hs: np.ndarray, points: np.ndarray, scale: float = 1.0) -> np.ndarray:
    """(n,k,2) px: homogeneous marker points (k,3) through each homography Hs (n,3,3) (marker -> undistorted
    normalised coordinates times ``scale``), then through the camera's distortion into the image."""
    Hs = np.ascontiguousarray(Hs, float).reshape(-1, 3, 3)
    points = np.ascontiguousarray(points, float)
    out = np.empty((len(Hs), len(points), 2))
    marker_kernel.plane_points_px(Hs, points, float(scale), camera.K, camera.dist14, out)
    return out


@functools.lru_cache(maxsize=None)
def _outline_points(m: int) -> np.ndarray:
    """(16,3) homogeneous marker points around [-1, m+1]^2, in order (``EdgeRefiner.outlines``)."""
    a = np.linspace(-1.0, m + 1.0, 5)[:-1]
    back = m - a                                   # the same points the other way, from m + 1
    lo, hi = np.full(4, -1.0), np.full(4, m + 1.0)
    uv = np.concatenate([np.c_[a, lo], np.c_[hi, a], np.c_[back, hi], np.c_[lo, back]])
    return np.c_[uv, np.ones(len(uv))]


@functools.lru_cache(maxsize=None)
def _corner_points(m: int) -> np.ndarray:
    """(4,3) homogeneous marker corners TL TR BR BL of an m-module marker."""
    return np.c_[UNIT_SQUARE * m, np.ones(4)]


def homographies(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """(n,3,3) homographies mapping the four points ``src`` (4,2) onto each ``dst`` (n,4,2), h33 = 1."""
    dst = np.ascontiguousarray(dst, float).reshape(-1, 4, 2)
    out = np.empty((len(dst), 3, 3))
    marker_kernel.homographies(np.ascontiguousarray(src, float), dst, out)
    return out
