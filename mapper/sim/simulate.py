"""Synthetic frames with exact truth: the target model rendered along a trajectory, through the sensor effects
and a camera's processing (``camera_processing``: a webcam's by default).

``SimConfig`` holds every knob (frozen); ``Simulator`` renders frame k deterministically from the config's
seed, so the same config gives the same frames and truth.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Iterator, Literal, get_args

import numpy as np

from ramdesign.errors import UserError
from ramdesign.transforms import invert_T, transform_points

from mapper.sim import sensor as effects
from mapper.sim.background import background_image, environment_texture
from mapper.camera import Camera
from mapper.camera.rays import RayMap
from mapper.sim.camera_processing import PROFILE_NAMES, CameraProcessing, camera_profile
from mapper.sim.render import layers_box, render_layers
from mapper.sim.target import TargetModel
from mapper.sim.trajectory import Trajectory, orbit, stations

Trajectory_ = Literal["orbit", "stations", "handheld"]
TRAJECTORIES = get_args(Trajectory_)
LIGHT_CAM = np.array([-0.3, -0.5, -1.0]) / np.linalg.norm([-0.3, -0.5, -1.0])   # towards the lamp, camera frame


@dataclass(frozen=True)
class SimConfig:
    """Everything that decides a simulated video. Distances in meters, angles in degrees."""

    trajectory: Trajectory_ = "orbit"
    frames: int | None = None         # None: the trajectory's default (orbit/handheld 450, stations 30 each)
    seed: int = 0
    target_seed: int | None = None    # seed of the as-built perturbation; None: ``seed``. The same value in
                                      # two simulations films the same fabricated target twice
    as_built_mm: float = 0.8          # RMS sticker offset
    as_built_deg: float = 0.8         # RMS sticker turn; pocket tilt RMS is half of it
    print_scale: float = 1.0
    distance_m: tuple[float, float] | None = None
    n_stations: int = 5
    noise_sigma_dn: float = 2.0
    shot_noise_dn: float = 0.01       # shot-noise variance per DN of signal
    blur_px: tuple[float, float] = (0.4, 1.0)
    blur_subpixels: int = 3           # the lens's blur applied on n x n sub-pixels, before the pixel integrates
                                      # the light (1: on whole pixels, after it; see ``Simulator.camera_image``)
    exposure_fraction: float = 0.0    # motion blur: share of the frame interval the shutter is open
    vignetting: float = 0.15
    exposure_jitter: float = 0.05
    occluder_prob: float = 0.0
    camera_profile: str = "webcam"    # the camera's processing (camera_processing.PROFILE_NAMES)
    jpeg_quality: int | None = None   # None: the profile's
    h264_crf: int | None = None       # H.264 at this CRF instead of the profile's MJPEG (None: MJPEG)
    rolling_shutter_ms: float | None = None   # None: the profile's (0 in every named profile)
    fps: float = 30.0

    def n_frames(self) -> int:
        if self.frames is not None:
            return self.frames
        return 30 * self.n_stations if self.trajectory == "stations" else 450

    def validate(self) -> "SimConfig":
        if self.trajectory not in TRAJECTORIES:
            raise UserError(f"--trajectory must be one of {', '.join(TRAJECTORIES)}, got {self.trajectory!r}")
        if self.frames is not None and self.frames <= 0:
            raise UserError(f"--frames must be a positive number of frames, got {self.frames}")
        if self.trajectory == "stations" and self.n_frames() < self.n_stations:
            raise UserError(f"--frames {self.n_frames()} is fewer than the {self.n_stations} stations: "
                            "give at least one frame per station")
        if self.jpeg_quality is not None and not (0 < self.jpeg_quality <= 100):
            raise UserError(f"--jpeg-quality must be 1..100, got {self.jpeg_quality}")
        if self.h264_crf is not None and not (0 <= self.h264_crf <= 51):
            raise UserError(f"--h264-crf must be 0..51 (x264's scale: 18 near-lossless, 23 its default, 28 a low "
                            f"bitrate), got {self.h264_crf}")
        if self.camera_profile not in PROFILE_NAMES:
            raise UserError(f"--camera-profile must be one of {', '.join(PROFILE_NAMES)}, got {self.camera_profile!r}")
        if self.rolling_shutter_ms is not None and not (0 <= self.rolling_shutter_ms < 1000.0 / self.fps):
            raise UserError(f"--rolling-shutter-ms must be between 0 and the frame interval, got "
                            f"{self.rolling_shutter_ms:g}")
        if not 1 <= self.blur_subpixels <= 4:
            raise UserError(f"--blur-subpixels must be 1..4, got {self.blur_subpixels}")
        if self.as_built_mm < 0 or self.as_built_deg < 0:
            raise UserError("--as-built-mm and --as-built-deg must not be negative")
        if self.distance_m is not None and not (0 < self.distance_m[0] <= self.distance_m[1]):
            raise UserError(f"--distance-m must be MIN,MAX with 0 < MIN <= MAX, got {self.distance_m}")
        if self.n_stations < 1:
            raise UserError("--stations must be at least 1")
        return self


def make_trajectory(cfg: SimConfig, model: TargetModel, rng: np.random.Generator) -> Trajectory:
    centre = np.array([0.0, 0.0, 0.5 * model.config.geometry.height_mm / 1000.0 * model.scale])
    n = cfg.n_frames()
    if cfg.trajectory == "stations":
        per = max(1, n // cfg.n_stations)
        return stations(per, rng, centre_m=centre, n_stations=cfg.n_stations,
                        distance_m=cfg.distance_m or (1.15, 1.91))
    if cfg.trajectory == "handheld":
        return orbit(n, rng, centre_m=centre, distance_m=cfg.distance_m or (0.45, 0.9), shake_deg=1.2,
                     shake_m=0.004)
    return orbit(n, rng, centre_m=centre, distance_m=cfg.distance_m or (0.45, 0.9))


def check_trajectory(traj: Trajectory, model: TargetModel) -> None:
    """Every camera must sit outside the body, with 2 cm to spare."""
    for k, T in enumerate(traj.T_cam_ram):
        eye = invert_T(T)[:3, 3]
        if model.contains(eye, margin_m=0.02):
            raise UserError(f"frame {k}: the camera would sit inside (or within 2 cm of) the target: "
                            "use a larger --distance-m")


class Simulator:
    """Renders frame k of a configured scene; holds the per-camera ray map and the background texture."""

    def __init__(self, model: TargetModel, camera: Camera, cfg: SimConfig, *, point_samples: int | None = None):
        """point_samples: None renders in closed form; N uses N x N point samples (benchmark baseline)."""
        self.model, self.camera, self.cfg = model, camera, cfg.validate()
        self.point_samples = point_samples
        seeds = np.random.SeedSequence(cfg.seed).spawn(4)
        self._frame_seed = seeds[2]
        cam_rng = np.random.default_rng(seeds[3])
        self.processing: CameraProcessing = camera_profile(cfg.camera_profile, cam_rng,
                                                           rolling_shutter_ms=cfg.rolling_shutter_ms)
        if cfg.jpeg_quality is not None or cfg.h264_crf is not None:
            from dataclasses import replace

            quality = self.processing.jpeg_quality if cfg.jpeg_quality is None else int(cfg.jpeg_quality)
            self.processing = replace(self.processing, jpeg_quality=quality, h264_crf=cfg.h264_crf)
        self._wb_gains = self.processing.draw_wb_gains(cam_rng)
        self.trajectory = make_trajectory(cfg, model, np.random.default_rng(seeds[0]))
        check_trajectory(self.trajectory, model)
        self.rays = RayMap.of(camera)
        self.texture = environment_texture(np.random.default_rng(seeds[1]))
        self.layers = model.layers()
        self.stickers = {f"marker{s.marker_id}": s for s in model.stickers}
        n = len(self.trajectory.T_cam_ram)
        self._gain = 1.0 + cfg.exposure_jitter * np.clip(
            np.cumsum(np.random.default_rng(seeds[1]).normal(0, 0.2, n)) / math.sqrt(n) * 3, -2, 2)

    def __len__(self) -> int:
        return len(self.trajectory.T_cam_ram)

    def shade(self, T_cam_ram: np.ndarray) -> dict[str, float]:
        out = {}
        for layer in self.layers:
            n_cam = T_cam_ram[:3, :3] @ layer.T_ram_layer[:3, 2]
            out[layer.name] = 0.35 + 0.65 * max(0.0, float(-n_cam @ -LIGHT_CAM))
        return out

    def camera_image(self, k: int) -> tuple[np.ndarray, dict]:
        """(what the camera hands its encoder for frame k: (H,W) uint8 grey or (H,W,3) BGR, truth {frame,
        T_cam_ram, corners_px[, station]}). The encoder (``encoders``: MJPG at ``processing.jpeg_quality``, or
        H.264) comes after."""
        cfg = self.cfg
        rng = np.random.default_rng([self._frame_seed.entropy, k])
        T = self.trajectory.T_cam_ram[k]
        rows = self.row_poses(k) if self.processing.rolling_shutter_ms > 0 else None
        n = cfg.blur_subpixels if self.point_samples is None else 1
        R_world_cam = invert_T(self.trajectory.T_cam_world[k])[:3, :3]
        bg = background_image(self.rays, self.texture, R_world_cam)
        corners = self._visible_corners(T, rows)
        occ = None
        if cfg.occluder_prob > 0 and rng.uniform() < cfg.occluder_prob and corners:
            allc = np.vstack(list(corners.values()))
            occ = effects.occluder_mask(bg.shape, rng, np.r_[allc.min(axis=0), allc.max(axis=0)])
            occ_level = float(rng.uniform(0.15, 0.5))
            corners = {mid: c for mid, c in corners.items() if not _quad_touches(occ, c)}
        sigma_px = float(rng.uniform(*cfg.blur_px))
        # the lens blurs the light before each pixel integrates it: blurring the integrated pixels instead
        # (n = 1) gives an edge a profile whose shape depends on where it falls between pixel centres, which
        # no lens does: a marker whose sides lie along the pixel axes then kept 0.013 px of corner bias on
        # the linear sensor and 0.046 px through the webcam's processing, against 0.006 and 0.018 px with
        # n = 3 (``bench/bench_phase_bias.py``; 1D edge fits: 0.03-0.05 px peak to peak over the phase with
        # n = 1, 0.001-0.01 px with n = 3 and with an exact continuous blur). The sub-pixels are rendered
        # only in the box round the target (the blur's reach beyond it): outside, the background is all
        # there is and needs no sub-pixel accuracy.
        box = (0, self.camera.width, 0, self.camera.height) if n == 1 else \
            _grown(layers_box(self.camera, self.layers, T, rows), math.ceil(3.0 * cfg.blur_px[1]) + 2,
                   self.camera.width, self.camera.height)
        img = bg if occ is None else bg * (1 - occ) + occ * occ_level
        if n > 1:
            img = effects.optical_blur(img, sigma_px)
        if box is not None:
            x0, x1, y0, y1 = box
            rays = self.rays.window(*box).subdivided(n)
            value, cover = render_layers(rays, self.layers, T, self.shade(T), point_samples=self.point_samples,
                                         row_poses=None if rows is None else np.repeat(rows[y0:y1], n, axis=0))
            fine = (value + (1.0 - cover) * _repeated(bg[y0:y1, x0:x1], n)).astype(np.float32)
            if occ is not None:
                occ_n = _repeated(occ[y0:y1, x0:x1], n)
                fine = fine * (1 - occ_n) + occ_n * occ_level
            fine = effects.optical_blur(fine, sigma_px * n)
            img[y0:y1, x0:x1] = fine.reshape(y1 - y0, n, x1 - x0, n).mean(axis=(1, 3)) if n > 1 else fine
        img = effects.vignetting(img, cfg.vignetting) * np.float32(235.0 * self._gain[k])
        if cfg.exposure_fraction > 0 or cfg.trajectory == "handheld":
            frac = cfg.exposure_fraction or 0.15
            dx, dy = self._image_motion(k) * frac
            img = effects.motion_blur(img, dx, dy)
        out = self.processing.apply(img, rng, noise_sigma_dn=cfg.noise_sigma_dn, shot_noise_dn=cfg.shot_noise_dn,
                                    wb_gains=self._wb_gains)
        truth = {"frame": k, "T_cam_ram": T.tolist(),
                 "corners_px": {str(mid): c.tolist() for mid, c in sorted(corners.items())}}
        if self.trajectory.station[k] >= 0:
            truth["station"] = int(self.trajectory.station[k])
        return out, truth

    def frame(self, k: int) -> tuple[np.ndarray, dict]:
        """(the grey image (H,W) uint8 a reader of the video gets for frame k, after the camera's compression;
        truth as in ``camera_image``). Through H.264, which predicts each frame from the ones before it, no frame
        has a compression of its own: the frame as processed, uncompressed."""
        from mapper.sim.camera_processing import jpeg_roundtrip

        img, truth = self.camera_image(k)
        if self.processing.h264_crf is not None:
            import cv2

            return (img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)), truth
        return jpeg_roundtrip(img, self.processing.jpeg_quality), truth

    def row_poses(self, k: int) -> np.ndarray:
        """(H,4,4) T_cam_ram of every image row of frame k under the rolling shutter: rows are read out top to
        bottom over ``rolling_shutter_ms``, centred on the frame's time, the pose interpolated along the
        trajectory (rotation by its rotation vector, translation linearly)."""
        from ramdesign.transforms import R_from_r, r_from_R

        H = self.camera.height
        T = self.trajectory.T_cam_ram
        f = ((np.arange(H) + 0.5) / H - 0.5) * self.processing.rolling_shutter_ms * 1e-3 * self.cfg.fps
        out = np.empty((H, 4, 4))
        for sign in (1, -1):
            j = min(max(k + sign, 0), len(T) - 1)
            sel = (f >= 0) if sign > 0 else (f < 0)
            D = T[j] @ invert_T(T[k])
            r, dt = r_from_R(D[:3, :3]), D[:3, 3]
            steps = np.abs(f[sel]) if j != k else np.zeros(sel.sum())
            for i, s in zip(np.flatnonzero(sel), steps):
                M = np.eye(4)
                M[:3, :3] = R_from_r(s * r)
                M[:3, 3] = s * dt
                out[i] = M @ T[k]
        return out

    def frames(self) -> Iterator[tuple[np.ndarray, dict]]:
        for k in range(len(self)):
            yield self.frame(k)

    def _visible_corners(self, T_cam_ram: np.ndarray, rows: np.ndarray | None = None) -> dict[int, np.ndarray]:
        """Exact projected corners of every marker facing the camera and wholly inside the image; with a
        rolling shutter (``rows``, each row's pose), each corner seen through the pose of the row it lands in."""
        out = {}
        for s in self.model.stickers:
            Tm = T_cam_ram @ s.T_ram_marker
            if Tm[:3, 2] @ Tm[:3, 3] >= 0:
                continue
            p = transform_points(T_cam_ram, s.corners_m())
            if np.any(p[:, 2] <= 0):
                continue
            uv = self.camera.project(p)
            if rows is not None:
                uv = np.array([self._rolling_projection(rows, c, q) for c, q in zip(s.corners_m(), uv)])
            if np.all((uv >= 1.0) & (uv <= [self.camera.width - 2.0, self.camera.height - 2.0])):
                out[s.marker_id] = uv
        return out

    def _rolling_projection(self, rows: np.ndarray, X_ram: np.ndarray, uv0: np.ndarray) -> np.ndarray:
        """The pixel where point X is seen when each row has its own pose: the fixed point of "project
        through the pose of the row the point lands in" (rows interpolated), from the global-shutter pixel."""
        H = len(rows)
        uv = uv0
        for _ in range(6):
            v = float(np.clip(uv[1], 0.0, H - 1.0))
            r0 = int(np.floor(min(v, H - 2.0)))
            w = v - r0
            p0 = transform_points(rows[r0], X_ram[None])[0]
            p1 = transform_points(rows[r0 + 1], X_ram[None])[0]
            new = self.camera.project(((1 - w) * p0 + w * p1)[None])[0]
            if abs(new[1] - uv[1]) < 1e-9:
                return new
            uv = new
        return uv

    def _image_motion(self, k: int) -> np.ndarray:
        """Image velocity of the target centre, pixels per frame (central difference)."""
        T = self.trajectory.T_cam_ram
        a, b = T[max(k - 1, 0)], T[min(k + 1, len(T) - 1)]
        c = np.array([0.0, 0.0, 0.09])
        ua = self.camera.project(transform_points(a, c[None]))[0]
        ub = self.camera.project(transform_points(b, c[None]))[0]
        steps = max(min(k + 1, len(T) - 1) - max(k - 1, 0), 1)
        return (ub - ua) / steps


def _grown(box, margin: int, width: int, height: int):
    """A pixel box (x0, x1, y0, y1) grown by ``margin`` px on every side within the image; None stays None."""
    if box is None:
        return None
    x0, x1, y0, y1 = box
    return max(x0 - margin, 0), min(x1 + margin, width), max(y0 - margin, 0), min(y1 + margin, height)


def _repeated(img: np.ndarray, n: int) -> np.ndarray:
    """Each pixel as n x n equal sub-pixels."""
    return img if n == 1 else np.repeat(np.repeat(img, n, axis=0), n, axis=1)


def _quad_touches(mask: np.ndarray, quad: np.ndarray) -> bool:
    import cv2

    m = np.zeros(mask.shape, np.uint8)
    cv2.fillConvexPoly(m, np.round(quad).astype(np.int32), 1)
    m = cv2.dilate(m, np.ones((5, 5), np.uint8))
    return bool(np.any(mask[m > 0] > 0.01))
