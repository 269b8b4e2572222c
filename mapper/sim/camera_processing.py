"""What a real camera does to the light after the lens: a colour filter mosaic, sensor noise in the raw data,
white balance, demosaicing, a tone curve, sharpening and compression. The simulator's default is a webcam.

Why: the linear sensor of the renderer alone is a camera no one owns. Through a consumer camera's tone curve
the blurred profile of an edge turns asymmetric and every edge fitted as a plain blurred step moves towards
the dark side (on the thesis's webcam geometry: -8500 ppm of marker perimeter, a map 60 times worse), so
every figure the toolkit reports must be measured through processing like this.

Order (as in a camera's image signal processor): linear irradiance (DN of 255 at full scale) -> Bayer
mosaic (RGGB; each site sees its channel's sensitivity) -> read and shot noise, raw quantised to
``raw_bits`` -> white balance gains (with a small error: real gains are estimated) -> demosaic (OpenCV's
bilinear, edge-aware or VNG) -> tone curve per channel -> unsharp mask on the luma -> 8-bit BGR. The
compression (MJPG/JPEG at ``jpeg_quality``, or H.264 at ``h264_crf``: ``encoders``) happens where the frame
is written; ``jpeg_roundtrip`` gives the JPEG in memory. Rolling shutter is a property of the exposure and
lives in the simulator (``rolling_shutter_ms``).

Named profiles (``PROFILES``): ``linear`` (the renderer's linear grey sensor, no processing: the old default),
``webcam`` (gamma 2.2 with a black pedestal, bilinear demosaic, moderate sharpening, MJPG quality 80),
``phone`` (sRGB curve with an S-shaped contrast boost, edge-aware demosaic, strong sharpening, JPEG 90),
``filmic`` (a filmic toe-and-shoulder curve, VNG demosaic, light sharpening, quality 70) and ``random``
(every parameter drawn from wide ranges, the curve a random monotone spline on top: a camera nobody tuned for).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Literal, get_args

import numpy as np

Curve = Literal["linear", "power", "srgb", "filmic", "spline"]
Demosaic = Literal["none", "bilinear", "edge_aware", "vng"]
PROFILE_NAMES = ("linear", "webcam", "phone", "filmic", "random")
SENSITIVITY_RGB = (0.55, 1.0, 0.75)     # raw response of the R, G, B sites to white light (G strongest)


@dataclass(frozen=True)
class ToneCurve:
    """A monotone map from linear [0,1] to encoded [0,1].

    kind: ``linear``; ``power`` (x^(1/gamma)); ``srgb`` (the sRGB transfer function); ``filmic`` (Hable's
    toe-and-shoulder curve, white point ``white``); ``spline`` (``power`` then a monotone piecewise-linear
    map through ``knots``). Then an S-shaped contrast boost of strength ``contrast`` (0 = none), then the
    black pedestal: out = pedestal + (1 - pedestal) * curve.
    """

    kind: Curve = "linear"
    gamma: float = 2.2
    pedestal: float = 0.0
    contrast: float = 0.0
    white: float = 4.0
    knots: tuple[float, ...] = ()           # values at equally spaced inputs 0..1, increasing, 0 and 1 at the ends

    def __post_init__(self):
        if self.kind not in get_args(Curve):
            raise ValueError(f"tone curve kind must be one of {', '.join(get_args(Curve))}, got {self.kind!r}")

    def __call__(self, x: np.ndarray) -> np.ndarray:
        x = np.clip(np.asarray(x, np.float64), 0.0, 1.0)
        if self.kind == "linear":
            y = x
        elif self.kind == "power":
            y = x ** (1.0 / self.gamma)
        elif self.kind == "srgb":
            y = np.where(x <= 0.0031308, 12.92 * x, 1.055 * x ** (1 / 2.4) - 0.055)
        elif self.kind == "filmic":
            y = _hable(x * self.white) / _hable(np.float64(self.white))
        else:
            y = x ** (1.0 / self.gamma)
            k = np.asarray(self.knots, float)
            y = np.interp(y, np.linspace(0.0, 1.0, len(k)), k)
        if self.contrast:
            # a smooth S about mid-grey, still monotone for contrast < 1
            s = 0.5 - 0.5 * np.cos(np.pi * y)
            y = (1.0 - self.contrast) * y + self.contrast * s
        return self.pedestal + (1.0 - self.pedestal) * y


def _hable(x):
    A, B, C, D, E, F = 0.15, 0.50, 0.10, 0.20, 0.02, 0.30
    return ((x * (A * x + C * B) + D * E) / (x * (A * x + B) + D * F)) - E / F


@dataclass(frozen=True)
class CameraProcessing:
    """One camera's processing (see the module docstring). ``bayer`` False keeps a grey sensor."""

    name: str
    tone: ToneCurve = field(default_factory=ToneCurve)
    bayer: bool = False
    demosaic: Demosaic = "none"
    wb_error: float = 0.0                   # RMS relative error of each white-balance gain
    raw_bits: int = 10
    sharpen_amount: float = 0.0
    sharpen_sigma_px: float = 1.0
    jpeg_quality: int = 92
    h264_crf: int | None = None             # H.264 at this CRF instead of MJPEG (``encoders``)
    rolling_shutter_ms: float = 0.0         # row readout time top to bottom (0: global shutter)

    def __post_init__(self):
        if self.demosaic not in get_args(Demosaic):
            raise ValueError(f"demosaic must be one of {', '.join(get_args(Demosaic))}, got {self.demosaic!r}")
        if self.bayer == (self.demosaic == "none"):
            raise ValueError("a Bayer sensor needs a demosaic method, a grey sensor none")

    @property
    def is_linear(self) -> bool:
        return self.tone.kind == "linear" and not self.bayer and self.sharpen_amount == 0.0

    def describe(self) -> str:
        t = self.tone
        curve = {"linear": "linear", "power": f"gamma {t.gamma:g}", "srgb": "sRGB", "filmic": "filmic",
                 "spline": f"random spline (gamma {t.gamma:.2f})"}[t.kind]
        parts = [curve + (f", pedestal {t.pedestal:.3f}" if t.pedestal else "")
                 + (f", contrast {t.contrast:.2f}" if t.contrast else "")]
        if self.bayer:
            parts.append(f"Bayer, {self.demosaic.replace('_', '-')} demosaic")
        if self.sharpen_amount:
            parts.append(f"unsharp mask {self.sharpen_amount:g} at {self.sharpen_sigma_px:g} px")
        parts.append(f"JPEG quality {self.jpeg_quality}" if self.h264_crf is None else f"H.264 CRF {self.h264_crf}")
        if self.rolling_shutter_ms:
            parts.append(f"rolling shutter {self.rolling_shutter_ms:g} ms")
        return f"{self.name}: " + ", ".join(parts)

    def apply(self, linear_dn: np.ndarray, rng: np.random.Generator, *, noise_sigma_dn: float,
              shot_noise_dn: float, wb_gains: np.ndarray | None = None) -> np.ndarray:
        """Linear irradiance (H,W) in DN (255 = full scale), noise-free -> the camera's 8-bit output image:
        (H,W) grey for a grey sensor, else (H,W,3) BGR. ``wb_gains`` (3,): this video's white-balance
        gains relative to the exact ones (``draw_wb_gains``); exact when None."""
        from mapper.sim.sensor import quantize, sensor_noise

        if self.is_linear:
            return quantize(sensor_noise(linear_dn, rng, sigma_dn=noise_sigma_dn, shot_dn=shot_noise_dn))
        import cv2

        H, W = linear_dn.shape
        if self.bayer:
            sens = _mosaic(np.asarray(SENSITIVITY_RGB, np.float32), H, W)
            raw = sensor_noise((linear_dn * sens).astype(np.float32), rng, sigma_dn=noise_sigma_dn,
                               shot_dn=shot_noise_dn)
            full = float(2 ** self.raw_bits - 1)
            raw_q = np.clip(np.rint(raw * (full / 255.0)), 0, full)
            g = 1.0 / np.asarray(SENSITIVITY_RGB) * (np.ones(3) if wb_gains is None else wb_gains)
            balanced = np.clip(raw_q * _mosaic(g.astype(np.float32), H, W), 0, full).astype(np.uint16)
            code = {"bilinear": cv2.COLOR_BayerRG2BGR, "edge_aware": cv2.COLOR_BayerRG2BGR_EA,
                    "vng": cv2.COLOR_BayerRG2BGR_VNG}[self.demosaic]
            if self.demosaic == "vng":      # OpenCV's VNG takes 8-bit mosaics only
                scale = 255.0 / full
                rgb = cv2.cvtColor(np.clip(np.rint(balanced * scale), 0, 255).astype(np.uint8), code)
                lin = rgb.astype(np.float32) / 255.0
            else:
                lin = cv2.cvtColor(balanced, code).astype(np.float32) / full
        else:
            lin = (sensor_noise(linear_dn, rng, sigma_dn=noise_sigma_dn, shot_dn=shot_noise_dn) / 255.0)[..., None]
        enc = self.tone(lin).astype(np.float32)
        if self.sharpen_amount:
            enc = _unsharp_luma(enc, self.sharpen_amount, self.sharpen_sigma_px)
        out = np.clip(np.rint(enc * 255.0), 0, 255).astype(np.uint8)
        return out if self.bayer else out[..., 0]

    def draw_wb_gains(self, rng: np.random.Generator) -> np.ndarray:
        """(3,) the white-balance error of one video: gains relative to the exact ones."""
        return np.exp(rng.normal(0.0, self.wb_error, 3)) if self.wb_error else np.ones(3)


def _mosaic(per_channel_rgb: np.ndarray, H: int, W: int) -> np.ndarray:
    """(H,W) value of each Bayer site, RGGB: R at (even row, even col), B at (odd, odd), G elsewhere."""
    r, g, b = per_channel_rgb
    out = np.full((H, W), g, np.float32)
    out[0::2, 0::2] = r
    out[1::2, 1::2] = b
    return out


def _unsharp_luma(enc: np.ndarray, amount: float, sigma_px: float) -> np.ndarray:
    """Unsharp mask on the luma only (as camera ISPs do): Y + amount (Y - blur(Y)), colour kept."""
    import cv2

    if enc.shape[-1] == 1:
        y = enc[..., 0]
        return (y + amount * (y - cv2.GaussianBlur(y, (0, 0), sigma_px)))[..., None]
    w = np.array([0.114, 0.587, 0.299], np.float32)          # BGR -> luma (BT.601)
    y = enc @ w
    dy = amount * (y - cv2.GaussianBlur(y, (0, 0), sigma_px))
    return enc + dy[..., None]


def jpeg_roundtrip(img: np.ndarray, quality: int) -> np.ndarray:
    """The grey image a decoder's luma plane gives after JPEG at ``quality`` (4:2:0 for colour)."""
    import cv2

    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise RuntimeError("JPEG encoding failed")
    return cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE)


def random_camera(rng: np.random.Generator, name: str = "random") -> CameraProcessing:
    """A camera drawn from wide ranges of every parameter, its tone curve a random monotone spline."""
    gamma = float(rng.uniform(1.5, 2.8))
    k = 9
    steps = rng.gamma(4.0, 1.0, k - 1)
    knots = np.r_[0.0, np.cumsum(steps) / steps.sum()]
    knots = 0.5 * knots + 0.5 * np.linspace(0, 1, k)        # a perturbation of the power law, not a new curve
    tone = ToneCurve("spline", gamma=gamma, pedestal=float(rng.uniform(0.0, 0.1)),
                     contrast=float(rng.uniform(0.0, 0.5)), knots=tuple(float(v) for v in knots))
    demosaic = str(rng.choice(["bilinear", "edge_aware", "vng"]))
    return CameraProcessing(name, tone, bayer=True, demosaic=demosaic, wb_error=float(rng.uniform(0.0, 0.06)),
                            sharpen_amount=float(rng.choice([0.0, rng.uniform(0.2, 1.5)])),
                            sharpen_sigma_px=float(rng.uniform(0.6, 1.6)), jpeg_quality=int(rng.integers(60, 96)))


PROFILES: dict[str, CameraProcessing] = {
    "linear": CameraProcessing("linear"),
    "webcam": CameraProcessing("webcam", ToneCurve("power", gamma=2.2, pedestal=16 / 255), bayer=True,
                               demosaic="bilinear", wb_error=0.03, sharpen_amount=0.6, sharpen_sigma_px=1.0,
                               jpeg_quality=80),
    "phone": CameraProcessing("phone", ToneCurve("srgb", contrast=0.35), bayer=True, demosaic="edge_aware",
                              wb_error=0.02, sharpen_amount=1.2, sharpen_sigma_px=0.8, jpeg_quality=90),
    "filmic": CameraProcessing("filmic", ToneCurve("filmic", white=4.0, pedestal=0.02), bayer=True,
                               demosaic="vng", wb_error=0.04, sharpen_amount=0.3, sharpen_sigma_px=1.3,
                               jpeg_quality=70),
}


def camera_profile(name: str, rng: np.random.Generator | None = None, *,
                   rolling_shutter_ms: float | None = None) -> CameraProcessing:
    """A named profile; ``random`` draws one from ``rng``. ``rolling_shutter_ms`` overrides the readout."""
    from ramdesign.errors import UserError

    if name == "random":
        if rng is None:
            raise ValueError("the random camera profile needs a generator")
        prof = random_camera(rng)
    elif name in PROFILES:
        prof = PROFILES[name]
    else:
        raise UserError(f"unknown camera profile {name!r}: choose one of {', '.join(PROFILE_NAMES)}")
    if rolling_shutter_ms is not None:
        if not (math.isfinite(rolling_shutter_ms) and rolling_shutter_ms >= 0):
            raise UserError(f"--rolling-shutter-ms must be 0 or more, got {rolling_shutter_ms:g}")
        prof = replace(prof, rolling_shutter_ms=float(rolling_shutter_ms))
    return prof
