"""The edge rows' geometry, from its definition (docs/method.md, "Corners as edge lines"): edge e
runs from corner e to corner e + 1 (TL, TR, BR, BL), its normal is the unit vector perpendicular
to it, [-t_y, t_x] / |t| (in image coordinates, y down, that points into a tag seen from its
printed side), and each row carries the scale (L / 100 px)^-1/2. The graph, the CRLB and the
simulator share these functions, so a wrong convention is invisible to tests that compare them
with each other: these check them against plain geometry."""

from __future__ import annotations

import numpy as np
import pytest

from extcal_graph.geometry import edge_scale, tag_edges


def _quads():
    rng = np.random.default_rng(0)
    square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])  # TL TR BR BL, y down
    for _ in range(20):
        a = rng.uniform(-np.pi, np.pi)
        R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
        size = rng.uniform(20, 300)
        quad = (square - 0.5) * size @ R.T + rng.uniform(100, 900, 2)
        yield quad + rng.normal(0, 0.03 * size, (4, 2))  # a perspective-like distortion


def test_normals_are_unit_perpendicular_and_point_into_the_tag():
    for quad in _quads():
        n, length = tag_edges(quad)
        t = np.roll(quad, -1, axis=0) - quad
        np.testing.assert_allclose(length, np.linalg.norm(t, axis=1), rtol=1e-12)
        np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, rtol=1e-12)
        np.testing.assert_allclose(np.sum(n * t, axis=1), 0.0, atol=1e-9 * length.max())
        inward = quad.mean(axis=0) - (quad + np.roll(quad, -1, axis=0)) / 2
        assert np.all(np.sum(n * inward, axis=1) > 0), quad


def test_first_edge_of_an_axis_aligned_tag():
    n, length = tag_edges(np.array([[10.0, 20.0], [110.0, 20.0], [110.0, 120.0], [10.0, 120.0]]))
    np.testing.assert_allclose(n, [[0, 1], [-1, 0], [0, -1], [1, 0]], atol=1e-15)
    np.testing.assert_allclose(length, [100, 100, 100, 100])


def test_edge_scale_is_the_documented_inverse_square_root_of_length():
    L = np.array([25.0, 50.0, 100.0, 200.0, 400.0])
    np.testing.assert_allclose(edge_scale(L), (L / 100.0) ** -0.5, rtol=1e-12)
    assert edge_scale(100.0) == pytest.approx(1.0)
    assert edge_scale(400.0) == pytest.approx(0.5)  # a 4x longer edge: half the row sigma
    assert edge_scale(0.2) == pytest.approx(edge_scale(1.0))  # lengths below 1 px clamp
    np.testing.assert_allclose(edge_scale(L, 1.0), 100.0 / L, rtol=1e-12)
