"""Camera model: projection against OpenCV, Jacobians against finite differences, files and validation."""

import numpy as np
import pytest

from mapper.camera import Camera, thesis_webcam
from mapper.camera.projection import distort, full_dist, project, undistort_normalized, unproject
from ramdesign.errors import UserError

K = np.array([[1149.87, 0.0, 649.21], [0.0, 1147.74, 372.37], [0.0, 0.0, 1.0]])
MODELS = {
    "k5": [0.1056, -0.2703, 0.0072, -0.0038, 0.4166],
    "rational8": [0.12, -0.3, 0.004, -0.002, 0.2, 0.05, -0.04, 0.1],
    "thinprism12": [0.1, -0.25, 0.003, -0.002, 0.3, 0.02, -0.01, 0.05, 0.001, -0.0005, 0.0008, 0.0003],
}


def _points(rng, n=500):
    return rng.uniform([-0.45, -0.25, 0.6], [0.45, 0.25, 1.6], (n, 3))


@pytest.mark.parametrize("model", MODELS)
def test_project_matches_opencv(model, rng):
    import cv2

    d = np.array(MODELS[model])
    P = _points(rng)
    ours = project(P, K, full_dist(d))
    theirs, _ = cv2.projectPoints(P, np.zeros(3), np.zeros(3), K, d)
    np.testing.assert_allclose(ours, theirs.reshape(-1, 2), atol=1e-9)


@pytest.mark.parametrize("model", MODELS)
def test_jacobians_match_finite_differences(model, rng):
    d = full_dist(MODELS[model])
    P = _points(rng, 50)
    uv, J = project(P, K, d, jacobian=True)
    h = 1e-7
    for k in range(3):
        dP = np.zeros(3)
        dP[k] = h
        fd = (project(P + dP, K, d) - project(P - dP, K, d)) / (2 * h)
        np.testing.assert_allclose(J[:, :, k], fd, rtol=1e-6, atol=1e-4)
    xy = P[:, :2] / P[:, 2:]
    _, Jd = distort(xy, d, jacobian=True)
    for k in range(2):
        dx = np.zeros(2)
        dx[k] = h
        fd = (distort(xy + dx, d) - distort(xy - dx, d)) / (2 * h)
        np.testing.assert_allclose(Jd[:, :, k], fd, rtol=1e-7, atol=1e-8)
    xy_back, Ju = unproject(uv, K, d, jacobian=True)
    for k in range(2):
        du = np.zeros(2)
        du[k] = 1e-4
        fd = (unproject(uv + du, K, d) - unproject(uv - du, K, d)) / 2e-4
        np.testing.assert_allclose(Ju[:, :, k], fd, rtol=1e-6, atol=1e-10)


@pytest.mark.parametrize("model", MODELS)
def test_unproject_inverts_project(model, rng):
    d = full_dist(MODELS[model])
    P = _points(rng)
    xy = unproject(project(P, K, d), K, d)
    np.testing.assert_allclose(xy, P[:, :2] / P[:, 2:], atol=1e-12)


def test_unproject_whole_image_of_the_thesis_webcam():
    cam = thesis_webcam()
    v, u = np.mgrid[0:cam.height:7, 0:cam.width:7].astype(float)
    uv = np.stack([u, v], axis=-1)
    xy = cam.unproject(uv)
    assert np.all(np.isfinite(xy))
    back = cam.project(np.concatenate([xy, np.ones(xy.shape[:-1] + (1,))], axis=-1))
    np.testing.assert_allclose(back, uv, atol=1e-8)


def test_undistort_flags_points_it_cannot_invert():
    d = full_dist([0.0, 0.0, 0.0, 0.0, -2.0])        # folds back beyond r ~ 0.5
    xy = undistort_normalized(np.array([[5.0, 5.0], [0.1, 0.0]]), d)
    assert np.isnan(xy[0]).all() and np.isfinite(xy[1]).all()


@pytest.mark.parametrize("header", ["%YAML:1.0", "%YAML 1.2", "%YAML 1.0"])
def test_file_round_trip(tmp_path, header):
    cam = thesis_webcam()
    path = tmp_path / "camera.yml"
    cam.save(path)
    text = path.read_text()
    assert text.startswith("%YAML:1.0")
    path.write_text(text.replace("%YAML:1.0", header, 1))
    back = Camera.load(path)
    assert (back.width, back.height) == (1280, 720)
    np.testing.assert_allclose(back.K, cam.K)
    np.testing.assert_allclose(back.dist, cam.dist)


def _cam_text(K=None, dist=None, w=1280, h=720, drop=None):
    import cv2

    fs = cv2.FileStorage("c.yml", cv2.FILE_STORAGE_WRITE | cv2.FILE_STORAGE_MEMORY)
    entries = {"image_width": w, "image_height": h,
               "camera_matrix": np.array(K if K is not None else thesis_webcam().K, float),
               "distortion_coefficients": np.array(dist if dist is not None else [[0.1, -0.2, 0, 0, 0.1]], float)}
    for k, v in entries.items():
        if k != drop:
            fs.write(k, v)
    return fs.releaseAndGetString()


@pytest.mark.parametrize("kwargs,needle", [
    (dict(drop="camera_matrix"), "camera_matrix is missing"),
    (dict(drop="image_width"), "image_width is missing"),
    (dict(K=[[np.nan, 0, 640], [0, 1000, 360], [0, 0, 1]]), "camera_matrix holds NaN"),
    (dict(K=[[-5, 0, 640], [0, 1000, 360], [0, 0, 1]]), "focal lengths must be positive"),
    (dict(K=[[1000, 0, 1640], [0, 1000, 360], [0, 0, 1]]), "principal point"),
    (dict(K=[[1000, 0, 640], [0, 1000, 360]]), "must be 3x3"),
    (dict(dist=[[0.1, np.nan, 0, 0, 0]]), "distortion_coefficients holds NaN"),
    (dict(dist=[[0.1, 0.2, 0.3]]), "4, 5, 8, 12 or 14"),
    (dict(dist=np.zeros((2, 3))), "1xN or Nx1"),
    (dict(w=0), "positive whole numbers"),
])
def test_validation_names_the_key(kwargs, needle):
    with pytest.raises(UserError, match=needle):
        Camera.from_yaml(_cam_text(**kwargs))


def test_scaled_keeps_the_pixel_centre_convention():
    cam = thesis_webcam()
    half = cam.scaled(0.5)
    P = np.array([[0.1, -0.05, 1.0]])
    # a point's pixel position scales about the image's corner (-0.5, -0.5)
    np.testing.assert_allclose(half.project(P), (cam.project(P) + 0.5) * 0.5 - 0.5, atol=1e-9)
