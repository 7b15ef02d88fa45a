"""Fast paths that must reproduce NumPy's own float order bit for bit (a NumPy upgrade that changes it fails here)."""

from __future__ import annotations

import numpy as np
import pytest

from clear_data.pdm.scoring.metrics.driving_direction import numpy_sum, window_sums


@pytest.mark.parametrize("n", list(range(1, 30)) + [64, 127, 128])
def test_numpy_sum_adds_in_np_sum_order(n):
    rng = np.random.default_rng(n)
    x = rng.exponential(1.0, (20000, n)) * rng.choice([1e-9, 1e-3, 1.0, 1e3, 1e9], (20000, 1))
    x[rng.random(x.shape) < 0.3] = 0.0
    x[:, ::3] *= -1
    got = numpy_sum([x[:, i] for i in range(n)])
    assert np.array_equal(got, x.sum(axis=-1))
    if n >= 8:  # the order matters: left to right would differ
        assert not np.array_equal(got, np.cumsum(x, axis=-1)[:, -1])


@pytest.mark.parametrize("horizon", [1, 5, 10, 20, 40, 45])
def test_window_sums_equal_per_window_np_sum(horizon):
    rng = np.random.default_rng(horizon)
    progress = rng.exponential(0.5, (3000, 41)) * (rng.random((3000, 41)) < 0.6)
    expected = np.stack([progress[:, max(0, t - horizon):t + 1].sum(axis=-1) for t in range(41)], axis=-1)
    assert np.array_equal(window_sums(progress, horizon), expected)


def test_projection_by_tree_and_by_chunks_equals_shapely():
    """Both candidate searches of ``locate_points`` (k-d tree for many points, chunks for few) equal GEOS,
    on a zig-zag with long and zero-length segments, ties on its symmetry axis, NaN points."""
    import shapely

    from clear_data.pdm.spatial.path import locate_points

    rng = np.random.default_rng(9)
    x = np.cumsum(rng.uniform(0.0, 6.0, 400))
    v = np.column_stack([x, np.where(np.arange(400) % 2 == 0, 0.0, rng.uniform(1, 25, 400))]) + [587_000.0, 4_470_000.0]
    v = np.insert(v, 50, v[50], axis=0)  # a duplicate vertex
    points = np.concatenate([v, 0.5 * (v[1:] + v[:-1]), v + rng.normal(0, 3.0, v.shape),
                             rng.uniform(v.min(0) - 60, v.max(0) + 60, (3000, 2))])
    official = shapely.line_locate_point(shapely.linestrings(v), shapely.points(points))
    many = locate_points(v, points)
    few = np.concatenate([locate_points(v, chunk) for chunk in np.array_split(points, 40)])
    assert np.array_equal(many, official) and np.array_equal(few, official)
    with_nan = locate_points(v, np.concatenate([points, [[np.nan, v[0, 1]]]]))  # NaN in: NaN out, the rest unchanged
    assert np.isnan(with_nan[-1]) and np.array_equal(with_nan[:-1], official)
