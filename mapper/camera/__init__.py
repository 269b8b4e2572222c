"""The camera: the model and its file (``model``), pure projection with Jacobians (``projection``), the
compiled undistortion (``undistort_kernel``) and per-pixel undistorted rays (``rays``)."""

from mapper.camera.model import Camera, thesis_webcam

__all__ = ["Camera", "thesis_webcam"]
