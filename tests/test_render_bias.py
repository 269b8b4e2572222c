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


def test_the_sub_pixel_rays_of_a_window_are_the_cameras_own():
    """``RayMap.window(...).subdivided(3)``, first order inside each pixel, against undistorting every
    sub-pixel centre of the thesis webcam (strong distortion), and its projection back onto them."""
    from mapper.camera.rays import RayMap

    cam = thesis_webcam()
    x0, x1, y0, y1 = 1100, 1160, 20, 70                        # a corner, where the distortion is strongest
    fine = RayMap.of(cam).window(x0, x1, y0, y1).subdivided(3)
    v, u = np.mgrid[0:fine.x.shape[0], 0:fine.x.shape[1]]
    uv = np.stack([x0 + (u + 0.5) / 3 - 0.5, y0 + (v + 0.5) / 3 - 0.5], axis=-1)
    exact = cam.unproject(uv)
    err_px = np.hypot(fine.x - exact[..., 0], fine.y - exact[..., 1]) * cam.fx
    assert err_px.max() < 1e-3, err_px.max()
    back = fine.camera.project(np.stack([exact[..., 0], exact[..., 1], np.ones_like(u, float)], axis=-1))
    assert np.abs(back - np.stack([u, v], axis=-1)).max() < 1e-6
    assert (fine.camera.width, fine.camera.height) == (180, 150)


def _fitted_edge_errors(n: int) -> tuple[np.ndarray, np.ndarray]:
    """(fitted - true u px, the true edge's sub-pixel phase) along the left border of a frontal marker turned
    by 2 degrees in the image (its border crosses every phase), blurred by 0.6 px as ``Simulator`` blurs
    with ``blur_subpixels`` = n, each row's profile fitted by a blurred step as the corner refiner fits."""
    from scipy.optimize import curve_fit
    from scipy.special import ndtr

    from mapper.camera.rays import RayMap
    from mapper.sim import sensor
    from mapper.sim.render import Layer, layers_box, render_layers
    from mapper.sim.target import sticker_texture
    from ramdesign.dictionaries import resolve_dictionary
    from ramdesign.geometry import marker_corners_local
    from ramdesign.marker_image import marker_cells
    from ramdesign.transforms import transform_points

    cam = _camera(False)
    T = pose("frontal")
    T[:3, :3] = R_from_r([0, 0, np.radians(2.0)]) @ T[:3, :3]
    d = resolve_dictionary("ARUCO_MIP_36h12")
    layers = [Layer("m", np.eye(4), sticker_texture(marker_cells(d, 3), 0.088, 0.107, under=0.0))]
    x0, x1, y0, y1 = layers_box(cam, layers, T)
    value, _ = render_layers(RayMap.of(cam).window(x0, x1, y0, y1).subdivided(n), layers, T, {})
    img = sensor.optical_blur(value.astype(np.float32), 0.6 * n)
    img = img.reshape(y1 - y0, n, x1 - x0, n).mean(axis=(1, 3)) if n > 1 else img
    c = transform_points(T, marker_corners_local(0.088))
    top, bottom = cam.project(c[0]), cam.project(c[3])
    module_px = np.linalg.norm(bottom - top) / d.modules
    errors, phases = [], []
    for v in range(int(top[1] + 2 * module_px), int(bottom[1] - 2 * module_px)):
        u_true = top[0] + (v - top[1]) * (bottom[0] - top[0]) / (bottom[1] - top[1])
        u = np.arange(int(round(u_true - 0.8 * module_px)), int(round(u_true + 0.8 * module_px)) + 1)
        prof = img[v - y0, u - x0]
        p, _ = curve_fit(lambda x, a, b, rho, s: a + b * ndtr((x - rho) / s), u, prof,
                         p0=[prof[0], prof[-1] - prof[0], u_true, 0.8])
        errors.append(p[2] - u_true)
        phases.append(u_true % 1.0)
    return np.array(errors), np.array(phases)


def test_the_lens_blur_before_the_pixels_integration_gives_an_edge_one_shape_at_every_phase():
    """Why ``SimConfig.blur_subpixels``: blurring the integrated pixels (n = 1) makes a blurred step's fitted
    position depend on where the edge falls between pixel centres, as no lens does; blurring 3 x 3 sub-pixels
    before the pixel's integration leaves a sixth of it (0.037 -> 0.006 px peak to peak over 92 rows)."""
    spread = {}
    for n in (1, 3):
        e, phase = _fitted_edge_errors(n)
        assert len(e) > 60 and np.ptp(phase) > 0.9
        spread[n] = np.ptp(e - np.mean(e))
    assert spread[1] > 0.02 and spread[3] < 0.01, spread
