"""Pure pose helpers shared by every package: points, (4,4) transforms, rotation vectors, quaternions.

Names follow docs/conventions.md: ``T_a_b`` maps b-coordinates into frame a; ``rt`` is (rvec, tvec) (6,).
"""

from __future__ import annotations

import numpy as np


def transform_points(T_a_b: np.ndarray, p_b: np.ndarray) -> np.ndarray:
    """Map (...,3) points from frame b into frame a with the (4,4) ``T_a_b``."""
    return p_b @ T_a_b[:3, :3].T + T_a_b[:3, 3]


def invert_T(T_a_b: np.ndarray) -> np.ndarray:
    """(4,4) T_b_a."""
    R, t = T_a_b[:3, :3], T_a_b[:3, 3]
    out = np.eye(4)
    out[:3, :3] = R.T
    out[:3, 3] = -R.T @ t
    return out


def nearest_rotation(M: np.ndarray) -> np.ndarray:
    """The rotation closest to a (3,3) matrix in the Frobenius norm (its polar factor, from the SVD): the
    projection onto SO(3), which is also the chordal mean of rotations when M is their sum."""
    U, _, Vt = np.linalg.svd(M)
    return U @ np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))]) @ Vt


def skew(p: np.ndarray) -> np.ndarray:
    """(...,3) -> (...,3,3) cross-product matrices [p]x, with [p]x q = p x q."""
    p = np.asarray(p, float)
    z = np.zeros(p.shape[:-1])
    return np.stack([np.stack([z, -p[..., 2], p[..., 1]], -1),
                     np.stack([p[..., 2], z, -p[..., 0]], -1),
                     np.stack([-p[..., 1], p[..., 0], z], -1)], -2)


def R_from_r(r: np.ndarray) -> np.ndarray:
    """(...,3,3) rotations from (...,3) Rodrigues vectors (angle = norm, radians)."""
    r = np.asarray(r, float)
    if r.ndim > 1:                            # a batch (a bundle adjustment's frame steps) in one pass
        th = np.linalg.norm(r, axis=-1)[..., None, None]
        small = th < 1e-12
        safe = np.where(small, 1.0, th)
        K = skew(r)
        return (np.eye(3) + np.where(small, 1.0, np.sin(th) / safe) * K
                + np.where(small, 0.0, (1 - np.cos(th)) / safe ** 2) * (K @ K))
    import cv2       # one vector: OpenCV's Rodrigues, 1.6 us a call against 9 in numpy (it runs for every
                     # marker of every mapping frame)

    return cv2.Rodrigues(np.ascontiguousarray(r))[0]


def r_from_R(R: np.ndarray) -> np.ndarray:
    """(3,) Rodrigues vector of a rotation matrix (assumed orthonormal, not checked)."""
    import cv2

    return cv2.Rodrigues(np.asarray(R, float))[0].ravel()


def T_from_rt(rt: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R_from_r(rt[:3])
    T[:3, 3] = rt[3:]
    return T


def rt_from_T(T: np.ndarray) -> np.ndarray:
    return np.r_[r_from_R(T[:3, :3]), T[:3, 3]]


def quat_from_R(R: np.ndarray) -> np.ndarray:
    """(qw, qx, qy, qz), qw >= 0."""
    m = np.asarray(R, float)
    w = np.sqrt(max(0.0, 1.0 + m[0, 0] + m[1, 1] + m[2, 2])) / 2.0
    x = np.sqrt(max(0.0, 1.0 + m[0, 0] - m[1, 1] - m[2, 2])) / 2.0
    y = np.sqrt(max(0.0, 1.0 - m[0, 0] + m[1, 1] - m[2, 2])) / 2.0
    z = np.sqrt(max(0.0, 1.0 - m[0, 0] - m[1, 1] + m[2, 2])) / 2.0
    x = np.copysign(x, m[2, 1] - m[1, 2])
    y = np.copysign(y, m[0, 2] - m[2, 0])
    z = np.copysign(z, m[1, 0] - m[0, 1])
    q = np.array([w, x, y, z])
    return q / np.linalg.norm(q)


def R_from_quat(q: np.ndarray) -> np.ndarray:
    w, x, y, z = np.asarray(q, float) / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def look_at(eye: np.ndarray, target: np.ndarray, *, roll_rad: float = 0.0) -> np.ndarray:
    """(4,4) T_cam_world for a camera at ``eye`` looking at ``target`` (OpenCV axes, world +z up).

    Image "up" is world +z as far as possible; ``roll_rad`` turns the camera about its optical axis.
    """
    eye = np.asarray(eye, float)
    z = np.asarray(target, float) - eye
    z = z / np.linalg.norm(z)
    up = np.array([0.0, 0.0, 1.0]) if abs(z[2]) < 0.999 else np.array([1.0, 0.0, 0.0])
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    if roll_rad:
        c, s = np.cos(roll_rad), np.sin(roll_rad)
        x, y = c * x + s * y, -s * x + c * y
    R = np.vstack([x, y, z])
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = -R @ eye
    return T


def rigid_fit(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """(4,4) T minimising |T A - B| over matched (n,3) points (Kabsch, no scale)."""
    ca, cb = A.mean(axis=0), B.mean(axis=0)
    U, _, Vt = np.linalg.svd((A - ca).T @ (B - cb))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, cb - R @ ca
    return T
