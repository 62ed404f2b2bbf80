"""Fixed-capacity neighbour search with a cell list.

Particles are binned into a uniform grid of cells with side >= the search radius; a stable
sort of the cell id (carrying the particle index) groups each cell's particles contiguously.
Each particle then reads up to ``cell_capacity`` candidates from each of its 3 x 3 neighbour
cells (a gather, no scatter), keeps those within the search radius, and compacts them into
``max_neighbors`` slots by a row-wise sort.

Conventions (the pitfalls users meet):
* The result is an ``[N, K]`` index array. Padded slots hold the sentinel ``N`` (== capacity)
  and ``mask`` is False there. JAX clamps out-of-range gathers, so ``field[index]`` reads real
  data in padded slots: always multiply by ``mask``.
* A particle is never its own neighbour; inactive slots have no neighbours and are nobody's.
* Overflow (more candidates in a cell than ``cell_capacity``, or more neighbours than
  ``max_neighbors``) is reported through bits in the returned ``status``; results are then
  incomplete and the driver stops the run with advice on which capacity to raise.
* Indices carry no gradient. Distances are recomputed from positions by the operators, so
  gradients do flow through geometry.
"""

from __future__ import annotations

import itertools

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int

from jaxsph.state import Config, Status


class Neighbors(eqx.Module):
    """Neighbour list: ``index[i, k]`` is the k-th neighbour of i (sentinel N where unused)."""

    index: Int[Array, "n k"]
    mask: Bool[Array, "n k"]
    status: Int[Array, ""]


def displacement(config: Config, x_i: Float[Array, "... 2"], x_j: Float[Array, "... 2"]):
    """x_i - x_j with the minimum-image convention on periodic axes."""
    d = x_i - x_j
    parts = []
    for axis in range(2):
        da = d[..., axis]
        if config.periodic[axis]:
            length = config.box_length[axis]
            da = da - length * jnp.round(da / length)
        parts.append(da)
    return jnp.stack(parts, axis=-1)


def wrap_periodic(config: Config, x: Float[Array, "n 2"]) -> Float[Array, "n 2"]:
    """Map positions back into the box along periodic axes."""
    parts = []
    for axis in range(2):
        xa = x[:, axis]
        if config.periodic[axis]:
            lo, length = config.lower[axis], config.box_length[axis]
            xa = lo + jnp.mod(xa - lo, length)
        parts.append(xa)
    return jnp.stack(parts, axis=-1)


def cell_coordinates(config: Config, x: Float[Array, "n 2"]) -> Int[Array, "n 2"]:
    """Integer cell coordinates, clipped into the grid (out-of-box particles land on its edge)."""
    cols = []
    for axis in range(2):
        n_cells = config.cells_per_axis[axis]
        side = config.box_length[axis] / n_cells
        c = jnp.floor((x[:, axis] - config.lower[axis]) / side).astype(jnp.int32)
        cols.append(jnp.clip(c, 0, n_cells - 1))
    return jnp.stack(cols, axis=-1)


def find_neighbors(
    config: Config,
    position: Float[Array, "n 2"],
    active: Bool[Array, " n"],
    radius: float | None = None,
) -> Neighbors:
    """Neighbours of every active particle within ``radius`` (default: the kernel support).

    Args:
        config: static configuration (box, periodicity, capacities).
        position: [N, 2] particle positions.
        active: [N] mask of particles that take part.
        radius: search radius; must not exceed the cell side.

    Returns:
        ``Neighbors`` with [N, K] indices, mask and overflow status bits.
    """
    radius = config.cutoff if radius is None else radius
    n = position.shape[0]
    m = config.cell_capacity
    nx, ny = config.cells_per_axis
    n_cells = nx * ny
    position = jax.lax.stop_gradient(position)

    cell = cell_coordinates(config, position)
    cell_id = jnp.where(active, cell[:, 0] * ny + cell[:, 1], n_cells)
    sorted_cell, order = jax.lax.sort(
        (cell_id.astype(jnp.int32), jnp.arange(n, dtype=jnp.int32)), num_keys=1
    )
    starts = jnp.searchsorted(sorted_cell, jnp.arange(n_cells + 1, dtype=jnp.int32))
    starts = starts.astype(jnp.int32)
    counts = starts[1:] - starts[:-1]
    cell_overflow = jnp.max(counts) > m

    candidates, valid = [], []
    slot = jnp.arange(m, dtype=jnp.int32)
    for ox, oy in itertools.product((-1, 0, 1), repeat=2):
        cx, cy = cell[:, 0] + ox, cell[:, 1] + oy
        ok = jnp.ones(n, dtype=bool)
        if config.periodic[0]:
            cx = jnp.mod(cx, nx)
        else:
            ok = ok & (cx >= 0) & (cx < nx)
        if config.periodic[1]:
            cy = jnp.mod(cy, ny)
        else:
            ok = ok & (cy >= 0) & (cy < ny)
        c = jnp.where(ok, jnp.clip(cx, 0, nx - 1) * ny + jnp.clip(cy, 0, ny - 1), 0)
        start, count = starts[c], counts[c]
        pos_in_sorted = jnp.minimum(start[:, None] + slot[None, :], n - 1)
        candidates.append(order[pos_in_sorted])
        valid.append(ok[:, None] & (slot[None, :] < count[:, None]))
    # No cell is visited twice: periodic axes have >= 3 cells (Config checks it) and
    # out-of-range cells on bounded axes are masked.
    cand = jnp.concatenate(candidates, axis=1)  # [n, 9m]
    cand_ok = jnp.concatenate(valid, axis=1)

    d = displacement(config, position[:, None, :], position[cand])
    r2 = jnp.sum(d * d, axis=-1)
    self_index = jnp.arange(n, dtype=jnp.int32)[:, None]
    within = cand_ok & (r2 < radius**2) & (cand != self_index) & active[:, None]

    k = config.max_neighbors
    width = cand.shape[1]
    # compact: sort the candidate columns so that hits come first (stable in column order)
    key = jnp.where(within, jnp.arange(width, dtype=jnp.int32)[None, :], width)
    key = jnp.sort(key, axis=1)[:, :k] if width >= k else _pad_columns(jnp.sort(key, axis=1), k)
    mask = key < width
    col = jnp.minimum(key, width - 1)
    index = jnp.where(mask, jnp.take_along_axis(cand, col, axis=1), n)
    neighbor_overflow = jnp.max(jnp.sum(within, axis=1)) > k

    status = jnp.where(cell_overflow, Status.CELL_OVERFLOW, 0) | jnp.where(
        neighbor_overflow, Status.NEIGHBOR_OVERFLOW, 0
    )
    return Neighbors(index=index.astype(jnp.int32), mask=mask, status=status.astype(jnp.int32))


def _pad_columns(a: Int[Array, "n w"], k: int) -> Int[Array, "n k"]:
    fill = a.shape[1]
    return jnp.concatenate([a, jnp.full((a.shape[0], k - a.shape[1]), fill, a.dtype)], axis=1)
