"""The camera: intrinsics and distortion as a small frozen data class that loads and saves OpenCV's file.

File format (OpenCV FileStorage, as ArUco and MarkerMapper read it)::

    %YAML:1.0
    image_width: 1280
    image_height: 720
    camera_matrix: !!opencv-matrix {rows: 3, cols: 3, dt: d, data: [fx, 0, cx, 0, fy, cy, 0, 0, 1]}
    distortion_coefficients: !!opencv-matrix {rows: 1, cols: 5, dt: d, data: [k1, k2, p1, p2, k3]}

Both ``%YAML:1.0`` and ``%YAML 1.2`` headers are accepted.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ramdesign.atomic import write_text
from ramdesign.errors import UserError
from ramdesign.filestorage import filestorage_text, open_filestorage
from ramdesign.userfiles import read_text

from mapper.camera import projection


@dataclass(frozen=True)
class Camera:
    """A calibrated camera.

    width, height: image size in pixels.
    K: (3,3) camera matrix; dist: OpenCV distortion coefficients as given (4, 5, 8, 12 or 14 values).
    """

    width: int
    height: int
    K: np.ndarray = field(repr=False)
    dist: np.ndarray = field(repr=False)

    def __post_init__(self):
        problem = _check(self.width, self.height, np.asarray(self.K, float), np.asarray(self.dist, float))
        if problem:
            raise ValueError(problem)
        object.__setattr__(self, "K", np.asarray(self.K, float).copy())
        object.__setattr__(self, "dist", np.asarray(self.dist, float).ravel().copy())
        # padded once: the tracker asks for it a few times a frame, and padding checks every coefficient
        object.__setattr__(self, "_dist14", projection.full_dist(self.dist))

    @property
    def dist14(self) -> np.ndarray:
        """The 14-coefficient form ``projection`` works with (a copy)."""
        return self._dist14.copy()

    @property
    def fx(self) -> float:
        return float(self.K[0, 0])

    def project(self, p_cam: np.ndarray, *, jacobian: bool = False):
        """(...,3) camera-frame points -> (...,2) pixels [, (...,2,3) Jacobian]."""
        return projection.project(np.asarray(p_cam, float), self.K, self.dist14, jacobian=jacobian)

    def unproject(self, uv: np.ndarray, *, jacobian: bool = False):
        """(...,2) pixels -> (...,2) undistorted normalized rays [, (...,2,2) Jacobian]."""
        return projection.unproject(np.asarray(uv, float), self.K, self.dist14, jacobian=jacobian)

    def scaled(self, factor: float) -> "Camera":
        """The same lens at another resolution (image size and K scaled; pixel-centre convention kept)."""
        K = self.K.copy()
        K[0, :] *= factor
        K[1, :] *= factor
        K[0, 2] = (self.K[0, 2] + 0.5) * factor - 0.5
        K[1, 2] = (self.K[1, 2] + 0.5) * factor - 0.5
        return Camera(int(round(self.width * factor)), int(round(self.height * factor)), K, self.dist)

    def check_image_size(self, size: tuple[int, int], *, camera_file, input_name: str = "the input") -> None:
        """UserError unless images of ``size`` (width, height) are this camera's."""
        if tuple(size) != (self.width, self.height):
            raise UserError(f"{camera_file} is for {self.width}x{self.height} images but {input_name} has "
                            f"{size[0]}x{size[1]}: use the camera file of this camera and resolution")

    # --- files -------------------------------------------------------------------------------------
    def to_yaml(self) -> str:
        return filestorage_text({"image_width": int(self.width), "image_height": int(self.height),
                                 "camera_matrix": self.K, "distortion_coefficients": self.dist.reshape(1, -1)})

    def save(self, path: Path) -> None:
        write_text(Path(path), self.to_yaml())

    @classmethod
    def load(cls, path: Path) -> "Camera":
        text = read_text(path, "camera file", "give an OpenCV camera .yml (ram calibrate writes one)")
        return cls.from_yaml(text, source=str(path))

    @classmethod
    def from_yaml(cls, text: str, *, source: str = "<camera>") -> "Camera":
        fs = open_filestorage(text, source, "a camera .yml (ram calibrate writes one)")
        try:
            vals = {}
            for key in ("image_width", "image_height", "camera_matrix", "distortion_coefficients"):
                node = fs.getNode(key)
                if node.empty():
                    raise UserError(f"{source}: key {key} is missing: not an OpenCV camera file")
                if key.startswith("image_"):
                    vals[key] = node.real()
                else:
                    m = node.mat()
                    if m is None:
                        raise UserError(f"{source}: {key} is not an OpenCV matrix")
                    vals[key] = np.asarray(m, float)
        finally:
            fs.release()
        w, h = vals["image_width"], vals["image_height"]
        K, d = vals["camera_matrix"], vals["distortion_coefficients"]
        if d.ndim != 2 or min(d.shape) != 1:
            raise UserError(f"{source}: distortion_coefficients must be 1xN or Nx1, got {d.shape[0]}x{d.shape[1]}")
        problem = _check(w, h, K, d.ravel(), source=source)
        if problem:
            raise UserError(problem)
        return cls(int(w), int(h), K, d.ravel())


def _check(w, h, K: np.ndarray, d: np.ndarray, source: str = "camera") -> str | None:
    """The first problem with these values, naming the key, or None."""
    if not (np.isfinite(w) and np.isfinite(h)) or w <= 0 or h <= 0 or w != int(w) or h != int(h):
        return f"{source}: image_width and image_height must be positive whole numbers, got {w} x {h}"
    if K.shape != (3, 3):
        return f"{source}: camera_matrix must be 3x3, got shape {K.shape}"
    if not np.all(np.isfinite(K)):
        return f"{source}: camera_matrix holds NaN or infinite values"
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        return f"{source}: camera_matrix focal lengths must be positive, got fx {K[0, 0]:g}, fy {K[1, 1]:g}"
    if np.any(np.abs(K[2] - [0, 0, 1]) > 1e-12) or abs(K[1, 0]) > 1e-12:
        return f"{source}: camera_matrix must be [[fx, s, cx], [0, fy, cy], [0, 0, 1]]"
    if not (0 <= K[0, 2] < w and 0 <= K[1, 2] < h):
        return (f"{source}: camera_matrix principal point ({K[0, 2]:g}, {K[1, 2]:g}) lies outside the "
                f"{int(w)}x{int(h)} image")
    if not np.all(np.isfinite(d)):
        return f"{source}: distortion_coefficients holds NaN or infinite values"
    try:
        projection.full_dist(d)
    except ValueError as e:
        return f"{source}: distortion_coefficients: {e}"
    return None


def thesis_webcam() -> Camera:
    """The thesis's webcam at 1280x720 (its Tables 4.4 and 4.5)."""
    K = np.array([[1149.87, 0.0, 649.21], [0.0, 1147.74, 372.37], [0.0, 0.0, 1.0]])
    dist = np.array([0.1056, -0.2703, 0.0072, -0.0038, 0.4166])
    return Camera(1280, 720, K, dist)
