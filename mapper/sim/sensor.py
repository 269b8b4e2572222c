"""Camera image effects, each optional and driven by a generator passed in: the sensor side of the simulator.

All functions take and return float32 images in digital numbers (0..255 scale) unless stated.
"""

from __future__ import annotations

import math

import numpy as np


def vignetting(img: np.ndarray, strength: float) -> np.ndarray:
    """Multiply by 1 - strength * (r / r_corner)^2, r from the image centre."""
    if strength <= 0:
        return img
    H, W = img.shape
    yy, xx = np.ogrid[0:H, 0:W]
    r2 = ((xx - (W - 1) / 2) ** 2 + (yy - (H - 1) / 2) ** 2) / (((W - 1) / 2) ** 2 + ((H - 1) / 2) ** 2)
    return img * (1.0 - strength * r2).astype(np.float32)


def optical_blur(img: np.ndarray, sigma_px: float) -> np.ndarray:
    """Gaussian point spread of standard deviation ``sigma_px``."""
    import cv2

    if sigma_px <= 0.05:
        return img
    return cv2.GaussianBlur(img, (0, 0), sigma_px, borderType=cv2.BORDER_REPLICATE)


def motion_blur(img: np.ndarray, dx_px: float, dy_px: float) -> np.ndarray:
    """Box blur along the image motion (dx, dy) during the exposure (a line kernel, area-normalised)."""
    import cv2

    L = math.hypot(dx_px, dy_px)
    if L < 0.3:
        return img
    n = int(math.ceil(L)) * 2 + 3
    ss = 8
    k = np.zeros((n * ss, n * ss), np.float32)
    c = (n * ss - 1) / 2
    cv2.line(k, (int(round(c - dx_px * ss / 2)), int(round(c - dy_px * ss / 2))),
             (int(round(c + dx_px * ss / 2)), int(round(c + dy_px * ss / 2))), 1.0, ss, cv2.LINE_AA)
    k = cv2.resize(k, (n, n), interpolation=cv2.INTER_AREA)
    k /= k.sum()
    return cv2.filter2D(img, -1, k, borderType=cv2.BORDER_REPLICATE)


def sensor_noise(img: np.ndarray, rng: np.random.Generator, *, sigma_dn: float, shot_dn: float) -> np.ndarray:
    """Add read noise (sigma_dn) and signal-dependent shot noise (variance shot_dn * signal)."""
    if sigma_dn <= 0 and shot_dn <= 0:
        return img
    var = sigma_dn ** 2 + shot_dn * np.clip(img, 0, None)
    return img + rng.standard_normal(img.shape, dtype=np.float32) * np.sqrt(var).astype(np.float32)


def quantize(img: np.ndarray) -> np.ndarray:
    """Round to 8-bit digital numbers."""
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def occluder_mask(shape: tuple[int, int], rng: np.random.Generator, around_px: np.ndarray) -> np.ndarray:
    """(H, W) float32 coverage of a random finger/cable-like occluder crossing the box ``around_px``.

    around_px: (x0, y0, x1, y1) region the occluder should cross (the target's image).
    """
    import cv2

    H, W = shape
    m = np.zeros((H, W), np.float32)
    x0, y0, x1, y1 = around_px
    cx, cy = rng.uniform(x0, x1), rng.uniform(y0, y1)
    a = rng.uniform(0, np.pi)
    L = max(x1 - x0, y1 - y0)
    p = (cx - L * np.cos(a), cy - L * np.sin(a))
    q = (cx + rng.uniform(0.1, 0.6) * L * np.cos(a), cy + rng.uniform(0.1, 0.6) * L * np.sin(a))
    width = float(rng.uniform(0.04, 0.12) * L)
    cv2.line(m, (int(p[0] * 16), int(p[1] * 16)), (int(q[0] * 16), int(q[1] * 16)), 1.0, max(1, int(width)),
             cv2.LINE_AA, shift=4)
    return m
