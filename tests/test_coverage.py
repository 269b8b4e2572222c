"""The closed-form pixel integration agrees with brute force and with itself."""

import numpy as np

from mapper.sim.pixel_area import clip_square_area, grid_integral, halfplane_fraction, polygon_coverage

S = 400   # brute-force samples per pixel side: 1/(2S) = 0.00125 of a pixel at worst


def _samples():
    o = (np.arange(S) + 0.5) / S - 0.5
    s, t = np.meshgrid(o, o)
    return np.stack([s.ravel(), t.ravel()], axis=1)


def test_halfplane_fraction_equals_clipping(rng):
    a, b, d = rng.normal(size=(3, 2000))
    d *= 0.8
    clipped = clip_square_area(np.stack([a, b], axis=1)[:, None, :], d[:, None])
    np.testing.assert_allclose(halfplane_fraction(a, b, d), clipped, atol=1e-12)
    # axis-aligned and degenerate lines
    np.testing.assert_allclose(halfplane_fraction(np.array([1.0, 0.0]), np.array([0.0, 0.0]), np.array([0.2, 0.1])),
                               [0.7, 1.0])


def test_two_line_clip_against_brute_force(rng):
    st = _samples()
    n = rng.normal(size=(40, 2, 2))
    d = rng.normal(size=(40, 2)) * 0.4
    exact = clip_square_area(n, d)
    brute = np.array([np.mean(np.all(st @ n[i].T <= d[i], axis=1)) for i in range(40)])
    np.testing.assert_allclose(exact, brute, atol=3.0 / S)


def test_grid_integral_against_brute_force(rng):
    st = _samples()
    bx = np.array([-1.0, -0.3, 0.2, 1.1])
    by = np.array([-0.8, 0.1, 0.9])
    tab = rng.uniform(size=(5, 4))
    M = 60
    q = rng.uniform(-1.2, 1.2, (M, 2))
    A = rng.normal(scale=0.15, size=(M, 2, 2))
    (got,) = grid_integral(q, A, bx, by, [tab])
    for i in range(M):
        qs = q[i] + st @ A[i].T
        ref = tab[np.searchsorted(bx, qs[:, 0], side="right"), np.searchsorted(by, qs[:, 1], side="right")].mean()
        assert abs(got[i] - ref) < 6.0 / S, (i, got[i], ref)


def test_polygon_coverage_partitions_the_pixel(rng):
    # a square split by a diagonal into two triangles: their coverages add up to the square's
    tri_a = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]])
    tri_b = np.array([[0.0, 0.0], [1.0, 1.0], [0.0, 1.0]])

    def hp(v):
        e = np.roll(v, -1, axis=0) - v
        n = np.stack([e[:, 1], -e[:, 0]], axis=1)
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        return n, np.sum(n * v, axis=1)

    q = rng.uniform(-0.2, 1.2, (500, 2))
    A = rng.normal(scale=0.2, size=(500, 2, 2))
    ca = polygon_coverage(q, A, *hp(tri_a))
    cb = polygon_coverage(q, A, *hp(tri_b))
    sq = polygon_coverage(q, A, *hp(np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])))
    np.testing.assert_allclose(ca + cb, sq, atol=1e-12)
    assert np.all((ca >= -1e-12) & (ca <= 1 + 1e-12))


def test_grid_integral_falls_back_for_footprints_wider_than_a_cell(rng):
    st = _samples()
    bx = np.linspace(-1, 1, 9)
    tab = rng.uniform(size=(10, 10))
    q = rng.uniform(-1, 1, (30, 2))
    A = rng.normal(scale=0.7, size=(30, 2, 2))       # spans several breakpoints
    (got,) = grid_integral(q, A, bx, bx, [tab], fallback_samples=16)
    for i in range(30):
        qs = q[i] + st @ A[i].T
        ref = tab[np.searchsorted(bx, qs[:, 0], side="right"), np.searchsorted(bx, qs[:, 1], side="right")].mean()
        assert abs(got[i] - ref) < 0.05
