"""Cell-list neighbour search against an O(N^2) brute force, padding and sentinel conventions,
symmetry, overflow reporting, minimum-image displacement and periodic wrapping."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxsph  # noqa: F401  (enables float64)
from jaxsph import neighbors as _nb
from jaxsph.neighbors import displacement, wrap_periodic
from jaxsph.state import Config, Kind, State, Status

DX = 0.05
N_INACTIVE = 12


def _config(periodic, lower=(-0.2, 0.1), upper=(0.8, 0.9), **kwargs):
    settings = dict(max_neighbors=40, cell_capacity=24)
    settings.update(kwargs)
    return Config(
        capacity=_CAPACITY, dx=DX, lower=lower, upper=upper, periodic=periodic, **settings
    )


def _particles(lower, upper, nx, ny, seed):
    """Jittered lattice of nx * ny active particles plus N_INACTIVE inactive slots."""
    rng = np.random.default_rng(seed)
    lo, hi = np.asarray(lower), np.asarray(upper)
    spacing = (hi - lo) / (nx, ny)
    i, j = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    grid = np.stack([i.ravel() + 0.5, j.ravel() + 0.5], 1)
    x = lo + (grid + rng.uniform(-0.45, 0.45, grid.shape)) * spacing
    x = np.clip(x, lo, hi - 1e-12)
    # inactive slots: some on the lower corner (as the scene builder pads), some on top of
    # active particles, some at random places in the box
    dead = np.concatenate(
        [
            np.broadcast_to(lo, (4, 2)),
            x[:4] + 1e-3,
            lo + rng.uniform(0, 1, (N_INACTIVE - 8, 2)) * (hi - lo),
        ]
    )
    position = np.concatenate([x, dead])
    active = np.concatenate([np.ones(len(x), bool), np.zeros(N_INACTIVE, bool)])
    perm = rng.permutation(len(position))  # inactive slots interleaved with active ones
    return position[perm], active[perm]


# one compiled search per static configuration (much faster than op-by-op dispatch)
find_neighbors = jax.jit(_nb.find_neighbors, static_argnums=0)

_NX, _NY = 17, 14
_CAPACITY = _NX * _NY + N_INACTIVE

CASES = {
    "periodic-xy": (True, True),
    "periodic-x": (True, False),
    "bounded": (False, False),
}


def _brute_force(config, position, active):
    n = len(position)
    d = position[:, None, :] - position[None, :, :]
    for axis in range(2):
        if config.periodic[axis]:
            length = config.upper[axis] - config.lower[axis]
            d[..., axis] -= length * np.round(d[..., axis] / length)
    r2 = np.sum(d * d, axis=-1)
    hit = (r2 < config.cutoff**2) & active[:, None] & active[None, :] & ~np.eye(n, dtype=bool)
    return [set(np.nonzero(row)[0].tolist()) for row in hit]


def _lists(nbrs):
    index, mask = np.asarray(nbrs.index), np.asarray(nbrs.mask)
    return [index[i][mask[i]].tolist() for i in range(len(index))]


@pytest.fixture(scope="module", params=list(CASES), ids=list(CASES))
def case(request):
    periodic = CASES[request.param]
    config = _config(periodic)
    position, active = _particles(config.lower, config.upper, _NX, _NY, seed=len(request.param))
    nbrs = find_neighbors(config, jnp.asarray(position), jnp.asarray(active))
    return config, position, active, nbrs


def test_matches_brute_force(case):
    config, position, active, nbrs = case
    assert int(nbrs.status) == 0
    expected = _brute_force(config, position, active)
    got = _lists(nbrs)
    for i in range(len(position)):
        assert len(got[i]) == len(set(got[i])), f"duplicate neighbours of {i}"
        assert set(got[i]) == expected[i], f"particle {i}"
    # the test is not vacuous: particles do have neighbours, across periodic seams too
    counts = np.array([len(s) for s in expected])
    assert counts[active].min() >= 5 and counts[active].max() <= config.max_neighbors


def test_coincident_particles_are_neighbours_not_their_own(case):
    """Self is excluded by slot, not by distance: a particle on top of another keeps it."""
    config, position, active, _ = case
    position = position.copy()
    i, j = np.flatnonzero(active)[:2]
    position[j] = position[i]
    got = _lists(find_neighbors(config, jnp.asarray(position), jnp.asarray(active)))
    assert j in got[i] and i in got[j] and i not in got[i] and j not in got[j]
    expected = _brute_force(config, position, active)
    assert all(set(got[k]) == expected[k] for k in range(len(position)))


def test_periodic_neighbours_cross_the_seam(case):
    config, position, active, nbrs = case
    got = _lists(nbrs)
    for axis in range(2):
        length = config.upper[axis] - config.lower[axis]
        crossing = [
            (i, j)
            for i in range(len(position))
            for j in got[i]
            if abs(position[i, axis] - position[j, axis]) > 0.5 * length
        ]
        if config.periodic[axis]:
            assert crossing, f"no neighbour pair across the periodic seam of axis {axis}"
        else:
            assert not crossing


def test_padding_sentinel_and_inactive(case):
    config, position, active, nbrs = case
    n, k = nbrs.index.shape
    assert (n, k) == (config.capacity, config.max_neighbors)
    index, mask = np.asarray(nbrs.index), np.asarray(nbrs.mask)
    assert np.all(index[~mask] == n)
    assert np.all((index[mask] >= 0) & (index[mask] < n))
    # hits are compacted to the front of each row
    assert np.all(mask[:, 1:] <= mask[:, :-1])
    assert not mask[~active].any()
    assert np.all(index[~active] == n)
    inactive = set(np.nonzero(~active)[0].tolist())
    assert not inactive & set(index[mask].tolist())


def test_symmetric(case):
    _, _, _, nbrs = case
    lists = [set(row) for row in _lists(nbrs)]
    for i, row in enumerate(lists):
        for j in row:
            assert i in lists[j], f"{j} in list({i}) but {i} not in list({j})"
    assert sum(len(row) for row in lists) % 2 == 0


def test_small_periodic_box_with_three_cells():
    # the smallest periodic box Config allows (3 cells per axis) must not visit a cell twice;
    # the bounded axis has a single cell
    lower, upper = (0.0, 0.0), (0.4, 0.25)
    config = Config(
        capacity=60,
        dx=DX,
        lower=lower,
        upper=upper,
        periodic=(True, False),
        max_neighbors=40,
        cell_capacity=64,
    )
    assert config.cells_per_axis == (3, 1)
    rng = np.random.default_rng(7)
    position = np.asarray(lower) + rng.uniform(0, 1, (60, 2)) * np.subtract(upper, lower)
    active = np.ones(60, bool)
    active[[3, 17]] = False
    nbrs = find_neighbors(config, jnp.asarray(position), jnp.asarray(active))
    assert int(nbrs.status) == 0
    got = _lists(nbrs)
    expected = _brute_force(config, position, active)
    for i in range(60):
        assert len(got[i]) == len(set(got[i]))
        assert set(got[i]) == expected[i]


@pytest.fixture(scope="module")
def dense():
    config = _config((True, False))
    position, active = _particles(config.lower, config.upper, _NX, _NY, seed=3)
    return config, position, active


def test_neighbor_overflow_is_reported(dense):
    base, position, active = dense
    config = _config(base.periodic, max_neighbors=8)
    nbrs = find_neighbors(config, jnp.asarray(position), jnp.asarray(active))
    status = int(nbrs.status)
    assert status & Status.NEIGHBOR_OVERFLOW
    assert not status & Status.CELL_OVERFLOW
    # the truncated lists still hold only true neighbours
    expected = _brute_force(config, position, active)
    for i, row in enumerate(_lists(nbrs)):
        assert set(row) <= expected[i]
        assert len(row) == min(8, len(expected[i]))


def test_cell_overflow_is_reported(dense):
    base, position, active = dense
    position = position.copy()
    # pile 30 active particles into a 0.01-wide square inside one cell
    rng = np.random.default_rng(11)
    piled = np.nonzero(active)[0][:30]
    position[piled] = np.array([0.3, 0.5]) + rng.uniform(0, 0.01, (30, 2))
    config = _config(base.periodic, max_neighbors=64)
    nbrs = find_neighbors(config, jnp.asarray(position), jnp.asarray(active))
    assert int(nbrs.status) & Status.CELL_OVERFLOW
    # the same pile fits with a larger cell capacity
    roomy = _config(base.periodic, max_neighbors=64, cell_capacity=64)
    nbrs = find_neighbors(roomy, jnp.asarray(position), jnp.asarray(active))
    assert int(nbrs.status) == 0
    expected = _brute_force(roomy, position, active)
    assert [set(row) for row in _lists(nbrs)] == expected


def test_displacement_is_minimum_image():
    config = Config(capacity=4, dx=DX, lower=(-0.5, 1.0), upper=(1.5, 2.0), periodic=(True, False))
    xi = jnp.asarray([[1.45, 1.05], [-0.45, 1.95], [0.5, 1.5]])
    xj = jnp.asarray([[-0.45, 1.95], [1.45, 1.05], [0.4, 1.2]])
    d = np.asarray(displacement(config, xi, xj))
    np.testing.assert_allclose(d, [[-0.1, -0.9], [0.1, 0.9], [0.1, 0.3]], atol=1e-12)

    rng = np.random.default_rng(5)
    both = Config(capacity=4, dx=DX, lower=(-0.5, 1.0), upper=(1.5, 2.0), periodic=(True, True))
    a = rng.uniform(-3, 3, (500, 2))
    b = rng.uniform(-3, 3, (500, 2))
    raw = a - b
    lengths = np.array([2.0, 1.0])
    for cfg in (config, both):
        d = np.asarray(displacement(cfg, jnp.asarray(a), jnp.asarray(b)))
        for axis in range(2):
            if cfg.periodic[axis]:
                assert np.all(np.abs(d[:, axis]) <= 0.5 * lengths[axis] + 1e-12)
                shift = (raw[:, axis] - d[:, axis]) / lengths[axis]
                np.testing.assert_allclose(shift, np.round(shift), atol=1e-9)
            else:
                np.testing.assert_array_equal(d[:, axis], raw[:, axis])


def test_wrap_periodic_only_on_periodic_axes():
    lower, upper = (-0.5, 1.0), (1.5, 2.0)
    lengths = np.array([2.0, 1.0])
    rng = np.random.default_rng(9)
    x = np.asarray(lower) + rng.uniform(-2.5, 3.5, (400, 2)) * lengths
    for periodic in [(True, False), (False, True), (True, True), (False, False)]:
        config = Config(capacity=4, dx=DX, lower=lower, upper=upper, periodic=periodic)
        y = np.asarray(wrap_periodic(config, jnp.asarray(x)))
        for axis in range(2):
            if periodic[axis]:
                assert np.all((y[:, axis] >= lower[axis]) & (y[:, axis] <= upper[axis]))
                shift = (x[:, axis] - y[:, axis]) / lengths[axis]
                np.testing.assert_allclose(shift, np.round(shift), atol=1e-9)
            else:
                np.testing.assert_array_equal(y[:, axis], x[:, axis])
    # positions already inside the box are left alone
    config = Config(capacity=4, dx=DX, lower=lower, upper=upper, periodic=(True, True))
    inside = np.asarray(lower) + rng.uniform(0.01, 0.99, (50, 2)) * lengths
    np.testing.assert_allclose(np.asarray(wrap_periodic(config, jnp.asarray(inside))), inside)


@pytest.mark.parametrize(("width", "k"), [(108, 32), (13, 32), (64, 5), (1, 4)])
def test_compaction_keeps_the_first_k_hits_in_column_order(width, k):
    """``_compact`` (bit chunks and lookup tables) against a plain loop, including rows with
    no hit, with more hits than k, and widths that are not a multiple of the chunk."""
    rng = np.random.default_rng(width * 100 + k)
    density = rng.uniform(0.0, 1.0, size=(200, 1))
    within = rng.uniform(size=(200, width)) < density
    within[0], within[1] = False, True
    col, mask, total = _nb._compact(jnp.asarray(within), k)
    col, mask = np.asarray(col), np.asarray(mask)
    np.testing.assert_array_equal(np.asarray(total), within.sum(axis=1))
    for row in range(len(within)):
        hits = np.flatnonzero(within[row])[:k]
        assert mask[row].sum() == len(hits) and mask[row, : len(hits)].all()
        np.testing.assert_array_equal(col[row, : len(hits)], hits)


def test_sort_by_cell_is_a_permutation_into_cell_order(case):
    config, position, active, _ = case
    n = len(position)
    rng = np.random.default_rng(7)
    state = State(
        position=jnp.asarray(position),
        velocity=jnp.asarray(rng.normal(size=(n, 2))),
        pressure=jnp.arange(n, dtype=jnp.float64),
        density=jnp.asarray(rng.uniform(0.9, 1.1, n)),
        mass=jnp.full(n, 2.0),
        kind=jnp.where(jnp.asarray(active), Kind.FLUID, Kind.INACTIVE).astype(jnp.int32),
        time=jnp.asarray(0.5),
        step=jnp.asarray(3),
        status=jnp.asarray(0),
    )
    out = jax.jit(_nb.sort_by_cell, static_argnums=0)(config, state)
    order = np.asarray(out.pressure).astype(int)  # pressure held each slot's old index
    assert sorted(order.tolist()) == list(range(n))
    for name in ("position", "velocity", "density", "mass", "kind"):
        np.testing.assert_array_equal(getattr(out, name), np.asarray(getattr(state, name))[order])
    assert (float(out.time), int(out.step), int(out.status)) == (0.5, 3, 0)
    live = np.asarray(out.active)
    assert live[: live.sum()].all() and not live[live.sum() :].any()  # inactive slots last
    cell = np.asarray(_nb.cell_coordinates(config, out.position))
    flat = cell[:, 0] * config.cells_per_axis[1] + cell[:, 1]
    assert np.all(np.diff(flat[live]) >= 0)
    same_cell = np.diff(flat[live]) == 0
    assert np.all(np.diff(order[live])[same_cell] > 0)  # stable: slot order within a cell
