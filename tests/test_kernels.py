"""Each compiled (numba) kernel agrees with its numpy oracle (``tests/oracles.py``), and the kernel cache is
keyed by what a kernel calls."""

import numpy as np
import pytest

import oracles
from mapper.camera import thesis_webcam
from mapper.detection import corners
from mapper.sim.simulate import SimConfig, Simulator
from mapper.sim.target import TargetModel
from ramdesign.config import DesignConfig
from ramdesign.transforms import R_from_r


@pytest.fixture(scope="module")
def frames():
    import cv2

    cfg = DesignConfig().validate()
    cam = thesis_webcam()
    sim = Simulator(TargetModel.from_map(cfg, cfg.design_map()), cam, SimConfig(frames=4))
    det = cv2.aruco.ArucoDetector(cfg.dict_info.cv_dictionary())
    out = []
    for k in range(4):
        img, _ = sim.frame(k)
        c, ids, _ = det.detectMarkers(img)
        out.append((img, ids.ravel(), np.array([x.reshape(4, 2) for x in c], float)))
    return cfg, cam, sim, out


def test_edge_refinement_agrees_with_the_numpy_oracles(frames, monkeypatch):
    cfg, cam, sim, data = frames
    ref = corners.EdgeRefiner.for_camera(cam, cfg.dict_info, sim.rays)
    checked = 0
    for img, ids, c in data:
        fast, ok_fast = ref.refine(img, ids, c)
        with monkeypatch.context() as mp:
            mp.setattr(corners.EdgeRefiner, "_band_compiled",
                       lambda self, *a: oracles.band(self, *a))
            mp.setattr(corners, "_fit_edges", oracles.fit_edges)
            slow, ok_slow = ref.refine(img, ids, c)
        assert np.array_equal(ok_fast, ok_slow)
        np.testing.assert_allclose(fast[ok_fast], slow[ok_slow], atol=1e-6)
        checked += int(ok_fast.sum())
    assert checked >= 8


def test_levels_kernel_is_the_sorted_quantile(rng):
    from mapper.detection.edgefit_kernel import levels_kernel

    v = np.concatenate([rng.integers(0, 256, 300), rng.integers(0, 256, 41).astype(float) + 0.5])
    starts, counts = np.array([0, 300]), np.array([300, 41])
    lo, hi = levels_kernel(v.astype(float), starts, counts, 0.15, 0.85)
    for k in range(2):
        s = np.sort(v[starts[k]:starts[k] + counts[k]])
        assert lo[k] == s[int(0.15 * counts[k])] and hi[k] == s[int(0.85 * counts[k])]


def test_compiled_undistortion_matches_the_numpy_newton(rng):
    from mapper.camera.rays import undistort_pixels

    cam = thesis_webcam()
    uv = rng.uniform([0, 0], [cam.width - 1, cam.height - 1], (500, 2))
    np.testing.assert_allclose(undistort_pixels(cam, uv), oracles.undistort_pixels(cam, uv), atol=1e-14)


def test_compiled_pose_lm_matches_numpy(rng):
    from estimator.pnp import refine_pose

    cam = thesis_webcam()
    obj = rng.uniform(-0.15, 0.15, (40, 3))
    T = np.eye(4)
    T[:3, :3] = R_from_r([0.3, -0.2, 0.1])
    T[:3, 3] = [0.05, -0.02, 1.3]
    img = cam.project(obj @ T[:3, :3].T + T[:3, 3]) + rng.normal(0, 0.05, (40, 2))
    img[3] += 5.0                       # an outlier, so the Huber weights matter
    T0 = T.copy()
    T0[:3, 3] += [0.002, -0.001, 0.01]
    T0[:3, :3] = R_from_r([0.01, 0.0, 0.0]) @ T0[:3, :3]
    fast = refine_pose(obj, img, cam, T0)
    slow = oracles.refine_pose(obj, img, cam, T0)
    np.testing.assert_allclose(fast[0], slow[0], atol=1e-12)
    np.testing.assert_allclose(fast[1], slow[1], rtol=1e-9)
    np.testing.assert_allclose(fast[2], slow[2], atol=1e-9)
    assert np.linalg.norm(fast[0][:3, 3] - T[:3, 3]) < 1e-3      # from 10 mm off to the noise level


def test_huber_weights(rng):
    from mapper.solve.robust import huber_weights

    n = np.abs(rng.normal(0, 2, (50, 4)))
    np.testing.assert_array_equal(huber_weights(n, 1.3), oracles.huber_weights(n, 1.3))


def test_kernel_cache_is_keyed_by_the_files_it_calls(tmp_path):
    """An edit to a called module gives its callers a new cache folder, so old machine code never runs."""
    from mapper import jit

    a, b = tmp_path / "a.py", tmp_path / "b.py"
    a.write_text("x = 1\n")
    b.write_text("y = 1\n")
    d0 = jit._cache_dir([str(a), str(b)])
    b.write_text("y = 2\n")
    d1 = jit._cache_dir([str(a), str(b)])
    assert d0 != d1 and d0.startswith(str(tmp_path))
    assert jit._cache_dir([str(a), str(b)]) == d1
