"""dempar.placement.place_random, the random sequential placement behind scene files'
random groups and random_dense: the rule it places by and its budget."""

import numpy as np
import pytest

from dempar.placement import Jammed, place_random


def _closest(x, r, period, overlap, gap):
    """The smallest centre distance less the one the rule accepts, over all pairs."""
    d = x[:, None, :] - x[None, :, :]
    for a in range(3):
        if period[a] is not None:
            d[..., a] -= period[a] * np.round(d[..., a] / period[a])
    dist = np.sqrt((d * d).sum(axis=2))
    need = r[:, None] + r[None, :] + gap - overlap * np.minimum(r[:, None], r[None, :])
    np.fill_diagonal(dist, np.inf)
    return float((dist - need).min())


@pytest.mark.parametrize("overlap, gap, margin", [(0.0, 0.0, 1.0), (0.0, 0.05, 1.0),
                                                  (1.0 / 3.0, 0.0, 0.6)])
def test_spheres_keep_the_distance_and_the_wall_margin_asked_for(overlap, gap, margin):
    """No pair is closer than r_i + r_j + min_gap - overlap min(r_i, r_j), across the
    periodic faces too, and on walled axes every centre keeps margin x r from the walls."""
    rng = np.random.default_rng(1)
    r = rng.uniform(0.3, 0.6, size=200)
    period = (8.0, None, None)
    x = place_random(np.random.default_rng(2), r, [0, 0, 0], [8, 8, 8], period,
                     overlap=overlap, min_gap=gap, wall_margin=margin)
    assert x.shape == (200, 3)
    assert _closest(x, r, period, overlap, gap) >= 0.0
    assert (x[:, 0] >= 0).all() and (x[:, 0] < 8).all()
    for a in (1, 2):
        assert (x[:, a] >= margin * r - 1e-12).all() and (x[:, a] <= 8 - margin * r + 1e-12).all()


def test_spheres_present_are_kept_clear_of_large_and_small():
    """Spheres already present, larger than the new ones (tested against every
    candidate) and smaller (in the grid), are kept clear of, min_gap included."""
    big_x, big_r = np.array([[3.0, 3.0, 3.0], [7.0, 7.0, 7.0]]), np.array([1.5, 1.5])
    small_x = np.array([[1.0, 8.0, 5.0], [8.0, 1.0, 5.0]])
    px, pr = np.vstack([big_x, small_x]), np.concatenate([big_r, [0.2, 0.2]])
    r = np.full(150, 0.3)
    x = place_random(np.random.default_rng(3), r, [0, 0, 0], [10, 10, 10], (10.0, 10.0, 10.0),
                     min_gap=0.1, present=(px, pr))
    allx, allr = np.vstack([px, x]), np.concatenate([pr, r])
    assert _closest(allx, allr, (10.0, 10.0, 10.0), 0.0, 0.1) >= 0.0


def test_the_same_generator_gives_the_same_centres_whatever_the_grid_cap():
    """A seeded generator gives the same centres every time, and a grid capped to
    fewer, larger cells finds the same offenders, so the same centres."""
    r = np.random.default_rng(4).uniform(0.2, 0.4, size=300)
    args = (r, [0, 0, 0], [9, 9, 9], (9.0, None, 9.0))
    a = place_random(np.random.default_rng(5), *args)
    b = place_random(np.random.default_rng(5), *args)
    c = place_random(np.random.default_rng(5), *args, max_cells=3)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(a, c)


def test_a_spent_budget_raises_jammed_with_the_count_placed():
    """Beyond max_batches the search stops with Jammed, saying how many were placed."""
    r = np.full(100, 0.5)
    with pytest.raises(Jammed) as e:
        place_random(np.random.default_rng(0), r, [0, 0, 0], [4, 4, 4], (4.0, 4.0, 4.0),
                     max_batches=200)
    assert 0 < e.value.placed < 100 and e.value.batches == 200
