"""Cell-list neighbour search and SPH sums against brute force (hypothesis)."""

import numpy as np
from hypothesis import given, settings, strategies as st

from nnsph.sph.density import density
from nnsph.sph.kernel import W_np
from nnsph.sph.neighbours import CellGrid, brute_force_counts, count_neighbours, sort_by_cell


def _sorted(x, grid):
    n = len(x)
    cell_of = np.empty(n, np.int64)
    start = np.empty(grid.n_cells + 1, np.int64)
    order = np.empty(n, np.int64)
    sort_by_cell(x, 1.0 / grid.size, grid.ncx, grid.ncy, cell_of, start, order)
    return x[order].copy(), start, order


points = st.integers(1, 300).flatmap(
    lambda n: st.tuples(st.just(n), st.integers(0, 2**31 - 1), st.floats(2.0, 30.0), st.floats(0.3, 2.0)))


@settings(max_examples=40, deadline=None)
@given(points)
def test_counts_match_brute_force(args):
    n, seed, size, h = args
    rng = np.random.default_rng(seed)
    x = rng.uniform(0.0, size, (n, 2))
    if n > 3:                         # exact duplicates and points on cell edges are legal input
        x[1] = x[0]
        x[2] = np.floor(x[2] / h) * h
    grid = CellGrid.for_domain(size, size, h)
    xs, start, order = _sorted(x, grid)
    assert sorted(order.tolist()) == list(range(n))
    counts = np.empty(n, np.int64)
    count_neighbours(xs, start, 1.0 / grid.size, grid.ncx, grid.ncy, 2.0 * h, counts)
    assert np.array_equal(counts, brute_force_counts(xs, 2.0 * h))


@settings(max_examples=25, deadline=None)
@given(points)
def test_density_matches_brute_force(args):
    n, seed, size, h = args
    rng = np.random.default_rng(seed)
    x = rng.uniform(0.0, size, (n, 2))
    xb = rng.uniform(0.0, size, (max(n // 3, 1), 2))
    grid = CellGrid.for_domain(size, size, h)
    xs, start, _ = _sorted(x, grid)
    xbs, start_b, _ = _sorted(xb, grid)
    rho = np.empty(n)
    density(xs, start, xbs, start_b, 1.0 / grid.size, grid.ncx, grid.ncy, 2.0, 3.0, h, rho)
    d_ff = np.linalg.norm(xs[:, None] - xs[None], axis=-1)
    d_fb = np.linalg.norm(xs[:, None] - xbs[None], axis=-1)
    ref = 2.0 * W_np(d_ff, h).sum(1) + 3.0 * W_np(d_fb, h).sum(1)
    assert np.allclose(rho, ref, rtol=1e-10, atol=1e-12)



@settings(max_examples=40, deadline=None)
@given(points)
def test_counting_sort_is_a_stable_argsort_by_cell(args):
    n, seed, size, h = args
    rng = np.random.default_rng(seed)
    x = rng.uniform(-1.0, size + 1.0, (n, 2))  # some outside: clamped into the edge cells
    grid = CellGrid.for_domain(size, size, h)
    cell_of, start, order = np.empty(n, np.int64), np.full(grid.n_cells + 1, -1, np.int64), np.empty(n, np.int64)
    sort_by_cell(x, 1.0 / grid.size, grid.ncx, grid.ncy, cell_of, start, order)
    assert np.array_equal(order, np.argsort(cell_of, kind="stable"))
    assert np.array_equal(start, np.searchsorted(np.sort(cell_of), np.arange(grid.n_cells + 1)))
