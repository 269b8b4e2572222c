"""Undistorted rays of pixels: every pixel up front with its Jacobian (``RayMap``, what the renderer needs), or
only the pixels the corner refiner looks at, computed on first use tile by tile (``LazyRays``).

Why two: ``RayMap`` undistorts every pixel up front (0.8 s at 1280x720), which is most of a short
``ram estimate`` run, while the refiner only ever reads bands round the markers, and a tracked target keeps
to the same part of the image. ``LazyRays`` undistorts a tile the first time a band touches it and keeps it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mapper.camera import Camera

TILE_PX = 32


def undistort_pixels(camera: Camera, uv: np.ndarray) -> np.ndarray:
    """``camera.unproject(uv)`` for (n,2) pixels, compiled (``undistort_kernel``)."""
    from mapper.camera.projection import pixels_to_normalized
    from mapper.camera.undistort_kernel import undistort_kernel

    xy_d = pixels_to_normalized(uv, camera.K)
    out = np.empty_like(xy_d)
    undistort_kernel(np.ascontiguousarray(xy_d), camera.dist14, 30, 1e-14, out)
    return out


class LazyRays:
    """``x``, ``y`` (H,W): normalized undistorted coordinates of each pixel, valid where ``ensure`` was called.

    Same values as ``RayMap.of(camera, jacobians=False)`` (tested equal), filled in 32 x 32 tiles.
    """

    def __init__(self, camera: Camera):
        import threading

        self.camera = camera
        H, W = camera.height, camera.width
        self.x = np.full((H, W), np.nan)
        self.y = np.full((H, W), np.nan)
        self._done = np.zeros((-(-H // TILE_PX), -(-W // TILE_PX)), bool)
        self._done_sums = _summed_area(self._done)
        self._lock = threading.Lock()          # detection threads share one ray map

    def ensure(self, boxes) -> None:
        """Make the rays valid over every (x0, x1, y0, y1) pixel box (end-exclusive, clipped to the image):
        a sequence of 4-tuples or an (n,4) array."""
        H, W = self.x.shape
        b = np.asarray(boxes, np.int64).reshape(-1, 4)
        if len(b) == 0:
            return
        tx0 = np.clip(b[:, 0], 0, W) // TILE_PX
        tx1 = (np.clip(b[:, 1], 0, W) - 1) // TILE_PX + 1
        ty0 = np.clip(b[:, 2], 0, H) // TILE_PX
        ty1 = (np.clip(b[:, 3], 0, H) - 1) // TILE_PX + 1
        # how many of each box's tiles are done, from a summed-area table of the done tiles (one array
        # operation for all boxes: a check per box in Python was 0.2 ms of every frame's refinement)
        S = self._done_sums
        done = S[ty1, tx1] - S[ty0, tx1] - S[ty1, tx0] + S[ty0, tx0]
        area = np.maximum(ty1 - ty0, 0) * np.maximum(tx1 - tx0, 0)
        if np.all(done >= area):
            return                        # the usual case once a target has been in view: nothing to compute
        tiles = [(y0, y1, x0, x1) for y0, y1, x0, x1 in zip(ty0.tolist(), ty1.tolist(), tx0.tolist(), tx1.tolist())
                 if y1 > y0 and x1 > x0]
        with self._lock:
            self._fill(tiles)

    def _fill(self, tiles) -> None:
        H, W = self.x.shape
        want = np.zeros_like(self._done)
        for y0, y1, x0, x1 in tiles:
            want[y0:y1, x0:x1] = True
        todo = np.argwhere(want & ~self._done)
        if len(todo) == 0:
            return
        # one batched undistortion for all new tiles: the Newton solve's overhead is per call, not per pixel
        v, u = np.mgrid[0:TILE_PX, 0:TILE_PX]
        rows = (todo[:, 0, None, None] * TILE_PX + v[None]).ravel()
        cols = (todo[:, 1, None, None] * TILE_PX + u[None]).ravel()
        inside = (rows < H) & (cols < W)
        rows, cols = rows[inside], cols[inside]
        xy = undistort_pixels(self.camera, np.stack([cols, rows], axis=1).astype(float))
        self.x[rows, cols] = xy[:, 0]
        self.y[rows, cols] = xy[:, 1]
        self._done[todo[:, 0], todo[:, 1]] = True
        self._done_sums = _summed_area(self._done)      # published last: a reader never sees rays not yet set

    def __getstate__(self):
        # a copy in another process starts empty and fills its own tiles: no 15 MB of NaN through a pipe
        return {"camera": self.camera}

    def __setstate__(self, state):
        self.__init__(state["camera"])

    @property
    def tiles_done(self) -> int:
        return int(self._done.sum())


def _summed_area(done: np.ndarray) -> np.ndarray:
    """(h+1, w+1) counts of True in done[:i, :j]."""
    S = np.zeros((done.shape[0] + 1, done.shape[1] + 1), np.int64)
    S[1:, 1:] = np.cumsum(np.cumsum(done, axis=0), axis=1)
    return S


@dataclass(frozen=True)
class PixelWindow:
    """A box of a camera's image, at ``n`` x ``n`` sub-pixels a pixel: the size and projection a renderer needs
    for a crop, which is no camera of its own (its principal point may lie outside it)."""

    camera: Camera
    x0: int
    y0: int
    width: int                 # in the window's own (sub-)pixels
    height: int
    n: int = 1

    def project(self, p_cam: np.ndarray) -> np.ndarray:
        uv = self.camera.project(p_cam)
        return (uv - (self.x0, self.y0) + 0.5) * self.n - 0.5

    def scaled(self, factor: int) -> "PixelWindow":
        return PixelWindow(self.camera, self.x0, self.y0, self.width * factor, self.height * factor,
                           self.n * factor)


@dataclass
class RayMap:
    """Per-pixel undistorted rays and their Jacobians d xy / d uv for one camera, as (H,W) component planes.

    Computed once per camera (a Newton solve per pixel); each frame then only applies homographies.
    """

    camera: Camera | PixelWindow
    x: np.ndarray = field(repr=False)
    y: np.ndarray = field(repr=False)
    J: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] = field(repr=False)   # J00, J01, J10, J11

    @classmethod
    def of(cls, camera: Camera, *, jacobians: bool = True) -> "RayMap":
        """``jacobians=False`` skips J (the corner refiner needs only the rays): about half the time."""
        v, u = np.mgrid[0:camera.height, 0:camera.width].astype(float)
        uv = np.stack([u, v], axis=-1)
        if jacobians:
            xy, J = camera.unproject(uv, jacobian=True)
            comps = tuple(np.ascontiguousarray(J[..., i, j]) for i in range(2) for j in range(2))
        else:
            xy, comps = camera.unproject(uv), ()
        return cls(camera, np.ascontiguousarray(xy[..., 0]), np.ascontiguousarray(xy[..., 1]), comps)

    def window(self, x0: int, x1: int, y0: int, y1: int) -> "RayMap":
        """The rays of the pixels [y0:y1, x0:x1], for the same lens seen through that window (a camera of the
        window's size whose principal point is moved by (-x0, -y0))."""
        sl = (slice(y0, y1), slice(x0, x1))
        return RayMap(PixelWindow(self.camera, x0, y0, x1 - x0, y1 - y0), self.x[sl], self.y[sl],
                      tuple(j[sl] for j in self.J))

    def subdivided(self, n: int) -> "RayMap":
        """The rays of the n x n sub-pixels of every pixel, for ``camera.scaled(n)``: each sub-pixel's ray
        from its pixel's ray and Jacobian (first order inside the pixel, the affine footprint the renderer
        integrates every pixel over, so the sub-pixels tile each pixel's footprint exactly), its Jacobian
        the pixel's over n. Undistorting the n^2 sub-pixels instead took 4.3 s (n = 2) and 9.8 s (n = 3) for
        a 1280 x 720 camera; this takes 0.1 s."""
        if n == 1:
            return self
        if not self.J:
            raise ValueError("subdividing a ray map needs its Jacobians")
        H, W = self.x.shape
        d = (np.arange(n) - (n - 1) / 2.0) / n              # sub-pixel centres' offsets from the pixel's, px

        def fine(c, ju, jv):
            out = c[:, None, :, None] + ju[:, None, :, None] * d[None, None, None, :] \
                + jv[:, None, :, None] * d[None, :, None, None]
            return np.ascontiguousarray(out.reshape(H * n, W * n))

        J00, J01, J10, J11 = self.J
        comps = tuple(np.ascontiguousarray(np.repeat(np.repeat(j / n, n, axis=0), n, axis=1)) for j in self.J)
        return RayMap(self.camera.scaled(n), fine(self.x, J00, J01), fine(self.y, J10, J11), comps)

    def ensure(self, boxes) -> None:
        """Every pixel's ray is already there (the interface of ``rays.LazyRays``, which fills on demand)."""
