"""Camera/target motions for the simulator: a mapping orbit, static measurement stations, a hand-held orbit.

Each returns per frame ``T_cam_ram`` (the target seen by the camera) and ``T_cam_world`` (for the
background: the world is the target's frame when the camera moves round a static target, the camera's own
when the target moves in front of a static camera), plus a station index (-1 when moving).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ramdesign.transforms import R_from_r, look_at


@dataclass(frozen=True)
class Trajectory:
    T_cam_ram: np.ndarray       # (N,4,4)
    T_cam_world: np.ndarray     # (N,4,4)
    station: np.ndarray         # (N,) int


def _smooth_noise(rng: np.random.Generator, n: int, dims: int, cycles: float) -> np.ndarray:
    """(n, dims) sum of a few random sinusoids with about ``cycles`` periods over n frames, unit RMS."""
    t = np.arange(n) / max(n, 1)
    out = np.zeros((n, dims))
    for _ in range(4):
        f = cycles * rng.uniform(0.5, 1.5, dims)
        ph = rng.uniform(0, 2 * np.pi, dims)
        out += np.sin(2 * np.pi * f[None, :] * t[:, None] + ph[None, :])
    return out / math.sqrt(2.0)


def orbit(n: int, rng: np.random.Generator, *, centre_m: np.ndarray, distance_m=(0.45, 0.9),
          elevation_deg=(10.0, 75.0), shake_deg: float = 0.0, shake_m: float = 0.0) -> Trajectory:
    """A loop round the static target, as a user records a mapping video: one turn in azimuth while the
    distance and the elevation sweep their ranges; the view wanders off-centre and rolls a little."""
    k = np.arange(n)
    u = k / max(n, 1)
    az0 = rng.uniform(0, 2 * np.pi)
    az = az0 + 2 * np.pi * u
    el = np.radians(elevation_deg[0] + (elevation_deg[1] - elevation_deg[0]) * (0.5 - 0.5 * np.cos(2 * np.pi * 2 * u)))
    dist = distance_m[0] + (distance_m[1] - distance_m[0]) * (0.5 - 0.5 * np.cos(2 * np.pi * 1.5 * u + 0.7))
    wander = 0.03 * _smooth_noise(rng, n, 3, 3.0)
    roll = np.radians(8.0) * _smooth_noise(rng, n, 1, 2.0)[:, 0]
    shake_r = np.radians(shake_deg) * _smooth_noise(rng, n, 3, 60.0) if shake_deg else np.zeros((n, 3))
    shake_t = shake_m * _smooth_noise(rng, n, 3, 60.0) if shake_m else np.zeros((n, 3))
    T = np.zeros((n, 4, 4))
    for i in range(n):
        eye = centre_m + dist[i] * np.array([math.cos(el[i]) * math.cos(az[i]), math.cos(el[i]) * math.sin(az[i]),
                                             math.sin(el[i])])
        Ti = look_at(eye, centre_m + wander[i], roll_rad=float(roll[i]))
        S = np.eye(4)
        S[:3, :3] = R_from_r(shake_r[i])
        S[:3, 3] = shake_t[i]
        T[i] = S @ Ti
    return Trajectory(T, T.copy(), np.full(n, -1))


def stations(frames_per_station: int, rng: np.random.Generator, *, centre_m: np.ndarray, n_stations: int = 5,
             distance_m=(1.15, 1.91)) -> Trajectory:
    """The target held still at ``n_stations`` poses in front of a static camera, like the thesis's P1-P5:
    distances spread over ``distance_m``, seen from 20-45 degrees above, turned differently each time."""
    dists = np.linspace(distance_m[0], distance_m[1], n_stations)
    Ts = []
    for s in range(n_stations):
        az = math.radians(-60.0 + 120.0 * s / max(n_stations - 1, 1) + rng.uniform(-10, 10))
        el = math.radians(rng.uniform(20.0, 45.0))
        d = dists[s]
        eye = centre_m + d * np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
        T = look_at(eye, centre_m, roll_rad=math.radians(rng.uniform(-5, 5)))
        # the target is not on the optical axis: pan and tilt the camera a few degrees
        P = np.eye(4)
        P[:3, :3] = R_from_r(np.radians([rng.uniform(-6, 6), rng.uniform(-9, 9), 0.0]))
        Ts.append(P @ T)
    T = np.repeat(np.array(Ts), frames_per_station, axis=0)
    # the room: the static camera looks horizontally along world +x
    world = np.repeat(look_at(np.zeros(3), np.array([1.0, 0.0, 0.0]))[None], len(T), axis=0)
    return Trajectory(T, world, np.repeat(np.arange(n_stations), frames_per_station))
