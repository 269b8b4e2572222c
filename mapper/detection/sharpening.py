"""The camera's sharpening, an unsharp mask, measured from a video's own marker edges, for the edge fit to model.

Why: nearly every consumer camera sharpens its image after the tone curve (out = y + k (y - G_s * y)), and the edge
fit's blurred step a + b Phi(u / sigma) has no overshoot: through a mask the fitted edges move with where each edge
falls between pixels and with its neighbours' ringing, by an amount no frame's noise shows. So the mask goes into
the model (a Gaussian mask on a straight edge acts along its normal alone: the profile is a + b ((1 + k) Phi(u /
sigma) - k Phi(u / sqrt(sigma^2 + s^2))), ``edgefit_kernel.normal_equations``). With the mask this measures, the
450-frame orbits' maps came closer to the truth on all six sharpened cameras (webcam 0.0058 -> 0.0038 mm, phone
0.0064 -> 0.0037, filmic 0.0043 -> 0.0040, held-out seed 34 0.0048 -> 0.0045, seed 35 0.0019 -> 0.0017, seed 36
0.0047 -> 0.0045 mm; their 2-sigma coverage the same or higher on five, seed 34 87 -> 92 %, seed 36 88 -> 87 %),
and the static stations' corner biases fell on all six (0.028-0.046 -> 0.026-0.037 px RMS); the stations'
barycentres, a signed sum of a few markers' biases, moved both ways (phone's worst 0.033 -> 0.055 mm, seed 36's
0.097 -> 0.061 mm; docs/benchmarks.md). Undoing the mask on the pixels instead (its exact inverse, a scratch study
there) helped four of the maps more and made two worse (seed 36 0.0047 -> 0.0067 mm): unsharpened, the edges of
small and grazing markers are too soft for the fit's window, and a sharpened edge modelled as one keeps its
steepness.

How: ``estimate`` refines the first MAX_MARKERS markers of a video's first frames (those ``site_blur`` measures
from) with the sites' blurs alike, under no mask and a grid of masks (amount, sigma), and keeps the mask whose
edges fit with the least squared residual, if it is MIN_GAIN better than none. The residual pins down the
mask's boost of low frequencies, about k s^2, much better than k and s apart: a valley along it, within which
the maps are the same (seed 34's true mask 0.0042 mm, two other points of its valley 0.0043 and 0.0044 mm; seed
36 0.0045 mm at all three), so what is reported is one point of the valley (seed 34's 1.30 at 1.01 px found as
1.36 at 0.90, the simulated webcam's 0.6 at 1.0 as 2.5 at 0.6). The gain is 4-30 % on the sharpened orbits'
first frames and 2.1-25 % on their far stations', and 0-0.5 % on every camera that does not sharpen (the linear
sensor, five random cameras without a mask): those keep the plain step, and so do a grey sensor's or a camera's
whose sharpening no mask of the grid resembles.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mapper.detection.edge_groups import N_BLUR

AMOUNTS = (0.25, 0.5, 1.0, 1.5, 2.5)   # the grid of masks tried: amounts k ...
SIGMAS_PX = (0.6, 0.9, 1.3)            # ... and blurs s (px), then k refined along the best s
MIN_GAIN = 0.01                        # the edges' squared residuals must fall by this share to model a mask
MIN_EDGES = 40                         # fewer edges fitted under every mask: no estimate
MAX_MARKERS = 12                       # markers of the first frames refined under each mask (150-200 edges:
                                       # the six frames of a station video hold 30-40, and take 3x as long)


@dataclass(frozen=True)
class Sharpening:
    """An unsharp mask out = y + amount (y - G_sigma * y), as the edge fit models it (amount 0: none);
    gain: how much smaller the sample edges' squared residuals are with it than with none; edges and frames
    it was measured on."""

    amount: float
    sigma_px: float
    gain: float
    edges: int
    frames: int

    @property
    def modelled(self) -> bool:
        return self.amount > 0.0

    def as_json(self) -> dict:
        return {"modelled": self.modelled, "amount": round(self.amount, 3), "sigma_px": round(self.sigma_px, 3),
                "edge_residual_gain": round(self.gain, 4), "edges": self.edges, "frames": self.frames}

    def describe(self) -> str:
        if self.edges < MIN_EDGES:
            return (f"sharpening: too few edges in the first {self.frames} frames to measure ({self.edges}), "
                    f"taken as none")
        if not self.modelled:
            return (f"sharpening: none found (on {self.edges} edges of {self.frames} frames no unsharp mask fits "
                    f"them {100 * MIN_GAIN:.0f} % better)")
        return (f"sharpening: an unsharp mask of about {self.amount:.2f} at {self.sigma_px:.2f} px, modelled in the "
                f"corner fit (on {self.edges} edges of {self.frames} frames, their residuals "
                f"{100 * self.gain:.0f} % smaller)")


def estimate(refiner, samples) -> Sharpening:
    """The mask from (gray, ids, corners (n,4,2) px) of a video's first frames (module docstring), refining
    their first MAX_MARKERS markers."""
    samples, left = [s for s in samples if len(s[1])], MAX_MARKERS
    for j, (g, ids, c) in enumerate(samples):
        samples[j], left = (g, ids[:left], c[:left]), left - min(left, len(ids))
    samples = [s for s in samples if len(s[1])]
    frames = len(samples)
    flat = np.zeros((N_BLUR, 3))             # the sites alike: their own blurs are measured after this

    def rss_of(masks):
        """Each mask's (amount, sigma) refinements of every sample."""
        out = refiner.measure_each((*samples[i], {"site_var": flat, "usm": np.array([k, s * s])})
                                   for k, s in masks for i in range(frames))
        return [out[j * frames:(j + 1) * frames] for j in range(len(masks))]

    masks = [(0.0, 1.0)] + [(k, s) for s in SIGMAS_PX for k in AMOUNTS]
    runs = rss_of(masks)
    both = [np.logical_and.reduce([r[i].ok for r in runs]) for i in range(frames)]
    edges = int(sum((runs[0][i].edge_rss[both[i]] > 0).sum() for i in range(frames)))
    if edges < MIN_EDGES:
        return Sharpening(0.0, 0.0, 0.0, edges, frames)

    def total(run):
        return sum(float(run[i].edge_rss[both[i]].sum()) for i in range(frames))

    cost = {m: total(r) for m, r in zip(masks, runs)}
    base = cost[masks[0]]
    k, s = min(cost, key=cost.get)
    if k > 0.0:
        # the vertex of the parabola through the best amount and its neighbours on its sigma's row
        row = [0.0, *AMOUNTS]
        j = row.index(k)
        if 0 < j < len(row) - 1:
            xs = np.array(row[j - 1:j + 2])
            ys = np.array([cost[(x, s) if x else masks[0]] for x in xs])
            a, b, _ = np.polyfit(xs, ys, 2)
            if a > 0:
                kv = float(np.clip(-b / (2 * a), xs[0], xs[2]))
                run = rss_of([(kv, s)])[0]
                if all((r.ok | ~b_).all() for r, b_ in zip(run, both)):     # the same markers refined
                    cost[(kv, s)] = total(run)
                    k, s = min(cost, key=cost.get)
    gain = 1.0 - cost[(k, s)] / base if base > 0 else 0.0
    if k == 0.0 or gain < MIN_GAIN:
        return Sharpening(0.0, 0.0, max(gain, 0.0), edges, frames)
    return Sharpening(float(k), float(s), float(gain), edges, frames)
