"""Bundle adjustment: analytic Jacobians against finite differences; recovery of a synthetic map."""

import numpy as np
import pytest

from mapper.solve import bundle
from mapper.camera import thesis_webcam
from ramdesign.geometry import marker_corners_local
from ramdesign.transforms import R_from_r


def _problem(rng, *, intr=False, F=6, M=4):
    cam = thesis_webcam()
    R_m = np.array([R_from_r(rng.normal(0, 0.4, 3)) for _ in range(M)])
    t_m = rng.normal(0, 0.08, (M, 3))
    R_f = np.array([R_from_r(np.r_[np.pi, 0, 0] + rng.normal(0, 0.2, 3)) for _ in range(F)])
    t_f = np.c_[rng.normal(0, 0.05, (F, 2)), rng.uniform(0.5, 0.9, F)]
    obs_f = np.repeat(np.arange(F), M)
    obs_m = np.tile(np.arange(M), F)
    X = marker_corners_local(0.088)
    P = bundle.Problem(obs_f, obs_m, np.zeros((F * M, 4, 2)), X, R_m, t_m, R_f, t_f, cam.K.copy(), cam.dist14.copy(),
                       root=0, refine_intrinsics=intr)
    P.uv = bundle.corner_residuals(P, jacobians=False) + rng.normal(0, 0.3, (F * M, 4, 2))
    return P


@pytest.mark.parametrize("intr", [False, True])
def test_jacobians_match_finite_differences(rng, intr):
    P = _problem(rng, intr=intr)
    r, Jf, Jm, Ji = bundle.corner_residuals(P)
    F, M = len(P.R_f), len(P.R_m)
    h = 1e-6
    for k in range(6):
        d = np.zeros(6)
        d[k] = h
        zf, zm = np.zeros((F, 6)), np.zeros((M, 6))
        plus = bundle.corner_residuals(bundle.apply_step(P, zf + d, zm, None), jacobians=False)
        minus = bundle.corner_residuals(bundle.apply_step(P, zf - d, zm, None), jacobians=False)
        np.testing.assert_allclose(Jf[..., k], (plus - minus) / (2 * h), rtol=1e-5, atol=1e-4)
        plus = bundle.corner_residuals(bundle.apply_step(P, zf, zm + d, None), jacobians=False)
        minus = bundle.corner_residuals(bundle.apply_step(P, zf, zm - d, None), jacobians=False)
        np.testing.assert_allclose(Jm[..., k], (plus - minus) / (2 * h), rtol=1e-5, atol=1e-4)
    if intr:
        for k in range(9):
            d = np.zeros(9)
            step = 1e-4 if k < 4 else 1e-7
            d[k] = step
            z6f, z6m = np.zeros((F, 6)), np.zeros((M, 6))
            plus = bundle.corner_residuals(bundle.apply_step(P, z6f, z6m, d), jacobians=False)
            minus = bundle.corner_residuals(bundle.apply_step(P, z6f, z6m, -d), jacobians=False)
            np.testing.assert_allclose(Ji[..., k], (plus - minus) / (2 * step), rtol=1e-5, atol=1e-3)


@pytest.mark.parametrize("intr", [False, True])
def test_compiled_normal_equations_match_the_numpy_jacobians(rng, intr):
    # the compiled blocks and frame elimination against the same sums from corner_residuals' Jacobians, with
    # the root's observations (no global columns), one observation out of use, uneven corner weights and
    # correlated corner noise (each observation's information a random 8 x 8 shape), one corner out of use
    import oracles

    from mapper.corner_information import pack

    P = _problem(rng, intr=intr, F=7, M=5)
    P.active[3] = False
    w = rng.uniform(0.5, 2.0, (len(P.obs_f), 4))
    w[5, 2] = 0.0
    A = rng.normal(0, 1, (len(P.obs_f), 8, 8))
    P.joint = pack(A @ A.transpose(0, 2, 1) + 0.1 * np.eye(8))
    ne = bundle.normal_equations(P, w, 1e-3)
    S, rhs, Uinv, bf, cost, Wo, Wi = oracles.normal_equations(P, w, 1e-3)
    for got, want in ((ne.S, S), (ne.rhs, rhs), (ne.Uinv, Uinv), (ne.bf, bf), (ne.Wo, Wo), (ne.Wi, Wi)):
        np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-10 * max(np.abs(want).max(initial=0), 1e-300))
    assert ne.cost == pytest.approx(cost, rel=1e-12)
    assert bundle.weighted_cost(P, w) == pytest.approx(cost, rel=1e-12)
    np.testing.assert_allclose(bundle.corner_residuals(P, jacobians=False), bundle.corner_residuals(P)[0],
                               rtol=0, atol=1e-9)


def test_solve_recovers_a_perturbed_map(rng):
    P = _problem(rng, F=12, M=5)
    P.uv = np.zeros_like(P.uv)
    P.uv = bundle.corner_residuals(P, jacobians=False)            # exact observations: the projections
    truth = (P.R_m.copy(), P.t_m.copy())
    zf = rng.normal(0, 0.01, (len(P.R_f), 6))
    zm = rng.normal(0, 0.01, (len(P.R_m), 6))
    zm[P.root] = 0
    start = bundle.apply_step(P, zf, zm, None)
    out, info = bundle.solve(start, delta_px=5.0, iterations=50)
    assert info["iterations"] < 40
    np.testing.assert_allclose(out.t_m, truth[1], atol=1e-9)
    np.testing.assert_allclose(out.R_m, truth[0], atol=1e-9)


def test_corners_weighed_by_their_own_covariance_give_a_better_map(rng):
    """Corners whose noise is long in one direction (a marker seen obliquely: 0.3 px along its sides' normal,
    0.03 px across, each corner its own direction) weighed by that 2 x 2 covariance instead of one sigma a
    corner: the marker poses come out closer to the truth, over several noise draws."""
    P = _problem(rng, F=30, M=5)
    P.uv = np.zeros_like(P.uv)
    exact = bundle.corner_residuals(P, jacobians=False)
    truth = P.t_m.copy()
    O = len(P.obs_f)
    angle = rng.uniform(0, np.pi, (O, 4))
    d = np.stack([np.cos(angle), np.sin(angle)], axis=-1)              # each corner's noisy direction
    s_long, s_short = 0.3, 0.03
    cov = (s_long ** 2 * d[..., :, None] * d[..., None, :]
           + s_short ** 2 * (np.eye(2) - d[..., :, None] * d[..., None, :]))
    s2 = np.trace(cov, axis1=-2, axis2=-1).mean() / 2                   # the isotropic model's sigma^2
    inv = np.linalg.inv(cov) * s2
    shape = np.stack([inv[..., 0, 0], inv[..., 0, 1], inv[..., 1, 1]], axis=-1)
    errs = {False: [], True: []}
    for _ in range(4):
        noise = np.einsum("okij,okj->oki", np.linalg.cholesky(cov), rng.normal(size=(O, 4, 2)))
        for aniso in (False, True):
            Q = bundle.Problem(P.obs_f, P.obs_m, exact + noise, P.X, P.R_m, P.t_m, P.R_f, P.t_f, P.K, P.dist,
                               root=P.root, shape=shape if aniso else None)
            out, _ = bundle.solve(Q, delta_px=10.0, iterations=50)
            errs[aniso].append(np.sqrt(np.mean((out.t_m - truth) ** 2)))
    iso, aniso = np.mean(errs[False]), np.mean(errs[True])
    assert aniso < 0.6 * iso, (aniso, iso)


def test_corners_weighed_by_their_joint_covariance_give_a_better_map(rng):
    """Corners whose errors are shared (a marker's sides fitted as lines: two corners on a side move together;
    here each observation's eight coordinates moved by four random common errors of 0.3 px and 0.03 px of
    their own) weighed by their joint 8 x 8 covariance instead of each corner's 2 x 2 block of it: the
    marker poses come out closer to the truth, over several noise draws."""
    from mapper.corner_information import corner_shapes, joint_shapes

    P = _problem(rng, F=30, M=5)
    P.uv = np.zeros_like(P.uv)
    exact = bundle.corner_residuals(P, jacobians=False)
    truth = P.t_m.copy()
    O = len(P.obs_f)
    B = rng.normal(0, 0.3 / np.sqrt(2), (O, 8, 4))
    cov8 = B @ B.transpose(0, 2, 1) + 0.03 ** 2 * np.eye(8)
    blocks = np.stack([cov8[:, 2 * k:2 * k + 2, 2 * k:2 * k + 2] for k in range(4)], axis=1)
    sigma = np.sqrt(np.trace(cov8, axis1=-2, axis2=-1) / 8)
    ok = np.ones(O, bool)
    shape, joint = corner_shapes(blocks, sigma, ok), joint_shapes(cov8, sigma, ok)
    w = (np.median(sigma) / sigma) ** 2
    errs = {False: [], True: []}
    for _ in range(4):
        noise = np.einsum("oij,oj->oi", np.linalg.cholesky(cov8), rng.normal(size=(O, 8))).reshape(O, 4, 2)
        for use_joint in (False, True):
            Q = bundle.Problem(P.obs_f, P.obs_m, exact + noise, P.X, P.R_m, P.t_m, P.R_f, P.t_f, P.K, P.dist,
                               root=P.root, weight=w, shape=shape, joint=joint if use_joint else None)
            out, _ = bundle.solve(Q, delta_px=10.0, iterations=50)
            errs[use_joint].append(np.sqrt(np.mean((out.t_m - truth) ** 2)))
    blocks_err, joint_err = np.mean(errs[False]), np.mean(errs[True])
    assert joint_err < 0.6 * blocks_err, (joint_err, blocks_err)


def test_the_maps_covariance_weighs_each_corner_by_its_own_block(rng):
    """The map is solved with each marker's joint corner information, but its reported covariance takes each
    corner's own 2 x 2 block (``uncertainty``'s docstring: the joint one leans on the quadrilateral's size,
    which view-dependent biases move), so it is the same whatever joint shape the solve had."""
    import dataclasses

    from mapper.corner_information import pack
    from mapper.solve import uncertainty

    P, _ = bundle.solve(_problem(rng, F=8, M=4), delta_px=10.0)
    A = rng.normal(0, 1, (len(P.obs_f), 8, 8))
    joint = dataclasses.replace(P, joint=pack(A @ A.transpose(0, 2, 1) + 0.1 * np.eye(8)))
    assert not np.allclose(bundle.normal_equations(joint, np.ones((len(P.obs_f), 4)), 0.0).S,
                           bundle.normal_equations(P, np.ones((len(P.obs_f), 4)), 0.0).S)
    (cov_j, s2_j), (cov, s2) = uncertainty.global_covariance(joint, "model"), uncertainty.global_covariance(P, "model")
    np.testing.assert_allclose(cov_j, cov, rtol=1e-12, atol=0)
    assert s2_j == pytest.approx(s2, rel=1e-12)
