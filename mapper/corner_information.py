"""How precisely a marker observation's four corners are known, in the form the bundle adjustment weighs them:
each corner's own 2 x 2 information shape and the four corners' joint 8 x 8 one, both over the marker's
sigma^2 (so that 1 / sigma_px^2 times a shape is an information). The detection threads make them from the
refiner's covariances, once a detection; ``mapping`` and ``bundle`` read them. One module owns the layout,
which both layers share.

Why both: the joint shape is what the normal equations take. A marker's eight corner coordinates come from
one homography fitted to all its edges, so two corners on one side share that side's line and their errors
are correlated; weighing them as four independent corners counts a side's error twice (the joint information
differs from the four 2 x 2 blocks by 0.5-1.6x in its extreme eigenvalues on the webcam orbit). On the same
detections of ten orbits (six camera profiles, four held-out cameras) and their odd frames the joint shape
brought 15 of 20 maps closer to the truth than the 2 x 2 blocks, 8 % on the geometric mean, the worst 1.9 %
further, and 3 of 4 on two held-out cameras rendered after that choice (docs/benchmarks.md). The 2 x 2
shapes (the inverse of each corner's own covariance block, its marginal) judge one corner's residual: the
robust weights and the outlier test are per corner.

Layouts: ``shape`` (n,4,3) xx, xy, yy of each corner's information shape; ``joint`` (n,36) float32 the upper
triangle, row by row, of the 8 x 8 shape over x0 y0 x1 y1 x2 y2 x3 y3 (JOINT_INDEX maps (i, j) to it).
"""

from __future__ import annotations

import numpy as np

_UPPER = np.triu_indices(8)                  # the packed layout: the upper triangle, row by row
JOINT_SIZE = len(_UPPER[0])
JOINT_INDEX = np.zeros((8, 8), np.int64)      # (i, j) -> position in the packed upper triangle
JOINT_INDEX[_UPPER] = JOINT_INDEX.T[_UPPER] = np.arange(JOINT_SIZE)
_IDENTITY = np.eye(8)[_UPPER].astype(np.float32)


def isotropic_shape(n: int) -> np.ndarray:
    """(n,4,3) the 2 x 2 shapes of corners whose noise is alike in every direction and independent."""
    return np.tile([1.0, 0.0, 1.0], (n, 4, 1))


def pack(full: np.ndarray) -> np.ndarray:
    """(...,36) float32 from symmetric (...,8,8)."""
    return np.ascontiguousarray(full[..., _UPPER[0], _UPPER[1]], np.float32)


def unpack(joint: np.ndarray) -> np.ndarray:
    """(...,8,8) float64 from packed (...,36)."""
    return np.asarray(joint, float)[..., JOINT_INDEX]


def joint_of_shapes(shape: np.ndarray) -> np.ndarray:
    """(n,36): the joint shape of corners known independently, each by its 2 x 2 shape (n,4,3)."""
    full = np.zeros((len(shape), 8, 8))
    for k in range(4):
        full[:, 2 * k, 2 * k] = shape[:, k, 0]
        full[:, 2 * k, 2 * k + 1] = full[:, 2 * k + 1, 2 * k] = shape[:, k, 1]
        full[:, 2 * k + 1, 2 * k + 1] = shape[:, k, 2]
    return pack(full)


def isotropic_joint(n: int) -> np.ndarray:
    """(n,36) the joint shape of independent corners alike in every direction (the identity)."""
    return np.tile(_IDENTITY, (n, 1))


def corner_shapes(blocks: np.ndarray, sigma_px: np.ndarray, refined: np.ndarray) -> np.ndarray:
    """(n,4,3): each refined corner's inverse covariance (xx, xy, yy) from the refiner's blocks (n,4,2,2) px^2,
    times its marker's sigma_px^2 (n,); the identity where not ``refined`` (n,) or not invertible."""
    out = isotropic_shape(len(blocks))
    xx, xy, yy = blocks[..., 0, 0], blocks[..., 0, 1], blocks[..., 1, 1]
    det = xx * yy - xy ** 2
    ok = refined[:, None] & (det > 0)
    s2 = np.where(refined, sigma_px, 1.0) ** 2
    inv = np.stack([yy, -xy, xx], axis=-1) / np.where(ok, det, 1.0)[..., None]
    return np.where(ok[..., None], inv * s2[:, None, None], out)


def joint_shapes(cov: np.ndarray, sigma_px: np.ndarray, refined: np.ndarray) -> np.ndarray:
    """(n,36): each refined marker's inverse joint corner covariance (n,8,8) px^2 times its sigma_px^2, packed;
    the identity where not ``refined`` or not positive definite."""
    n = len(cov)
    out = isotropic_joint(n)
    c = np.asarray(cov, float)
    sel = np.flatnonzero(np.asarray(refined, bool) & np.all(np.isfinite(c), axis=(1, 2)))
    if len(sel):
        try:
            info = np.linalg.inv(c[sel])          # batched LAPACK: 8x faster than an eigendecomposition
        except np.linalg.LinAlgError:             # a singular one among them: each on its own
            info = np.array([np.linalg.pinv(x) for x in c[sel]])
        good = np.all(np.isfinite(info), axis=(1, 2)) & np.all(np.einsum("nii->ni", info) > 0, axis=1)
        s2 = np.asarray(sigma_px, float)[sel] ** 2
        out[sel[good]] = pack(info[good] * s2[good, None, None])
    return out
