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
def frame():
    """One rendered webcam frame of the default target, its camera, ray map and true marker corners."""
    cfg = DesignConfig().validate()
    cam = thesis_webcam()
    sim = Simulator(TargetModel.from_map(cfg, cfg.design_map()), cam, SimConfig(frames=4, seed=3))
    img, truth = sim.frame(1)
    return cfg, cam, sim.rays, img, {int(k): np.array(v) for k, v in truth["corners_px"].items()}


@pytest.mark.parametrize("marker_id", [0, 3, 8, 12])
@pytest.mark.parametrize("union", [False, True])
def test_group_tables_match_the_oracle(marker_id, union):
    from mapper.detection import edge_groups
    from ramdesign.dictionaries import resolve_dictionary
    from ramdesign.marker_image import marker_cells

    d = resolve_dictionary("ARUCO_MIP_36h12")
    dep = edge_groups.depths(marker_cells(d, marker_id))
    table = edge_groups.group_table(dep, 8, 1.15, 0.5, 0.25, union)
    c = -1.0 + (np.arange(table.shape[0]) + 0.5) * edge_groups.TABLE_STEP
    U, V = np.meshgrid(c, c, indexing="ij")
    np.testing.assert_array_equal(table, oracles.classify(U, V, dep, 8, 1.15, 0.5, 0.25, union))
    assert len(np.unique(table[table >= 0])) >= 8          # the outer edges and several inner ones


def test_pixel_selection_matches_the_oracle(frame):
    from mapper.detection import edge_groups
    from mapper.camera.rays import undistort_pixels

    cfg, cam, rays, img, truth = frame
    fx = cam.K[0, 0]
    ref = corners.EdgeRefiner.for_camera(cam, cfg.dict_info, rays)
    checked = 0
    for mid, T in truth.items():
        H = corners.homographies(corners.UNIT_SQUARE * 8, (undistort_pixels(cam, T) * fx)[None])[0]
        lo, hi = T.min(0) - 20, T.max(0) + 20
        if lo.min() < 0 or hi[0] >= cam.width or hi[1] >= cam.height:
            continue
        box = np.array([lo[0], hi[0], lo[1], hi[1]], np.int64)
        area = (box[1] - box[0]) * (box[3] - box[2])
        X, Y, V, Q = np.empty(area), np.empty(area), np.empty(area), np.empty(area, np.int64)
        wide = ref.group_table(mid, wide=True)
        poly = ref.outlines(H[None], fx, 8)[0]
        n = edge_groups.scan_box(rays.x, rays.y, img, fx, np.linalg.inv(H), box, poly, wide,
                                 np.ones(28, np.int64), 8, 10.0, X, Y, V, Q)
        # the outline only saves work: the whole box gives the same candidates
        whole = np.array([[box[0] - 1, box[2] - 1], [box[1] + 1, box[2] - 1], [box[1] + 1, box[3] + 1],
                          [box[0] - 1, box[3] + 1]], float)
        X2, Y2, V2, Q2 = np.empty(area), np.empty(area), np.empty(area), np.empty(area, np.int64)
        n2 = edge_groups.scan_box(rays.x, rays.y, img, fx, np.linalg.inv(H), box, whole, wide,
                                  np.ones(28, np.int64), 8, 10.0, X2, Y2, V2, Q2)
        assert n2 == n and np.array_equal(X2[:n], X[:n]) and np.array_equal(V2[:n], V[:n])
        Gr, B = np.empty(n, np.int64), np.empty(n)
        edge_groups.classify_points(X, Y, n, np.linalg.inv(H), ref.group_table(mid), 8, Gr, B)
        want = oracles.select(rays.x, rays.y, img, fx, H, box, ref.depths(mid), 8, corners.END_MODULES,
                              corners.HALF_WINDOW_MODULES, corners.JUNCTION_MODULES)
        assert sorted(want) == sorted(set(Gr[Gr >= 0].tolist()))
        for g, rows in want.items():
            got = np.stack([X[:n][Gr == g], Y[:n][Gr == g], V[:n][Gr == g], Q[:n][Gr == g]], axis=1)
            np.testing.assert_array_equal(got, rows)
        checked += 1
    assert checked >= 3


@pytest.mark.parametrize("blur,weighted,usm", [("tied", False, 0.0), ("free", False, 0.0), ("tied", True, 0.0),
                                               ("tied", False, 0.8), ("free", False, 0.8)])
def test_edge_fit_matches_the_oracle(frame, blur, weighted, usm):
    """Both blur models: the sites' blurs tied through a camera's variances (a bilinear demosaic's, as
    ``site_blur`` measures it), and fitted freely per site (what it measures them from); pixels weighted
    (as through a tone curve undone); and an unsharp mask in the model (``sharpening``), against the oracle's
    Jacobian by finite differences of the profile."""
    from mapper.detection.edgefit_kernel import NP, fit_edges, levels
    from mapper.camera.rays import undistort_pixels

    cfg, cam, rays, img, truth = frame
    fx = cam.K[0, 0]
    ref = corners.EdgeRefiner.for_camera(cam, cfg.dict_info, rays)
    mid, T = max(truth.items(), key=lambda kv: np.ptp(kv[1][:, 0]))
    H = corners.homographies(corners.UNIT_SQUARE * 8, (undistort_pixels(cam, T) * fx)[None])[0]
    box = np.array([T[:, 0].min() - 20, T[:, 0].max() + 20, T[:, 1].min() - 20, T[:, 1].max() + 20], np.int64)
    groups = oracles.select(rays.x, rays.y, img, fx, H, box, ref.depths(mid), 8, 1.15, 0.5, 0.25)
    keys = [g for g in sorted(groups) if len(groups[g]) >= 20]
    rows = [groups[g][np.argsort(groups[g][:, 3], kind="stable")] for g in keys]     # by class, as ``bucket``
    x, y, v, q = (np.concatenate([r[:, i] for r in rows]) for i in range(4))
    counts = np.array([len(r) for r in rows])
    starts = np.r_[0, np.cumsum(counts)[:-1]]
    counts4 = np.array([[np.sum(r[:, 3] == c) for c in range(4)] for r in rows])
    starts4 = starts[:, None] + np.c_[np.zeros(len(rows), int), np.cumsum(counts4, axis=1)[:, :-1]]
    lo, hi = levels(v, starts, counts, 0.15, 0.85)
    from mapper.detection.edge_groups import marker_line

    P0 = np.zeros((len(keys), NP))
    Hi = np.linalg.inv(H)
    for t, g in enumerate(keys):
        l = Hi.T @ np.array(marker_line(g // 7, g % 7, 8))
        nn = np.hypot(l[0], l[1])
        P0[t, :2] = np.arctan2(l[1], l[0]), -l[2] / nn + 0.3            # a start 0.3 px off
        P0[t, 4:] = 0.2
    P0[:, 2], P0[:, 3] = lo, hi - lo
    blur_var = (np.array([[0.28, 0.0, 0.27], [-0.26, 0.0, -0.07], [-0.07, 0.0, -0.26], [0.05, 0.0, 0.06]])
                if blur == "tied" else np.zeros((0, 3)))
    P = P0.copy()
    sw = 1.0 / np.sqrt(0.5 + v / 128.0) if weighted else np.ones(len(v))
    mask = np.array([usm, 1.1 ** 2])
    C = fit_edges(x, y, v, sw, starts4, counts4, P, 6, np.zeros((len(P), NP, NP)), blur_var, mask)
    P_ref, C_ref = oracles.fit_edges(x, y, v, q, starts, counts, P0, 6, blur_var, sw, usm=tuple(mask))
    np.testing.assert_allclose(P[:, :2], P_ref[:, :2], atol=1e-5)
    np.testing.assert_allclose(P[:, 2:], P_ref[:, 2:], rtol=1e-4, atol=1e-3)
    np.testing.assert_allclose(C, C_ref, rtol=1e-4)
    assert len(P) >= 8
    if blur == "tied":
        np.testing.assert_array_equal(P[:, 5:], P0[:, 5:])          # the tied fit leaves the other blurs


def test_homography_solve_matches_least_squares(rng):
    from scipy.optimize import least_squares

    from mapper.detection.edge_groups import marker_line
    from mapper.detection.homography_kernel import homography_solve

    m = 8
    H = np.array([[11.0, 0.8, 300.0], [-0.4, 9.5, 200.0], [2e-4, -3e-4, 1.0]])
    bias = np.array([0.35, 0.4, 0.3, 0.38])
    gside = np.array([0, 0, 0, 1, 1, 2, 2, 2, 3, 3])
    gk = np.array([0, 1, 3, 0, 2, 0, 1, 4, 0, 1])
    Hi = np.linalg.inv(H)
    nrm, cen = np.zeros((10, 2)), np.zeros((10, 2))
    for t in range(10):
        l = Hi.T @ np.array(marker_line(gside[t], gk[t], m))
        nn = np.hypot(l[0], l[1])
        nrm[t] = l[:2] / nn
        # a point on the marker line, moved towards black by its side's bias, plus noise
        p = -l[2] / nn * nrm[t] + rng.uniform(-30, 30) * np.array([-nrm[t, 1], nrm[t, 0]])
        cen[t] = p - (bias[gside[t]] + rng.normal(0, 0.02)) * nrm[t]
    sd_d, sd_t = np.full(10, 0.02), np.full(10, 1e-3)
    H0 = H.copy()
    H0[:2, 2] += [0.5, -0.3]
    Hk, bk, used, chi2, _ = homography_solve(nrm, cen, sd_d, sd_t, np.ones(10, bool), gside, gk, m, H0, 20,
                                             1e9, 0.0)
    q0 = np.r_[H0.ravel()[:8], np.zeros(4)]
    sol = least_squares(oracles.line_residuals, q0, args=(nrm, cen, sd_d, sd_t, gside, gk, m), xtol=1e-14,
                        ftol=1e-14, gtol=1e-14, x_scale="jac")
    np.testing.assert_allclose(Hk.ravel()[:8], sol.x[:8], rtol=1e-6, atol=1e-8)
    np.testing.assert_allclose(bk, sol.x[8:], atol=1e-6)
    np.testing.assert_allclose(bk, bias, atol=0.05)      # the bias recovered, to the noise
    assert used.all()

    # a side whose inner lines all failed their fits (here: 3 px off) borrows the other sides' mean bias, and
    # the failed lines move nothing (counted as inner edges, they left that side's bias free); borrowed to
    # within 0.05 px, that side's corners are less certain across it, by about that, than with the mean exact
    from mapper.detection.homography_kernel import corner_covariance

    good = ~((gside == 2) & (gk > 0))
    cen_bad = cen.copy()
    cen_bad[~good] += 3.0 * nrm[~good]
    var_across = []
    for borrow_sd in (0.0, 0.05):
        Hb, bb, used_b, _, JtJ = homography_solve(nrm, cen_bad, sd_d, sd_t, good, gside, gk, m, H0, 20, 1e9,
                                                  borrow_sd)
        sol = least_squares(oracles.line_residuals, q0, args=(nrm[good], cen[good], sd_d[good], sd_t[good],
                            gside[good], gk[good], m, borrow_sd), xtol=1e-14, ftol=1e-14, gtol=1e-14,
                            x_scale="jac")
        np.testing.assert_allclose(Hb.ravel()[:8], sol.x[:8], rtol=1e-6, atol=1e-8)
        assert not used_b[~good].any()
        cov = corner_covariance(Hb, JtJ, 1.0, m)
        n2 = nrm[(gside == 2) & (gk == 0)][0]           # side 2 runs from corner 2 to corner 3
        var_across.append(float(n2 @ cov[4:6, 4:6] @ n2))
        if borrow_sd > 0:                                # the borrowed bias is that side's own parameter now
            np.testing.assert_allclose(bb, sol.x[8:], atol=1e-6)
            assert bb[2] == pytest.approx(np.mean(bb[[0, 1, 3]]), abs=3 * borrow_sd)
    assert 0.5 < (var_across[1] - var_across[0]) / 0.05 ** 2 < 1.2, var_across


def test_levels_kernel_is_the_sorted_quantile(rng):
    from mapper.detection.edgefit_kernel import levels as levels_kernel

    v = np.concatenate([rng.integers(0, 256, 300), rng.integers(0, 256, 41).astype(float) + 0.5])
    starts, counts = np.array([0, 300]), np.array([300, 41])
    lo, hi = levels_kernel(v.astype(float), starts, counts, 0.15, 0.85)
    for k in range(2):
        s = np.sort(v[starts[k]:starts[k] + counts[k]])
        assert lo[k] == s[int(0.15 * counts[k])] and hi[k] == s[int(0.85 * counts[k])]


def test_edge_profile_matches_the_normal_distribution():
    """The edge fit's own exponential and erf (written so that its pixel loop vectorises) against scipy's."""
    from numba import njit
    from scipy.stats import norm

    from mapper.detection.edgefit_kernel import phi_Phi

    @njit
    def profile(z):
        out = np.empty((z.shape[0], 2))
        for i in range(z.shape[0]):
            out[i, 0], out[i, 1] = phi_Phi(z[i])
        return out

    z = np.linspace(-9.0, 9.0, 36001)
    got = profile(z)
    inside = np.abs(z) <= 6.0
    assert np.max(np.abs(got[inside, 0] / norm.pdf(z[inside]) - 1.0)) < 1e-11
    assert np.max(np.abs(got[:, 1] - norm.cdf(z))) < 1.5e-7
    assert np.all(got[~inside, 0] < 1e-8)      # capped: flat beyond six sigmas



@pytest.mark.parametrize("blur", ["tied", "free"])
def test_the_sharpened_edge_models_gradient_is_its_costs(rng, blur):
    """The edge fit's normal equations with an unsharp mask in the model (``sharpening``): the gradient J^T r
    they return is half the finite-difference gradient of the cost they return, in every parameter, and at the
    parameters a sharpened edge was made with its cost is a fraction of the plain step's."""
    from mapper.detection.edgefit_kernel import NP, normal_equations

    n = 400
    x, y = rng.uniform(-3, 3, n), rng.uniform(-10, 10, n)
    z = (np.cos(0.1) * x + np.sin(0.1) * y - 0.2) / 0.9
    from scipy.stats import norm

    v = 60 + 140 * (1.8 * norm.cdf(z) - 0.8 * norm.cdf(z / 1.5)) + rng.normal(0, 2, n)
    st, ct = np.array([0, 100, 200, 300]), np.full(4, 100)
    # isotropic site offsets: the kernel's Jacobian leaves out how a site's blur turns with the edge's normal
    blur_var = (np.array([[0.02, 0.0, 0.02], [-0.01, 0.0, -0.01], [0.01, 0.0, 0.01], [-0.02, 0.0, -0.02]])
                if blur == "tied" else np.zeros((0, 3)))
    q = np.array([0.1, 0.2, 60.0, 140.0, np.log(0.9), np.log(0.88), np.log(0.92), np.log(0.9)])
    usm = np.array([0.8, 1.35 ** 2 - 0.9 ** 2])             # the mask the pixels were made with
    A, g = np.zeros((NP, NP)), np.zeros(NP)
    cost = normal_equations(x, y, v, np.ones(n), st, ct, q, A, g, blur_var, usm)
    num = np.zeros(NP)
    for i in range(NP):
        h = 1e-6 * max(1.0, abs(q[i]))
        dq = np.zeros(NP)
        dq[i] = h
        num[i] = (normal_equations(x, y, v, np.ones(n), st, ct, q + dq, A.copy(), g.copy(), blur_var, usm)
                  - normal_equations(x, y, v, np.ones(n), st, ct, q - dq, A.copy(), g.copy(), blur_var, usm)) / (4 * h)
    used = slice(0, 5) if blur == "tied" else slice(0, NP)        # tied: the other blurs stay put
    np.testing.assert_allclose(g[used], num[used], rtol=2e-5)
    plain = normal_equations(x, y, v, np.ones(n), st, ct, q, A.copy(), g.copy(), blur_var, np.zeros(2))
    assert cost < 0.2 * plain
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
    w = rng.uniform(0.3, 3.0, 40)
    fast = refine_pose(obj, img, cam, T0, weights=w)
    slow = oracles.refine_pose(obj, img, cam, T0, weights=w)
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


def test_warm_up_lists_every_kernel_module_and_cold_caches_are_seen(tmp_path, monkeypatch):
    """``python -m mapper.warm`` imports KERNEL_MODULES to tell whether anything needs compiling: a new
    module of kernels missing from it would compile on a user's first run again. And a kernel whose cache
    folder is empty counts as cold."""
    import importlib
    from pathlib import Path

    from mapper import jit, warm

    root = Path(__file__).resolve().parent.parent
    users = {str(p.relative_to(root).with_suffix("")).replace("/", ".")
             for pkg in ("mapper", "estimator", "ramdesign") for p in (root / pkg).rglob("*.py")
             if "from mapper.jit import njit" in p.read_text()}
    assert users and users == set(warm.KERNEL_MODULES)
    for name in warm.KERNEL_MODULES:
        importlib.import_module(name)
    assert len(jit._CACHE_DIRS) >= len(warm.KERNEL_MODULES)     # each registered its cache folders
    compiled = tmp_path / "numba-compiled" / "mapper_0123"
    compiled.mkdir(parents=True)
    (compiled / "kernel.f-10.py311.nbi").write_bytes(b"")
    monkeypatch.setattr(jit, "_CACHE_DIRS", {str(tmp_path / "numba-compiled")})
    assert not jit.cold_kernels()
    jit._CACHE_DIRS.add(str(tmp_path / "numba-never-compiled"))
    assert jit.cold_kernels()


def test_loading_the_kernels_skips_numbas_blas_probe_and_keeps_its_linear_algebra():
    """``corners.load_kernels`` sets numba up without importing scipy's linear algebra (0.2 s of every
    command's start, ``jit.without_blas_probe``), nor does mapping need scipy, while a kernel that does call
    BLAS still compiles and runs. In a fresh interpreter: what a command's process has imported is the point."""
    import subprocess
    import sys

    code = """
import sys
import numpy as np
from mapper.camera import thesis_webcam
from mapper.detection import corners
from ramdesign.dictionaries import resolve_dictionary
from mapper.solve import mapping, pose_graph
corners.load_kernels(thesis_webcam(), resolve_dictionary("ARUCO_MIP_36h12")).join(timeout=120)
import numba.np.arraymath
print(sorted(m for m in sys.modules if m.startswith(("scipy.linalg", "scipy.sparse"))), numba.np.arraymath._HAVE_BLAS)
from numba import njit
a = np.arange(6.0).reshape(2, 3)
print(np.allclose(njit(lambda x, y: np.dot(x, y))(a, a.T), a @ a.T))
"""
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    assert res.stdout.split("\n")[:2] == ["[] False", "True"], res.stdout


def test_small_linear_algebra_matches_numpy(rng):
    from mapper import small_linalg as L

    for n in (3, 5, 12):
        A, b, B = rng.normal(size=(n, n)), rng.normal(size=n), rng.normal(size=(n, 4))
        np.testing.assert_allclose(L.solve(A, b), np.linalg.solve(A, b), rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(L.solve(A, B), np.linalg.solve(A, B), rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(L.inv(A), np.linalg.inv(A), rtol=1e-9, atol=1e-12)
    A = rng.normal(size=(3, 3))
    np.testing.assert_allclose(L.inv3(A), np.linalg.inv(A), rtol=1e-12, atol=1e-14)
    J = rng.normal(size=(20, 12))
    np.testing.assert_allclose(L.gram(J, 15), J[:15].T @ J[:15], atol=1e-12)
    np.testing.assert_allclose(L.tmatvec(J, np.arange(20.0), 15), J[:15].T @ np.arange(15.0), atol=1e-12)
    np.testing.assert_allclose(L.matmul(J[:5], J[:12].T.copy()), J[:5] @ J[:12].T, atol=1e-12)
    # pivoting: a zero on the diagonal is no obstacle
    P = np.array([[0.0, 1.0, 2.0], [1.0, 0.0, 3.0], [4.0, 5.0, 0.0]])
    np.testing.assert_allclose(L.solve(P, np.ones(3)), np.linalg.solve(P, np.ones(3)), rtol=1e-12)


def test_marker_geometry_matches_the_oracles(rng):
    from mapper.camera import Camera
    from mapper.detection import marker_kernel

    cam = thesis_webcam()
    cam = Camera(cam.width, cam.height, cam.K, np.r_[cam.dist[:5], 0.01, -0.002, 0.003])   # rational terms too
    square = corners.UNIT_SQUARE * 8
    dst = np.array([[200, 150], [330, 170], [310, 290], [190, 270]], float) + rng.normal(0, 20, (6, 4, 2))
    Hs = corners.homographies(square, dst)
    np.testing.assert_allclose(Hs, oracles.homographies(square, dst), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(np.einsum("nij,kj->nki", Hs, np.c_[square, np.ones(4)])[..., :2]
                               / np.einsum("nij,kj->nki", Hs, np.c_[square, np.ones(4)])[..., 2:], dst, atol=1e-9)
    pts = np.c_[rng.uniform(-1, 9, (30, 2)), np.ones(30)]
    fx = cam.K[0, 0]
    np.testing.assert_allclose(corners.marker_points_px(cam, Hs, pts, fx), oracles.plane_points_px(cam, Hs, pts, fx),
                               atol=1e-9)
    # the refinement's start: a small marker, one cut by the border and one whose corners do not undistort
    starts = np.concatenate([dst, dst[:1] * 0.04 + 20, dst[:1] - 190, np.full((1, 4, 2), 1e4)])
    Hk, mk, bk = np.empty((len(starts), 3, 3)), np.empty(len(starts)), np.empty((len(starts), 4), np.int64)
    rk = marker_kernel.prepare(starts, corners.UNIT_SQUARE * 8, cam.K, cam.dist14, 8.0, 1.0, 3.0, 2.5, cam.width,
                               cam.height, Hk, mk, bk)
    Ho, mo, bo, ro = oracles.prepare(cam, starts, 8, 1.0, 3.0, 2.5, cam.width, cam.height)
    np.testing.assert_array_equal(rk, ro)
    assert set(rk.tolist()) == {0, 1, 2}
    np.testing.assert_array_equal(bk[rk == 0], bo[ro == 0])
    np.testing.assert_allclose(Hk, Ho, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(mk, mo, rtol=1e-10)
    gray = rng.integers(0, 256, (40, 60)).astype(np.uint8)
    uv = rng.uniform(-3, 63, (5, 7, 2))
    out = np.empty((5, 7))
    marker_kernel.bilinear(gray, uv, out)
    np.testing.assert_allclose(out, oracles.bilinear(gray, uv), atol=1e-9)


def test_kernel_loading_uses_the_signatures_of_a_real_refinement(frame):
    """``corners.load_kernels`` must load the very specialisations a run calls (any other would be compiled
    afresh, seconds instead of a saving): after a real refinement, it adds none."""
    from mapper.camera import undistort_kernel
    from mapper.detection import codes, edge_groups, marker_kernel, refine_kernel

    cfg, cam, rays, img, truth = frame
    ref = corners.EdgeRefiner.for_camera(cam, cfg.dict_info)
    ids = np.array(sorted(truth))
    c = np.array([truth[i] for i in ids])
    ref.measure(img, ids, c)
    ref.measure_each([(img, ids, c, {}), (img, ids, c, {"usm": np.array([1.0, 1.0])})])     # the shared scans
    codes.codes_match_px(img, np.array([truth[ids[0]]]), np.zeros((1, 4), bool))
    corners.homographies(corners.UNIT_SQUARE, c)          # a prediction's (so that the test runs alone as well)
    kernels = [refine_kernel.refine_frame, refine_kernel.scan_markers, undistort_kernel.undistort_kernel,
               edge_groups.group_table, edge_groups.group_areas, marker_kernel.homographies, marker_kernel.prepare,
               marker_kernel.plane_points_px, marker_kernel.bilinear]
    before = [list(k.signatures) for k in kernels]
    assert all(before)
    corners.load_kernels(cam, cfg.dict_info).join(timeout=60)
    assert [list(k.signatures) for k in kernels] == before


def test_refinements_sharing_one_scan_are_the_separate_ones(frame):
    """``measure_each`` scans a frame's markers once for every edge model its calls repeat them under
    (``refine_kernel.scan_markers``): each result is the one ``measure`` gives alone, to the bit."""
    cfg, cam, rays, img, truth = frame
    ids = np.array(sorted(truth))
    c = np.array([truth[i] for i in ids]) + 0.3           # a detector's corners are a little off
    models = [{}, {"site_var": np.zeros((0, 3))}, {"usm": np.array([1.3, 0.8])},
              {"site_var": np.full((4, 3), 0.02), "usm": np.array([0.5, 1.7])}, {"predicted": True}]
    # a refiner each: a predicted refinement starts from the levels the one before left
    ref = corners.EdgeRefiner.for_camera(cam, cfg.dict_info)
    shared = ref.measure_each([(img, ids, c, kw) for kw in models] + [(img, ids[::2], c[::2], {})])
    ref = corners.EdgeRefiner.for_camera(cam, cfg.dict_info)
    alone = [ref.measure(img, ids, c, **kw) for kw in models] + [ref.measure(img, ids[::2], c[::2])]
    assert sum(int(r.ok.sum()) for r in alone) >= 4 * len(ids)
    for a, b in zip(shared, alone):
        for field in ("corners", "ok", "corner_cov", "bias", "chi2", "passes", "reason", "log_blur", "site_pixels",
                      "edge_rss"):
            np.testing.assert_array_equal(getattr(a, field), getattr(b, field), err_msg=field)
