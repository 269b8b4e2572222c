"""The renderer is unbiased: edge positions measured by area integration equal the projected truth.

With noise and blur off, the ink fraction summed along a profile across a marker's outer border is the
distance to the edge. It must match the exact projection of the border within 0.005 px, for a frontal
(axis-aligned: the worst case for supersampling) and an oblique marker, with and without lens distortion.
An edge bias would become a scale bias of every map measured from rendered images.
"""

import numpy as np
import pytest

from mapper.camera import Camera, thesis_webcam
from mapper.sim.render_check import edge_errors
from ramdesign.transforms import R_from_r


def _camera(distorted: bool) -> Camera:
    cam = thesis_webcam()
    return cam if distorted else Camera(cam.width, cam.height, cam.K, np.zeros(5))


def pose(kind: str) -> np.ndarray:
    """T_cam_marker: frontal and axis-aligned, or oblique; both off-centre where distortion is strong."""
    T = np.eye(4)
    if kind == "frontal":
        T[:3, :3] = np.diag([1.0, -1.0, -1.0])       # marker +z towards the camera, +y up in the image
        T[:3, 3] = [-0.16, -0.09, 0.55]
    else:
        T[:3, :3] = R_from_r([0.25, 0.9, 0.2]) @ np.diag([1.0, -1.0, -1.0])
        T[:3, 3] = [0.15, 0.08, 0.6]
    return T


@pytest.mark.parametrize("distorted", [False, True], ids=["pinhole", "distorted"])
@pytest.mark.parametrize("kind", ["frontal", "oblique"])
def test_edge_positions_are_unbiased(kind, distorted):
    errors = edge_errors(_camera(distorted), pose(kind))
    assert len(errors) > 150
    assert np.max(np.abs(errors)) < 0.005, (np.max(np.abs(errors)), np.mean(errors))
    assert abs(np.mean(errors)) < 0.001


def test_plain_supersampling_is_biased_where_the_closed_form_is_not():
    """The reason for the closed form: 4 x 4 point samples quantise an axis-aligned edge."""
    cam = _camera(False)
    T = pose("frontal")
    T[:3, 3] += [0.37 / 1000 * 0.55 / 1.14987, 0, 0]     # put the edge off a sample position
    sampled = edge_errors(cam, T, point_samples=4)
    assert np.max(np.abs(sampled)) > 0.02
    assert np.max(np.abs(edge_errors(cam, T))) < 0.005
