"""The distortion model and its Newton inverse compiled (numba): ``distort_one`` and ``project_one`` for
compiled callers (the pose LM, the bundle adjustment), and the undistortion of many pixels at once, for the
lazily filled ray map.

Same model as ``projection.distort`` and the same iteration, tolerance and failure test as
``projection.undistort_normalized`` (the reference, tested to agree to 1e-15): per point, Newton on the
distortion model from the distorted point, stopped when the step is under ``tol``, NaN where the model does
not invert. Why compiled: a new part of the image means tens of thousands of pixels, and the numpy version
spends its time on temporaries (about 0.5 us a pixel against 0.05 us here).
"""

from __future__ import annotations

import math

from mapper.jit import njit


def distort_one(x, y, d):
    """Distorted (xd, yd) of one undistorted normalized point and the 2x2 Jacobian, as a tuple: the compiled
    twin of ``projection.distort``, shared by this file's kernels and their compiled callers (whose caches are
    keyed by this file too: ``mapper.jit``)."""
    k1, k2, p1, p2, k3, k4, k5, k6, s1, s2, s3, s4 = d[0], d[1], d[2], d[3], d[4], d[5], d[6], d[7], d[8], d[9], \
        d[10], d[11]
    r2 = x * x + y * y
    a = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    b = 1.0 + r2 * (k4 + r2 * (k5 + r2 * k6))
    R = a / b
    xd = x * R + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x) + r2 * (s1 + s2 * r2)
    yd = y * R + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y + r2 * (s3 + s4 * r2)
    da = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)
    db = k4 + r2 * (2.0 * k5 + 3.0 * k6 * r2)
    dR = (da * b - a * db) / (b * b)
    tx = s1 + 2.0 * s2 * r2
    ty = s3 + 2.0 * s4 * r2
    j00 = R + 2.0 * x * x * dR + 2.0 * p1 * y + 6.0 * p2 * x + 2.0 * x * tx
    j01 = 2.0 * x * y * dR + 2.0 * p1 * x + 2.0 * p2 * y + 2.0 * y * tx
    j10 = 2.0 * x * y * dR + 2.0 * p1 * x + 2.0 * p2 * y + 2.0 * x * ty
    j11 = R + 2.0 * y * y * dR + 6.0 * p1 * y + 2.0 * p2 * x + 2.0 * y * ty
    return xd, yd, j00, j01, j10, j11


def project_one(p, K, d, uv, Jp):
    """Pixel of camera-frame point p (3,) into uv (2,), and d uv / d p into Jp (2,3): the compiled twin of
    ``projection.project``."""
    iz = 1.0 / p[2]
    x, y = p[0] * iz, p[1] * iz
    xd, yd, j00, j01, j10, j11 = distort_one(x, y, d)
    uv[0] = K[0, 0] * xd + K[0, 1] * yd + K[0, 2]
    uv[1] = K[1, 1] * yd + K[1, 2]
    # pixels <- distorted (K's 2x2) <- undistorted (j) <- point (d xy / d p)
    m00 = K[0, 0] * j00 + K[0, 1] * j10
    m01 = K[0, 0] * j01 + K[0, 1] * j11
    m10 = K[1, 1] * j10
    m11 = K[1, 1] * j11
    Jp[0, 0], Jp[0, 1], Jp[0, 2] = m00 * iz, m01 * iz, -(m00 * x + m01 * y) * iz
    Jp[1, 0], Jp[1, 1], Jp[1, 2] = m10 * iz, m11 * iz, -(m10 * x + m11 * y) * iz


def _undistort(xy_d, d, iterations, tol, out):
    """out (n,2) <- undistorted normalized points of xy_d (n,2); NaN where Newton does not land."""
    for i in range(xy_d.shape[0]):
        ud, vd = xy_d[i, 0], xy_d[i, 1]
        x, y = ud, vd
        for _ in range(iterations):
            fx, fy, a, b, c, e = distort_one(x, y, d)
            det = a * e - b * c
            sx = (e * (fx - ud) - b * (fy - vd)) / det
            sy = (a * (fy - vd) - c * (fx - ud)) / det
            x -= sx
            y -= sy
            if not (abs(sx) >= tol or abs(sy) >= tol):      # also stops on NaN
                break
        fx, fy, a, b, c, e = distort_one(x, y, d)
        if not math.hypot(fx - ud, fy - vd) <= 1e-9:
            x, y = math.nan, math.nan
        out[i, 0] = x
        out[i, 1] = y


distort_one = njit(distort_one, inline="always")
project_one = njit(project_one, inline="always")
undistort_kernel = njit(_undistort)
