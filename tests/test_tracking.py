"""Tracking by prediction against detection, on rendered frames with exact truth."""

import numpy as np
import pytest

from estimator.pnp import point_covariance
from estimator.prediction import MarkerGrid, codes_match, predicted_poses, view_angles_deg, visible
from estimator.tracker import Tracker
from mapper.camera import thesis_webcam
from mapper.detection.corners import MIN_MODULE_PX
from mapper.sim.simulate import SimConfig, Simulator
from mapper.sim.target import TargetModel
from ramdesign.config import DesignConfig
from ramdesign.transforms import R_from_r, nearest_rotation


@pytest.fixture(scope="module")
def scene():
    cfg = DesignConfig().validate()
    model = TargetModel.from_map(cfg, cfg.design_map())
    cam = thesis_webcam()
    # the linear sensor: these tests check the prediction's mechanics (camera processing: test_corners.py and
    # test_estimate.py, through a webcam's)
    sim = Simulator(model, cam, SimConfig(trajectory="stations", n_stations=2, frames=24, seed=5,
                                          camera_profile="linear"))
    frames = [sim.frame(k) for k in range(len(sim))]
    return model.true_map(), cam, frames


def _centroid_error_mm(T, truth, mm):
    c = mm.all_corners_m().mean(axis=0)
    Tt = np.array(truth["T_cam_ram"])
    return float(np.linalg.norm((T[:3, :3] @ c + T[:3, 3]) - (Tt[:3, :3] @ c + Tt[:3, 3])) * 1000)


def _track(mm, cam, frames, predict):
    tr = Tracker(mm, cam, predict=predict)
    return [tr.track(k, img) for k, (img, _) in enumerate(frames)]


def test_prediction_skips_detection_and_agrees_with_it(scene):
    mm, cam, frames = scene
    pred = _track(mm, cam, frames, True)
    det = _track(mm, cam, frames, False)
    stations = [t["station"] for _, t in frames]
    firsts = {k for k in range(len(frames)) if k == 0 or stations[k] != stations[k - 1]}
    # the first frame of each station must be detected (nothing to predict from, or a jump)
    assert all(not pred[k].predicted for k in firsts)
    assert sum(r.predicted for r in pred) >= len(frames) - 2 * len(firsts)
    e_pred = [_centroid_error_mm(r.pose.T_cam_map, t, mm) for r, (_, t) in zip(pred, frames)]
    e_det = [_centroid_error_mm(r.pose.T_cam_map, t, mm) for r, (_, t) in zip(det, frames)]
    assert np.median(e_pred) < 0.1 and np.median(e_det) < 0.1, (np.median(e_pred), np.median(e_det))
    # no drift: feeding poses back into the prediction must not let errors grow along a static station
    assert max(e_pred) < 0.4, max(e_pred)
    for r in pred:
        R = r.pose.T_cam_map[:3, :3]
        assert np.abs(R.T @ R - np.eye(3)).max() < 1e-9


def test_codes_reject_a_prediction_half_a_module_off(scene):
    mm, cam, frames = scene
    img, truth = frames[3]
    tr = Tracker(mm, cam)
    T = np.array(truth["T_cam_ram"])
    idx, _ = visible(tr.grid, T, cam, MIN_MODULE_PX)
    assert len(idx) >= 3
    assert codes_match(img, tr.grid, idx, T, cam).all()
    c0 = mm.corners_m[mm.ids[0]]
    module_m = np.linalg.norm(c0[1] - c0[0]) / tr.dict.modules
    # a move of the target by 0.1 module is up to 1 / cos(view angle) of that in a steep marker's own
    # foreshortened modules (4x at 75 degrees), so the markers facing the camera are the ones held to it
    facing = idx[view_angles_deg(tr.grid, idx, T) <= 60.0]
    assert len(facing) >= 3
    for axis in (0, 1):
        near, off = T.copy(), T.copy()
        near[axis, 3] += 0.1 * module_m            # a target that moved a little is still recognised
        assert codes_match(img, tr.grid, facing, near, cam).all()
        off[axis, 3] += 0.5 * module_m
        assert not codes_match(img, tr.grid, idx, off, cam).any()
    turned = T.copy()
    turned[:3, :3] = R_from_r([0.0, 0.0, np.radians(90.0)]) @ T[:3, :3]
    assert not codes_match(img, tr.grid, idx, turned, cam).any()


def test_marker_grid_normals_face_a_camera_that_sees_them(scene):
    mm, cam, frames = scene
    grid = MarkerGrid.of(mm, Tracker(mm, cam).refiner.cells)
    _, truth = frames[0]
    T = np.array(truth["T_cam_ram"])
    seen = {int(k) for k in truth["corners_px"]}
    idx, uv = visible(grid, T, cam, MIN_MODULE_PX)
    assert {int(grid.ids[i]) for i in idx} <= seen
    for i, c in zip(idx, uv):
        np.testing.assert_allclose(c, truth["corners_px"][str(grid.ids[i])], atol=1e-6)


def test_predicted_poses_constant_velocity():
    T0, T1 = np.eye(4), np.eye(4)
    T1[:3, :3] = R_from_r([0.0, 0.01, 0.0])
    T1[:3, 3] = [0.001, 0.0, 0.0]
    cands = predicted_poses([(4, T0), (5, T1)], 6)
    assert len(cands) == 2
    np.testing.assert_allclose(cands[0], T1 @ T1, atol=1e-12)
    np.testing.assert_allclose(cands[1], T1)
    assert predicted_poses([(4, T0), (5, T1)], 7) == []              # frame 6 had no pose
    assert len(predicted_poses([(3, T0), (5, T1)], 6)) == 1           # not consecutive: no velocity


def test_nearest_rotation():
    R = R_from_r([0.3, -0.2, 0.5])
    np.testing.assert_allclose(nearest_rotation(R), R, atol=1e-12)
    S = nearest_rotation(R * 1.001 + 1e-4)
    assert np.abs(S.T @ S - np.eye(3)).max() < 1e-12 and np.linalg.det(S) > 0


def test_point_covariance_is_the_pose_covariance_through_finite_differences(rng):
    # the pose's covariance is over a left rotation increment and a translation (R <- exp(dr) R, t <- t + dt)
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R_from_r([0.4, -0.7, 0.2]), [0.05, -0.02, 1.4]
    p = np.array([0.03, 0.08, -0.05])
    A = rng.normal(size=(6, 6))
    cov = A @ A.T * 1e-8
    J = np.empty((3, 6))
    h = 1e-7
    for k in range(6):
        e = np.zeros(6)
        e[k] = h
        Ri = R_from_r(e[:3]) @ T[:3, :3]
        J[:, k] = ((Ri @ p + T[:3, 3] + e[3:]) - (T[:3, :3] @ p + T[:3, 3])) / h
    np.testing.assert_allclose(point_covariance(T, cov, p), J @ cov @ J.T, rtol=1e-5, atol=1e-16)


def test_two_markers_that_disagree_are_both_rejected(scene, rng):
    # an occluder across two markers: their corners move together, so the median no longer tells them apart
    from estimator.pnp import estimate_pose

    mm, cam, frames = scene
    _, truth = frames[0]
    T = np.array(truth["T_cam_ram"])
    ids = np.array(sorted(int(k) for k in truth["corners_px"]))
    assert len(ids) >= 5
    exact = np.stack([cam.project(mm.corners_m[int(i)] @ T[:3, :3].T + T[:3, 3]) for i in ids])
    assert estimate_pose(ids, exact, mm.corners_m, cam).rejected_ids == ()
    corners = exact + rng.normal(0, 0.03, exact.shape)
    bad = ids[:2]
    corners[0] += [0.8, -0.5]
    corners[1] += [-0.6, 0.7]
    pose = estimate_pose(ids, corners, mm.corners_m, cam)
    assert set(pose.rejected_ids) == set(int(b) for b in bad)
    assert np.linalg.norm(pose.T_cam_map[:3, 3] - T[:3, 3]) * 1000 < 0.3


def _markers_on_a_cube(n_markers: int, side_m: float = 0.088) -> tuple[dict[int, np.ndarray], np.ndarray]:
    """Map corners (id -> (4,3) m) of markers on the faces of a 0.3 m cube, and the cube's centre."""
    normals = [(0, 0, -1), (1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0)]
    out = {}
    for k in range(n_markers):
        n = np.array(normals[k % len(normals)], float)
        a = np.cross(n, [0.3, 0.5, 0.8])
        a /= np.linalg.norm(a)
        b = np.cross(n, a)
        c = 0.15 * n + 0.06 * (k // len(normals)) * a
        h = side_m / 2
        out[k] = np.array([c - h * a - h * b, c + h * a - h * b, c + h * a + h * b, c - h * a + h * b])
    return out, np.zeros(3)


def _cube_seen_at_1_6_m(n_markers: int):
    """(camera, map corners, centre, ids, T_cam_map, the corners' exact pixels (n,4,2)) of the cube's markers
    seen by the thesis's webcam from 1.6 m."""
    cam = thesis_webcam()
    corners_m, centre = _markers_on_a_cube(n_markers)
    ids = np.array(sorted(corners_m))
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R_from_r([2.6, 0.3, -0.2]), [0.05, -0.02, 1.6]
    true_px = np.array([cam.project(corners_m[i] @ T[:3, :3].T + T[:3, 3]) for i in ids])
    return cam, corners_m, centre, ids, T, true_px


def test_gls_pose_is_the_whitened_least_squares_solution(rng):
    from scipy.optimize import least_squares

    from estimator.pnp import refine_pose_gls
    from tests import oracles

    cam = thesis_webcam()
    corners_m, _ = _markers_on_a_cube(4)
    obj = np.vstack([corners_m[k] for k in range(4)])
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R_from_r([2.5, -0.3, 0.2]), [0.02, -0.03, 1.5]
    L = [np.tril(rng.normal(0, 0.3, (8, 8)), -1) + np.diag(rng.uniform(0.5, 1.5, 8)) for _ in range(4)]
    Wb = np.array([np.linalg.inv(l @ l.T) for l in L])          # weights: the inverse covariances
    img = cam.project(obj @ T[:3, :3].T + T[:3, 3]) + 0.05 * np.concatenate(
        [(l @ rng.normal(size=8)).reshape(4, 2) for l in L])
    T0 = T.copy()
    T0[:3, 3] += [0.001, 0.002, -0.01]
    Tg, A, r, chi = refine_pose_gls(obj, img, cam, T0, Wb)
    Ws = [np.linalg.cholesky(w).T for w in Wb]                  # r^T W r = |U r|^2 with W = U^T U

    def whitened(x):
        Tx = T0.copy()
        Tx[:3, :3], Tx[:3, 3] = R_from_r(x[:3]) @ T0[:3, :3], T0[:3, 3] + x[3:]
        res, _ = oracles._pose_residuals(Tx, obj, img, cam.K, cam.dist14)
        return np.concatenate([Ws[k] @ res[4 * k:4 * k + 4].ravel() for k in range(4)])

    x = least_squares(whitened, np.zeros(6), xtol=1e-15, ftol=1e-15, gtol=1e-15).x
    Tl = T0.copy()
    Tl[:3, :3], Tl[:3, 3] = R_from_r(x[:3]) @ T0[:3, :3], T0[:3, 3] + x[3:]
    np.testing.assert_allclose(Tg[:3, 3], Tl[:3, 3], atol=1e-9)
    np.testing.assert_allclose(Tg[:3, :3], Tl[:3, :3], atol=1e-9)
    res, J = oracles._pose_residuals(Tg, obj, img, cam.K, cam.dist14)
    np.testing.assert_allclose(r, res, atol=1e-9)
    assert chi == pytest.approx(sum(res[4 * k:4 * k + 4].ravel() @ Wb[k] @ res[4 * k:4 * k + 4].ravel()
                                    for k in range(4)), rel=1e-9)
    Jb = J.reshape(4, 8, 6)
    np.testing.assert_allclose(A, sum(Jb[k].T @ Wb[k] @ Jb[k] for k in range(4)), rtol=1e-9)


def test_pose_covariance_follows_correlated_corner_errors(rng):
    """Corners of one marker err together (one homography fit makes them): drawn with such a covariance, the
    spread of the target centre's error along each axis of the reported covariance is what it reports (two
    markers, so each marker's size sets the distance; corners taken as independent report 2x the spread
    along the line of sight there)."""
    from estimator.pnp import estimate_pose

    cam, corners_m, centre, ids, T, true_px = _cube_seen_at_1_6_m(2)
    # per marker: the four corners' outward (size) errors anti-correlated, their turns correlated, as the
    # refiner's homography fits give them (``pnp.block_weights``), at 0.02-0.06 px a coordinate
    covs = []
    for k in range(len(ids)):
        c = true_px[k].mean(axis=0)
        out = (true_px[k] - c) / np.linalg.norm(true_px[k] - c, axis=1)[:, None]
        size = np.concatenate(out) / 2.0
        turn = np.concatenate(np.c_[-out[:, 1], out[:, 0]]) / 2.0
        covs.append(rng.uniform(0.02, 0.06) ** 2 * (np.eye(8) - 0.8 * np.outer(size, size)
                                                    + 0.8 * np.outer(turn, turn)))
    covs = np.array(covs)
    chol = np.linalg.cholesky(covs)
    sigma = np.sqrt(np.trace(covs, axis1=1, axis2=2) / 8.0)
    errors, reported = [], []
    for _ in range(400):
        noisy = true_px + np.einsum("kab,kb->ka", chol, rng.normal(size=(len(ids), 8))).reshape(-1, 4, 2)
        pose = estimate_pose(ids, noisy, corners_m, cam, T, sigma_px=sigma, corner_cov=covs)
        errors.append(pose.T_cam_map[:3, :3] @ centre + pose.T_cam_map[:3, 3] - (T[:3, :3] @ centre + T[:3, 3]))
        reported.append(point_covariance(pose.T_cam_map, pose.cov, centre))
    w, V = np.linalg.eigh(np.mean(reported, axis=0))
    ratio = np.var(np.array(errors) @ V, axis=0) / w
    assert np.all((ratio > 0.8) & (ratio < 1.25)), ratio


def test_a_marker_its_own_covariance_cannot_explain_is_left_out(rng, monkeypatch):
    """Five markers drawn with their corner covariances, one of them turned by four of its sigmas (0.08 px a
    corner: the pixel-RMS rejection, at 0.15 px, keeps it): the pose leaves it out and lands where the other
    four put it; unbiased, no marker is left out in 200 draws (chi^2 of 8 over 30: 1 in 5000)."""
    from estimator import pnp

    cam, corners_m, _, ids, T, true_px = _cube_seen_at_1_6_m(5)
    s = 0.02
    covs = np.repeat((s ** 2 * np.eye(8))[None], len(ids), axis=0)
    sig = np.full(len(ids), s)

    def pose(px, keep=slice(None)):
        return pnp.estimate_pose(ids[keep], px[keep], corners_m, cam, T, sigma_px=sig[keep], corner_cov=covs[keep])

    assert sum(len(pose(true_px + rng.normal(0, s, true_px.shape)).rejected_ids) for _ in range(200)) == 0
    c = true_px[2].mean(axis=0)
    turn = np.c_[-(true_px[2] - c)[:, 1], (true_px[2] - c)[:, 0]]
    biased = true_px.copy()
    biased[2] += turn * (4 * s / np.linalg.norm(turn, axis=1)[:, None])
    noisy = biased + rng.normal(0, s, true_px.shape)
    p = pose(noisy)
    assert p.rejected_ids == (int(ids[2]),)
    np.testing.assert_allclose(p.T_cam_map, pose(noisy, np.arange(5) != 2).T_cam_map, atol=1e-9)
    monkeypatch.setattr(pnp, "CONSISTENCY_CHI2", np.inf)     # without the test the biased marker stays in
    assert pose(noisy).rejected_ids == ()
