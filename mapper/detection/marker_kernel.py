"""A frame's markers as their four corners make them, compiled (numba): each marker's start for the
refinement (``prepare``: its homography from the corners, its smallest module in the image, the box its
windows reach), homographies from corners, points of the marker planes into the image, and the image's grey
levels at sub-pixel points.

Why compiled: these run on every frame a handful of markers at a time, where numpy's cost is its calls, not
its arithmetic: on the 450-frame webcam orbit they were 1.2 ms of Python a frame round the refinement kernel
and the prediction of tracked markers (a batched 8 x 8 ``np.linalg.solve`` 87 us, the outlines and corners
through the distortion model 0.23 ms, the code check's samples 0.5 ms), more than the ArUco detector's share.
The numpy versions they replace are the oracles in ``tests/oracles.py`` (tested to agree to 1e-9 px).
"""

from __future__ import annotations

import math

import numpy as np

from mapper import small_linalg
from mapper.camera import undistort_kernel
from mapper.camera.undistort_kernel import distort_one
from mapper.jit import njit
from mapper.small_linalg import solve

DEPS = (small_linalg, undistort_kernel)


@njit(inline="always", deps=DEPS)
def _homography(src, dst, A, b, out):
    """out (3,3) <- the homography (h33 = 1) mapping the four points src (4,2) onto dst (4,2); A (8,8), b (8,)
    scratch."""
    A[:] = 0.0
    for k in range(4):
        u, v = src[k, 0], src[k, 1]
        x, y = dst[k, 0], dst[k, 1]
        A[2 * k, 0], A[2 * k, 1], A[2 * k, 2] = u, v, 1.0
        A[2 * k, 6], A[2 * k, 7] = -u * x, -v * x
        A[2 * k + 1, 3], A[2 * k + 1, 4], A[2 * k + 1, 5] = u, v, 1.0
        A[2 * k + 1, 6], A[2 * k + 1, 7] = -u * y, -v * y
        b[2 * k], b[2 * k + 1] = x, y
    h = solve(A, b)
    for j in range(8):
        out[j // 3, j % 3] = h[j]
    out[2, 2] = 1.0


@njit(deps=DEPS)
def homographies(src, dst, out):
    """out (n,3,3) <- the homography (h33 = 1) mapping the four points src (4,2) onto each dst (n,4,2): the
    eight equations of the four correspondences solved directly."""
    A = np.empty((8, 8))
    b = np.empty(8)
    for i in range(dst.shape[0]):
        _homography(src, dst[i], A, b, out[i])


@njit(inline="always", deps=DEPS)
def centre_sizes(H, c):
    """(largest, smallest) singular value of the Jacobian d(x, y)/d(u, v) of the homography H at the marker
    point (c, c): the image sizes of a marker unit there, the longest and the shortest way across. Closed form
    of a 2 x 2's singular values (not finite where H does not map the point to a finite one)."""
    px = H[0, 0] * c + H[0, 1] * c + H[0, 2]
    py = H[1, 0] * c + H[1, 1] * c + H[1, 2]
    w = H[2, 0] * c + H[2, 1] * c + H[2, 2]
    a = (H[0, 0] - px * H[2, 0] / w) / w
    b = (H[0, 1] - px * H[2, 1] / w) / w
    d = (H[1, 0] - py * H[2, 0] / w) / w
    e = (H[1, 1] - py * H[2, 1] / w) / w
    s = a * a + b * b + d * d + e * e           # sigma1^2 + sigma2^2
    det = abs(a * e - b * d)                    # sigma1 sigma2
    big = math.sqrt(max(0.5 * s + math.sqrt(max(0.25 * s * s - det * det, 0.0)), 0.0))
    return big, (det / big if big > 0.0 else 0.0)


@njit(inline="always", deps=DEPS)
def _module_px(H, m):
    """The smallest image size of one module at the marker's centre (m/2, m/2) (``centre_sizes``)."""
    return centre_sizes(H, 0.5 * m)[1]


@njit(deps=DEPS, error_model="numpy")
def foreshortenings(Hs, out):
    """out (n,) <- each homography's (n,3,3, from the unit square) smallest over largest image size of a
    unit at its centre (``centre_sizes``): 1 for a marker seen squarely, near 0 edge on, 0 where not finite
    (numpy's error model: a degenerate homography's division by zero gives inf, not an exception)."""
    for i in range(Hs.shape[0]):
        big, small = centre_sizes(Hs[i], 0.5)
        r = small / big if big > 0.0 else 0.0
        out[i] = r if math.isfinite(r) else 0.0


@njit(deps=DEPS)
def prepare(corners, square, K, d, m, grow_modules, grow_px, min_module_px, width, height, Hs, mods, boxes):
    """Each marker's start for the refinement from its corners (n,4,2) px, as ``EdgeRefiner.measure`` needs
    it: Hs (n,3,3) <- the homography from the marker's modules (its corners ``square`` (4,2), TL TR BR BL of
    an m-module marker) to undistorted px x fx (identity where the
    corners do not undistort), mods (n,) <- its smallest module (``_module_px``; 0 there), boxes (n,4) <- the
    pixel box (x0, x1, y0, y1, end-exclusive) its windows can reach: the corners' box grown by grow_modules
    of its longest side's module plus grow_px. Returns reason (n,): 0 to refine, 1 modules under
    min_module_px, 2 a box cut by the image border."""
    n = corners.shape[0]
    reason = np.zeros(n, np.int64)
    xy_d, xy, cu = np.empty((4, 2)), np.empty((4, 2)), np.empty((4, 2))
    A, b = np.empty((8, 8)), np.empty(8)
    fx = K[0, 0]
    for i in range(n):
        for k in range(4):                              # pixels -> distorted normalised coordinates
            yd = (corners[i, k, 1] - K[1, 2]) / K[1, 1]
            xy_d[k, 0] = (corners[i, k, 0] - K[0, 2] - K[0, 1] * yd) / K[0, 0]
            xy_d[k, 1] = yd
        undistort_kernel.undistort_kernel(xy_d, d, 30, 1e-14, xy)
        finite = True
        for k in range(4):
            cu[k, 0], cu[k, 1] = xy[k, 0] * fx, xy[k, 1] * fx
            finite = finite and math.isfinite(cu[k, 0]) and math.isfinite(cu[k, 1])
        Hs[i] = 0.0
        Hs[i, 0, 0] = Hs[i, 1, 1] = Hs[i, 2, 2] = 1.0
        mods[i] = 0.0
        if finite:
            _homography(square, cu, A, b, Hs[i])
            mods[i] = _module_px(Hs[i], m)
        side = 0.0
        for k in range(4):
            side = max(side, math.hypot(corners[i, (k + 1) % 4, 0] - corners[i, k, 0],
                                        corners[i, (k + 1) % 4, 1] - corners[i, k, 1]))
        grow = grow_modules * side / m + grow_px
        lx, ly, hx, hy = np.inf, np.inf, -np.inf, -np.inf
        for k in range(4):
            lx, ly = min(lx, corners[i, k, 0]), min(ly, corners[i, k, 1])
            hx, hy = max(hx, corners[i, k, 0]), max(hy, corners[i, k, 1])
        lx, ly, hx, hy = lx - grow, ly - grow, hx + grow, hy + grow
        boxes[i] = 0
        if not (mods[i] >= min_module_px):
            reason[i] = 1
        elif not (lx >= 0 and ly >= 0 and hx <= width - 1 and hy <= height - 1):
            reason[i] = 2
        else:
            boxes[i, 0], boxes[i, 1] = int(math.floor(lx)), int(math.ceil(hx)) + 1
            boxes[i, 2], boxes[i, 3] = int(math.floor(ly)), int(math.ceil(hy)) + 1
    return reason


@njit(deps=DEPS)
def plane_points_px(Hs, points, scale, K, d, out):
    """out (n,k,2) px <- the homogeneous marker points (k,3) through each homography Hs (n,3,3) (marker ->
    undistorted normalised coordinates times ``scale``), then the distortion model d (14,) and K (3,3)."""
    for i in range(Hs.shape[0]):
        H = Hs[i]
        for j in range(points.shape[0]):
            u, v, t = points[j, 0], points[j, 1], points[j, 2]
            q0 = H[0, 0] * u + H[0, 1] * v + H[0, 2] * t
            q1 = H[1, 0] * u + H[1, 1] * v + H[1, 2] * t
            q2 = H[2, 0] * u + H[2, 1] * v + H[2, 2] * t
            x, y = q0 / q2 / scale, q1 / q2 / scale
            xd, yd, _, _, _, _ = distort_one(x, y, d)
            out[i, j, 0] = K[0, 0] * xd + K[0, 1] * yd + K[0, 2]
            out[i, j, 1] = K[1, 1] * yd + K[1, 2]


@njit(deps=DEPS)
def bilinear(gray, uv, out):
    """out (n,k) <- the grey levels of gray (H,W) at the sub-pixel points uv (n,k,2) (pixel centres at integer
    coordinates), interpolated bilinearly, the points clamped to the image."""
    H, W = gray.shape
    for i in range(uv.shape[0]):
        for j in range(uv.shape[1]):
            x = min(max(uv[i, j, 0], 0.0), W - 1.001)
            y = min(max(uv[i, j, 1], 0.0), H - 1.001)
            x0, y0 = int(x), int(y)
            fx, fy = x - x0, y - y0
            a = gray[y0, x0] * (1.0 - fx) + gray[y0, x0 + 1] * fx
            b = gray[y0 + 1, x0] * (1.0 - fx) + gray[y0 + 1, x0 + 1] * fx
            out[i, j] = a * (1.0 - fy) + b * fy
