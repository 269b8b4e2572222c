"""Pure projection functions of the pinhole + OpenCV distortion model, with analytic Jacobians.

Conventions (docs/conventions.md): camera +z forward, pixel (0, 0) at the centre of the top-left pixel.
``dist`` is always the full 14-vector (k1 k2 p1 p2 k3 k4 k5 k6 s1 s2 s3 s4 tx ty); ``full_dist`` pads
OpenCV's shorter forms. The tilt terms (tx, ty) must be zero: the Scheimpflug model is not supported.

Hand-written rather than cv2.projectPoints because the renderer needs the distortion's own 2x2 Jacobian at
every pixel and the undistortion to converge to 1e-12 (OpenCV's undistortPoints stops after a few fixed-point
iterations, which leaves up to 0.1 px at the image corners for strong distortion).
"""

from __future__ import annotations

import numpy as np


def full_dist(dist) -> np.ndarray:
    """(14,) float from OpenCV's 4, 5, 8, 12 or 14 coefficients (or none); raise ValueError otherwise."""
    d = np.asarray(dist if dist is not None else [], dtype=float).ravel()
    if d.size not in (0, 4, 5, 8, 12, 14):
        raise ValueError(f"distortion needs 4, 5, 8, 12 or 14 coefficients, got {d.size}")
    out = np.zeros(14)
    out[: d.size] = d
    if np.any(out[12:] != 0):
        raise ValueError("tilted-sensor distortion terms (tauX, tauY) are not supported")
    return out


def distort(xy: np.ndarray, dist: np.ndarray, *, jacobian: bool = False):
    """Apply distortion to normalized coordinates.

    xy: (...,2) undistorted normalized image coordinates (X/Z, Y/Z).
    dist: (14,) from ``full_dist``.
    Returns xy_d (...,2), and with ``jacobian`` also J (...,2,2) = d xy_d / d xy.
    """
    k1, k2, p1, p2, k3, k4, k5, k6, s1, s2, s3, s4 = dist[:12]
    x, y = xy[..., 0], xy[..., 1]
    r2 = x * x + y * y
    a = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    b = 1.0 + r2 * (k4 + r2 * (k5 + r2 * k6))
    R = a / b
    xd = x * R + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x) + r2 * (s1 + s2 * r2)
    yd = y * R + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y + r2 * (s3 + s4 * r2)
    out = np.stack([xd, yd], axis=-1)
    if not jacobian:
        return out
    da = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)
    db = k4 + r2 * (2.0 * k5 + 3.0 * k6 * r2)
    dR = (da * b - a * db) / (b * b)          # dR / d r2
    tx = s1 + 2.0 * s2 * r2
    ty = s3 + 2.0 * s4 * r2
    J = np.empty(xy.shape[:-1] + (2, 2))
    J[..., 0, 0] = R + 2.0 * x * x * dR + 2.0 * p1 * y + 6.0 * p2 * x + 2.0 * x * tx
    J[..., 0, 1] = 2.0 * x * y * dR + 2.0 * p1 * x + 2.0 * p2 * y + 2.0 * y * tx
    J[..., 1, 0] = 2.0 * x * y * dR + 2.0 * p1 * x + 2.0 * p2 * y + 2.0 * x * ty
    J[..., 1, 1] = R + 2.0 * y * y * dR + 6.0 * p1 * y + 2.0 * p2 * x + 2.0 * y * ty
    return out, J


def normalized_to_pixels(xy_d: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(...,2) distorted normalized -> pixels with camera matrix K (3,3) (skew allowed)."""
    u = K[0, 0] * xy_d[..., 0] + K[0, 1] * xy_d[..., 1] + K[0, 2]
    v = K[1, 1] * xy_d[..., 1] + K[1, 2]
    return np.stack([u, v], axis=-1)


def pixels_to_normalized(uv: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Inverse of ``normalized_to_pixels`` (still distorted)."""
    yd = (uv[..., 1] - K[1, 2]) / K[1, 1]
    xd = (uv[..., 0] - K[0, 2] - K[0, 1] * yd) / K[0, 0]
    return np.stack([xd, yd], axis=-1)


def project(p_cam: np.ndarray, K: np.ndarray, dist: np.ndarray, *, jacobian: bool = False):
    """Project camera-frame points to pixels.

    p_cam: (...,3) points in the camera frame (z > 0 assumed, not checked).
    Returns uv (...,2), and with ``jacobian`` also J (...,2,3) = d uv / d p_cam.
    """
    z = p_cam[..., 2]
    xy = p_cam[..., :2] / z[..., None]
    if not jacobian:
        return normalized_to_pixels(distort(xy, dist), K)
    xy_d, Jd = distort(xy, dist, jacobian=True)
    uv = normalized_to_pixels(xy_d, K)
    Kd = np.array([[K[0, 0], K[0, 1]], [0.0, K[1, 1]]])
    Jxy = np.zeros(p_cam.shape[:-1] + (2, 3))    # d xy / d p_cam
    Jxy[..., 0, 0] = 1.0 / z
    Jxy[..., 1, 1] = 1.0 / z
    Jxy[..., 0, 2] = -xy[..., 0] / z
    Jxy[..., 1, 2] = -xy[..., 1] / z
    return uv, Kd @ Jd @ Jxy


def undistort_normalized(xy_d: np.ndarray, dist: np.ndarray, *, iterations: int = 30, tol: float = 1e-14,
                         jacobian: bool = False, start: np.ndarray | None = None):
    """Invert ``distort`` by Newton's method. xy_d (...,2) -> xy (...,2) [, d xy / d xy_d (...,2,2)].

    Converges quadratically wherever the distortion is locally invertible (inside the calibrated field of
    view); points where it is not (far outside, where the polynomial folds back) are left as NaN.
    ``start``: an initial guess (...,2), say OpenCV's approximate undistortion; xy_d itself by default.
    """
    xy = np.array(xy_d if start is None else start, dtype=float, copy=True)
    for _ in range(iterations):
        f, J = distort(xy, dist, jacobian=True)
        r = f - xy_d
        step = _solve2(J, r)
        xy -= step
        if np.nanmax(np.abs(step), initial=0.0) < tol:
            break
    f, J = distort(xy, dist, jacobian=True)
    bad = np.linalg.norm(f - xy_d, axis=-1) > 1e-9
    xy[bad] = np.nan
    if not jacobian:
        return xy
    Jinv = _inv2(J)
    Jinv[bad] = np.nan
    return xy, Jinv


def _inv2(J: np.ndarray) -> np.ndarray:
    """Inverse of (...,2,2) matrices in closed form (much faster than np.linalg.inv on millions)."""
    a, b, c, d = J[..., 0, 0], J[..., 0, 1], J[..., 1, 0], J[..., 1, 1]
    det = a * d - b * c
    out = np.empty_like(J)
    out[..., 0, 0], out[..., 0, 1] = d / det, -b / det
    out[..., 1, 0], out[..., 1, 1] = -c / det, a / det
    return out


def _solve2(J: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Solve J x = r for (...,2,2) J and (...,2) r in closed form."""
    a, b, c, d = J[..., 0, 0], J[..., 0, 1], J[..., 1, 0], J[..., 1, 1]
    det = a * d - b * c
    return np.stack([(d * r[..., 0] - b * r[..., 1]) / det, (a * r[..., 1] - c * r[..., 0]) / det], axis=-1)


def unproject(uv: np.ndarray, K: np.ndarray, dist: np.ndarray, *, jacobian: bool = False):
    """Pixels (...,2) -> undistorted normalized rays (x, y) with z = 1 [, d xy / d uv (...,2,2)]."""
    xy_d = pixels_to_normalized(uv, K)
    if not jacobian:
        return undistort_normalized(xy_d, dist)
    xy, Jinv = undistort_normalized(xy_d, dist, jacobian=True)
    Kd_inv = np.linalg.inv(np.array([[K[0, 0], K[0, 1]], [0.0, K[1, 1]]]))
    return xy, Jinv @ Kd_inv
