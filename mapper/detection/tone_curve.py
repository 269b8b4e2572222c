"""The camera's tone curve, measured from a video's own marker edges and undone before the edge fit
(``ram estimate --tone-curve``; experimental, off by default).

Why: the tone-invariant fit (``corners``) takes out the shift a tone curve gives every edge towards black,
but not all of what the curve does: through one it leaves each marker's corners 0.02 px off, the same in
every frame of a static pose, and at a station whose markers are small or oblique that is 0.2-0.4 mm of
barycentre (``bench/bench_ablation.py``: gamma 2.2 alone 0.18 mm, the phone's sRGB-with-contrast 0.22 mm,
against 0.056 mm on the linear sensor). Undoing the simulator's true curve before the fit brings those to
0.05 mm, and so does undoing this measurement of it.

How: after a tone-invariant refinement of the first frames, each refined marker's homography says where
each of its edges truly is (its lines are the tone-free ones); in linear light an edge across those lines
is a symmetric blurred step a + b Phi(z / sigma). So the grey levels V of every edge's pixels, at signed
distances z from its line, are fitted as V = lo + (hi - lo) G(a + b Phi(z / sigma)), with a, b, sigma per
edge and one monotone curve G for all, log G' a Legendre polynomial of degree DEGREE (smooth, monotone by
construction, no knots to place), G(0) = 0 and G(1) = 1. The refiner then fits each pixel's level through
G's inverse (a 256-entry table, ``refine_kernel.refine_marker``), weighted by G's slope there (``weights_of``:
the noise and the compression's errors were added to the grey levels, and undoing the curve stretches them;
unweighted, webcam's worst station came to 0.109 mm, weighted 0.089 mm). The curve is modelled only on
evidence: the edges'
residuals fall by MIN_GAIN or more (linear sensor: 2.56 -> 2.55 DN, not modelled; gamma 2.2: 10.2 -> 4.7
DN), and through it the tone-invariant fit's bias towards black falls to half or less (it does to 3-8 %
on the simulated profiles). Against the simulator's true curves the measured one is within 0.03-0.07 of
the range (``tests/test_tone_curve.py``).

Why not by default: on the two simulated cameras drawn at random (strong S-shaped contrast, JPEG quality
61-69) tracking got worse, with the simulator's true curve undone as with the measured one (random 21's worst
station 0.054 -> 0.207 mm with the true curve, unweighted); what a camera does after its curve (JPEG's
ringing, an unsharp mask) is not a blurred step through it. See docs/benchmarks.md for where it helps.

Written here with scipy's least_squares over G's few coefficients, each evaluation solving every edge's
(a, b, log sigma) by vectorised Gauss-Newton (variable projection): a general sparse solver over all the
edges' parameters at once would be slower and no more exact.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np

from mapper.camera.rays import undistort_pixels
from mapper.detection.corners import UNIT_SQUARE, homographies
from mapper.detection.edge_groups import classify_points, marker_line

if TYPE_CHECKING:
    from mapper.detection.corners import EdgeRefiner, Refinement

DEGREE = 4              # log G' as a Legendre polynomial of this degree over [0, 1]
GRID = 257              # G tabulated on this many points of [0, 1]
PIXELS_PER_EDGE = 60    # pixels of an edge the fit takes (spread along and across it)
MAX_EDGES = 160         # edges the fit takes, spread over the samples (more add time, not accuracy)
OUTLIER_FACTOR = 3.0    # edges whose residual is this many times the median are left out
MAX_EVALUATIONS = 60    # of the cost, in the curve's least squares (a well-posed fit takes 10-20)
MIN_EDGE_PIXELS = 20
MIN_EDGES = 40
RIDGE = 1e-3            # x pixels, on G's coefficients: a curve only as bent as the edges need
MIN_GAIN = 0.1          # the curve is modelled when the edges' RMS residual falls by this share or more
MAX_BIAS_LEFT = 0.5     # ... and the tone-invariant fit's bias towards black to this share or less
INNER_ITERATIONS = 3


class _Curve:
    """G on [0, 1] (linear light -> encoded, both normalised) from the Legendre coefficients of log G'
    (without the constant, which the normalisation fixes)."""

    def __init__(self, coef: np.ndarray):
        from numpy.polynomial import legendre

        self.L = np.linspace(0.0, 1.0, GRID)
        d = np.exp(legendre.legval(2.0 * self.L - 1.0, np.r_[0.0, coef]))
        cum = np.r_[0.0, np.cumsum(0.5 * (d[1:] + d[:-1]))]
        self.G, self.dG = cum / cum[-1], d / cum[-1] * (GRID - 1)

    def __call__(self, L: np.ndarray) -> np.ndarray:
        Lc = np.clip(L, 0.0, 1.0)
        return np.interp(Lc, self.L, self.G) + (L - Lc) * np.where(L > 1.0, self.dG[-1], self.dG[0])

    def slope(self, L: np.ndarray) -> np.ndarray:
        return np.interp(np.clip(L, 0.0, 1.0), self.L, self.dG)

    def inverse(self, t: np.ndarray) -> np.ndarray:
        f = np.interp(t, self.G, self.L)
        f = np.where(t < 0.0, t / self.dG[0], f)
        return np.where(t > 1.0, 1.0 + (t - 1.0) / self.dG[-1], f)


@dataclass(frozen=True)
class ToneCurveFit:
    """What was measured: coefficients of log G' (DEGREE,), the grey range [lo_dn, hi_dn] it spans, the
    edges and frames it comes from, the edges' RMS residual (DN) with the curve straight and with it fitted,
    and whether it is modelled (``MIN_GAIN``)."""

    coefficients: np.ndarray
    lo_dn: float
    hi_dn: float
    edges: int
    frames: int
    residual_straight_dn: float
    residual_dn: float
    bias_px: float = 0.0                  # the tone-invariant fit's mean bias per side, grey levels as they are
    bias_through_px: float | None = None  # and through the curve (None: not tried)

    @property
    def modelled(self) -> bool:
        fits = (self.edges >= MIN_EDGES and self.residual_straight_dn > 0
                and self.residual_dn <= (1.0 - MIN_GAIN) * self.residual_straight_dn)
        return fits and (self.bias_through_px is None or self.bias_through_px <= MAX_BIAS_LEFT * self.bias_px)

    @functools.cached_property
    def lut(self) -> np.ndarray:
        """(256,) the level the edge fit sees for each grey level: lo + (hi - lo) G^-1((V - lo) / (hi - lo)),
        so that levels keep their range in DN; empty when not modelled (the grey levels as they are). Kept:
        every frame's refinement reads it."""
        if not self.modelled:
            return np.zeros(0)
        t = np.clip((np.arange(256.0) - self.lo_dn) / (self.hi_dn - self.lo_dn), 0.0, 1.0)
        return self.lo_dn + (self.hi_dn - self.lo_dn) * _Curve(self.coefficients).inverse(t)

    @functools.cached_property
    def weights(self) -> np.ndarray:
        """(256,) ``weights_of`` the lut (empty when not modelled)."""
        return weights_of(self.lut) if self.lut.size else np.zeros(0)

    def linear_level(self, dn: float) -> float:
        """The linearised level of grey level ``dn`` as a share of the range (0 at lo_dn, 1 at hi_dn)."""
        return float(_Curve(self.coefficients).inverse(np.array((dn - self.lo_dn) / (self.hi_dn - self.lo_dn))))

    def as_json(self) -> dict:
        return {"modelled": self.modelled, "legendre_log_slope": np.round(self.coefficients, 4).tolist(),
                "range_dn": [round(self.lo_dn, 1), round(self.hi_dn, 1)], "edges": self.edges,
                "frames": self.frames, "residual_straight_dn": round(self.residual_straight_dn, 3),
                "residual_dn": round(self.residual_dn, 3), "bias_px": round(self.bias_px, 4),
                "bias_through_px": None if self.bias_through_px is None else round(self.bias_through_px, 4),
                "mid_grey_linear": round(self.linear_level(0.5 * (self.lo_dn + self.hi_dn)), 4)}

    def describe(self) -> str:
        if self.edges < MIN_EDGES:
            return (f"tone curve: not measured ({self.edges} edges in {self.frames} frames, {MIN_EDGES} needed); "
                    "grey levels taken as linear")
        mid = self.linear_level(0.5 * (self.lo_dn + self.hi_dn))
        if self.modelled:
            what = "undone before the corner fit"
        elif self.bias_through_px is not None:
            what = f"not modelled (through it the edges still lean towards black by {self.bias_through_px:.3f} px)"
        else:
            what = "not modelled (the edges fit no better)"
        return (f"tone curve: mid-grey is {mid:.2f} of the way in linear light (0.50: linear), {what} (on "
                f"{self.edges} edges of {self.frames} frames, residual {self.residual_straight_dn:.2f} -> "
                f"{self.residual_dn:.2f} DN)")


def weights_of(lut: np.ndarray) -> np.ndarray:
    """(256,) the square root of each grey level's weight through ``lut``: 1 / d lut / dV, so that the fit's
    residuals stay in grey levels, where the sensor's noise and the compression's errors were added (undoing
    a curve stretches them by its slope: fitted unweighted, the stretched levels would rule the fit)."""
    slope = np.gradient(np.asarray(lut, float))
    return 1.0 / np.maximum(slope, 0.05 * max(float(np.median(slope)), 1e-9))


def edge_samples(refiner: "EdgeRefiner", gray: np.ndarray, ids: np.ndarray, r: "Refinement"):
    """[(z px, V, sigma px)] for each fitted edge of each marker ``r`` refined: up to PIXELS_PER_EDGE of its
    pixels (``group_table`` through the refined homography), z their signed distance from its line (towards
    white), V their grey levels, sigma its fitted blur."""
    cam, m = refiner.camera, refiner.dictionary.modules
    fx = float(cam.K[0, 0])
    out = []
    for i in np.flatnonzero(r.ok):
        cu = undistort_pixels(cam, r.corners[i]) * fx
        Hi = np.linalg.inv(homographies(UNIT_SQUARE * m, cu[None])[0])
        pad = 2.0 * r.module_px[i] + 2.0
        lo = np.maximum(np.floor(r.corners[i].min(axis=0) - pad).astype(int), 0)
        hi = np.minimum(np.ceil(r.corners[i].max(axis=0) + pad).astype(int), [cam.width - 1, cam.height - 1])
        refiner.rays.ensure(np.array([[lo[0], hi[0] + 1, lo[1], hi[1] + 1]]))
        ux = refiner.rays.x[lo[1]:hi[1] + 1, lo[0]:hi[0] + 1].ravel() * fx
        uy = refiner.rays.y[lo[1]:hi[1] + 1, lo[0]:hi[0] + 1].ravel() * fx
        V = gray[lo[1]:hi[1] + 1, lo[0]:hi[0] + 1].ravel().astype(float)
        g, along = np.empty(len(ux), np.int64), np.empty(len(ux))
        classify_points(ux, uy, len(ux), Hi, refiner.group_table(int(ids[i])), m, g, along)
        for gg in range(4 * (m - 1)):
            k = np.flatnonzero(g == gg)
            if len(k) < MIN_EDGE_PIXELS or r.site_pixels[i, gg].sum() == 0:
                continue
            if len(k) > PIXELS_PER_EDGE:
                k = k[np.linspace(0, len(k) - 1, PIXELS_PER_EDGE).astype(int)]
            l = Hi.T @ np.array(marker_line(gg // (m - 1), gg % (m - 1), m))
            z = (l[0] * ux[k] + l[1] * uy[k] + l[2]) / np.hypot(l[0], l[1])
            out.append((z, V[k], float(np.exp(r.log_blur[i, gg, 0]))))   # tied: the first class's blur
    return out


def fit(edges) -> tuple[np.ndarray, float, float, float, float]:
    """G's coefficients, the range [lo, hi] DN, and the RMS residual (DN) straight and fitted."""
    from scipy.optimize import least_squares
    from scipy.special import ndtr

    Z = np.concatenate([e[0] for e in edges])
    V = np.concatenate([e[1] for e in edges])
    E = np.concatenate([np.full(len(e[0]), k) for k, e in enumerate(edges)])
    ne = len(edges)
    lo, hi = np.percentile(V, [0.2, 99.8])
    lo, hi = lo - 0.02 * (hi - lo), hi + 0.02 * (hi - lo)
    T = (V - lo) / (hi - lo)
    start = np.zeros((ne, 3))
    for k, e in enumerate(edges):
        t = (e[1] - lo) / (hi - lo)
        start[k] = np.percentile(t, 5), np.percentile(t, 95) - np.percentile(t, 5), np.log(e[2])

    def per_edge(G: _Curve, p: np.ndarray, iterations: int) -> np.ndarray:
        """Each edge's (a, b, log sigma) under G, by Gauss-Newton on all edges at once."""
        for _ in range(iterations):
            zz = Z / np.exp(p[E, 2])
            P = ndtr(zz)
            L = p[E, 0] + p[E, 1] * P
            r = G(L) - T
            d = G.slope(L)
            J = np.stack([d, d * P, -d * p[E, 1] * np.exp(-0.5 * zz * zz) / np.sqrt(2 * np.pi) * zz], axis=1)
            A = np.empty((ne, 3, 3))
            gv = np.empty((ne, 3))
            for a in range(3):
                gv[:, a] = np.bincount(E, J[:, a] * r, ne)
                for b in range(a, 3):
                    A[:, a, b] = A[:, b, a] = np.bincount(E, J[:, a] * J[:, b], ne)
            step = np.linalg.solve(A + 1e-9 * np.eye(3), gv[..., None])[..., 0]
            p = p - np.c_[step[:, :2], np.clip(step[:, 2], -0.5, 0.5)]
        return p

    def residuals(G: _Curve, p: np.ndarray) -> np.ndarray:
        return (G(p[E, 0] + p[E, 1] * ndtr(Z / np.exp(p[E, 2]))) - T) * (hi - lo)

    straight = _Curve(np.zeros(DEGREE))
    start = per_edge(straight, start, 2 * INNER_ITERATIONS)
    # edges that fit no blurred step (a window on glare, a neighbour's edge) are left out
    rms = np.sqrt(np.bincount(E, residuals(straight, start) ** 2, ne) / np.bincount(E, minlength=ne))
    keep_edge = rms <= OUTLIER_FACTOR * np.median(rms)
    keep = keep_edge[E]
    Z, T, E = Z[keep], T[keep], np.cumsum(keep_edge)[E[keep]] - 1
    start, ne = start[keep_edge], int(keep_edge.sum())
    r0 = residuals(straight, start)

    def cost(c):
        G = _Curve(c)
        return np.r_[residuals(G, per_edge(G, start.copy(), INNER_ITERATIONS)), np.sqrt(RIDGE * len(T)) * c]

    sol = least_squares(cost, np.zeros(DEGREE), method="trf", diff_step=1e-4, max_nfev=MAX_EVALUATIONS)
    return (sol.x, float(lo), float(hi), float(np.sqrt(np.mean(r0 ** 2))),
            float(np.sqrt(np.mean(sol.fun[:len(T)] ** 2))))


def estimate(refiner: "EdgeRefiner", samples) -> ToneCurveFit:
    """The tone curve from (gray, ids, corners (n,4,2) px) of a video's first frames, refined as the refiner
    is (tone-invariant, its pixel sites alike)."""
    samples = [s for s in samples if len(s[1])]
    edges, bias = [], []
    for gray, ids, corners in samples:
        r = refiner.measure(gray, ids, corners, site_var=np.zeros((4, 3)), lut=np.zeros(0))
        edges += edge_samples(refiner, gray, ids, r)
        bias += list(np.abs(r.bias[r.ok]).ravel())
    if len(edges) < MIN_EDGES:
        return ToneCurveFit(np.zeros(DEGREE), 0.0, 255.0, len(edges), len(samples), 0.0, 0.0)
    if len(edges) > MAX_EDGES:
        edges = [edges[k] for k in np.linspace(0, len(edges) - 1, MAX_EDGES).astype(int)]
    coef, lo, hi, r0, r1 = fit(edges)
    out = ToneCurveFit(coef, lo, hi, len(edges), len(samples), r0, r1, float(np.mean(bias)))
    if not out.modelled:
        return out
    # the physical check: in linear light an edge does not lean towards black, so through the right curve
    # the tone-invariant fit's bias per side all but vanishes (0.29-0.48 -> 0.012-0.039 px on the simulated
    # profiles); a curve fitted to something else (a strong sharpening's halos, say) leaves it
    after = []
    for gray, ids, corners in samples:
        r = refiner.measure(gray, ids, corners, site_var=np.zeros((4, 3)), lut=out.lut)
        after += list(np.abs(r.bias[r.ok]).ravel())
    return replace(out, bias_through_px=float(np.mean(after)) if after else out.bias_px)
