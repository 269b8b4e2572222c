"""Invariants of the analytic body: counts, extents, edges, dihedral angles, volume, marker frames."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ramdesign.geometry import (MARKER_FACES, T_ram_face, dihedral_angles_deg, inset_polyhedron,
                                marker_corners_local, polygon_volume_mm3, cut_rhombicuboctahedron)

edges = st.floats(min_value=5.0, max_value=500.0, allow_nan=False)


def test_face_counts_and_names():
    g = cut_rhombicuboctahedron(110.0)
    kinds = [f.kind for f in g.faces]
    assert kinds.count("square") == 13
    assert kinds.count("triangle") == 4
    assert kinds.count("base") == 1
    assert len(g.by_name["BASE"].vertices_mm) == 8
    assert {f.name for f in g.squares()} == set(MARKER_FACES)


@settings(max_examples=25, deadline=None)
@given(edges)
def test_extents_match_analytic(a):
    g = cut_rhombicuboctahedron(a)
    v = np.vstack([f.vertices_mm for f in g.faces])
    ext = v.max(axis=0) - v.min(axis=0)
    assert ext[0] == pytest.approx(a * (1 + math.sqrt(2)), rel=1e-12)
    assert ext[1] == pytest.approx(a * (1 + math.sqrt(2)), rel=1e-12)
    assert ext[2] == pytest.approx(a * (1 + math.sqrt(2) / 2), rel=1e-12)
    assert g.width_mm == pytest.approx(ext[0]) and g.height_mm == pytest.approx(ext[2])
    assert v[:, 2].min() == pytest.approx(0.0, abs=1e-9 * a)


@settings(max_examples=25, deadline=None)
@given(edges)
def test_every_edge_has_the_edge_length_and_volume_is_analytic(a):
    g = cut_rhombicuboctahedron(a)
    for f in g.faces:
        L = np.linalg.norm(f.vertices_mm - np.roll(f.vertices_mm, -1, axis=0), axis=1)
        np.testing.assert_allclose(L, a, rtol=1e-12)
    vol = polygon_volume_mm3([(f.vertices_mm, f.normal) for f in g.faces])
    assert vol == pytest.approx(g.volume_mm3, rel=1e-12)


def test_dihedral_angles():
    g = cut_rhombicuboctahedron(110.0)
    angles = dihedral_angles_deg(g)
    assert len(angles) == 36        # Euler: V - E + F = 2 with V = 20, F = 18
    kinds = {f.name: f.kind for f in g.faces}
    for a, b, ang in angles:
        pair = {kinds[a], kinds[b]}
        if pair == {"square"}:
            assert ang == pytest.approx(135.0, abs=1e-9)
        elif pair == {"square", "triangle"}:
            assert ang == pytest.approx(math.degrees(math.acos(-math.sqrt(2.0 / 3.0))), abs=1e-9)
        elif pair == {"square", "base"}:
            assert ang == pytest.approx(90.0, abs=1e-9)
        else:
            pytest.fail(f"unexpected neighbours {a}-{b}")


def test_faces_are_ccw_seen_from_outside():
    g = cut_rhombicuboctahedron(50.0)
    for f in g.faces:
        v = f.vertices_mm
        n = np.sum(np.cross(v, np.roll(v, -1, axis=0)), axis=0)
        assert n @ f.normal > 0, f.name
        assert f.normal @ (f.centre_mm - np.array([0, 0, g.height_mm / 3])) > 0, f.name


@pytest.mark.parametrize("name", MARKER_FACES)
def test_marker_frames(name):
    g = cut_rhombicuboctahedron(110.0)
    f = g.by_name[name]
    T = T_ram_face(f)
    R = T[:3, :3]
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    np.testing.assert_allclose(R[:, 2], f.normal, atol=1e-12)
    np.testing.assert_allclose(T[:3, 3], f.centre_mm, atol=1e-9)
    if name != "TOP":
        assert R[2, 1] > 0.5       # marker "up" points up the face
    else:
        np.testing.assert_allclose(R[:, 1], [1, 0, 0], atol=1e-12)


def test_marker_corner_order_is_clockwise_seen_from_the_front():
    c = marker_corners_local(2.0)
    np.testing.assert_allclose(c[0], [-1, 1, 0])           # top-left
    np.testing.assert_allclose(c[1], [1, 1, 0])            # top-right
    # clockwise seen from +z (the viewer in front): the signed area is negative
    area = 0.5 * np.sum(c[:, 0] * np.roll(c[:, 1], -1) - np.roll(c[:, 0], -1) * c[:, 1])
    assert area < 0


def test_inset_polyhedron():
    g = cut_rhombicuboctahedron(110.0)
    hs = g.halfspaces()
    inner = inset_polyhedron(hs, np.full(len(hs), 4.0))
    assert len(inner) == 18
    assert polygon_volume_mm3(inner) < g.volume_mm3
    assert inset_polyhedron(hs, np.full(len(hs), 200.0)) == []


def test_rejects_bad_edge():
    with pytest.raises(ValueError, match="positive"):
        cut_rhombicuboctahedron(0.0)
    with pytest.raises(ValueError, match="positive"):
        cut_rhombicuboctahedron(float("nan"))


def test_batched_rotations_equal_one_at_a_time(rng):
    from ramdesign.transforms import R_from_r, r_from_R

    w = np.r_[rng.normal(0, 0.8, (20, 3)), rng.normal(0, 1e-14, (3, 3)), np.zeros((1, 3))]
    R = R_from_r(w)
    assert R.shape == (24, 3, 3) and R_from_r(np.zeros((0, 3))).shape == (0, 3, 3)
    np.testing.assert_allclose(R, np.array([R_from_r(x) for x in w]), atol=1e-15)
    np.testing.assert_allclose(np.array([r_from_R(x) for x in R[:20]]), w[:20], atol=1e-9)
