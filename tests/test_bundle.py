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
    # the root's observations (no global columns), one observation out of use and uneven corner weights
    import oracles

    P = _problem(rng, intr=intr, F=7, M=5)
    P.active[3] = False
    w = rng.uniform(0.5, 2.0, (len(P.obs_f), 4))
    ne = bundle.normal_equations(P, w, 1e-3)
    S, rhs, Uinv, bf, cost, Wo, Wi = oracles.normal_equations(P, w, 1e-3)
    for got, want in ((ne.S, S), (ne.rhs, rhs), (ne.Uinv, Uinv), (ne.bf, bf), (ne.Wo, Wo), (ne.Wi, Wi)):
        np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-10 * max(np.abs(want).max(initial=0), 1e-300))
    assert ne.cost == pytest.approx(cost, rel=1e-12)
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
