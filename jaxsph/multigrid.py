"""Aggregation multigrid preconditioner of the PPE on the cell-list grids.

Aggregates: level 1 lumps the unknowns of each cell of the neighbour search's grid (cells of
side >= the kernel support, about (support/dx)^2 particles each); every coarser level lumps
2 x 2 cells (cell ``(i, j)`` -> ``(i // 2, j // 2)``; periodic axes stay periodic) until at
most ``COARSEST_CELLS`` remain. Prolongation P is piecewise constant and the coarse operators
are Galerkin, ``A_{l+1} = P^T A_l P``: since every neighbour lies in the 3 x 3 block of a
particle's cell, each coarse operator is a nine-point stencil on its grid.

The preconditioner is one symmetric V(1,1) cycle from a zero guess: damped Jacobi
(``OMEGA`` = 0.9) before and after the coarse correction on every level, each coarse
correction over-corrected by ``CORRECTION_SCALE`` = 1.7, and a dense Cholesky solve on the
coarsest. It is a fixed symmetric positive-definite linear map, so
plain preconditioned CG applies (e.g. Vanek, Mandel & Brezina 1996 for aggregation; Saad,
Iterative Methods for Sparse Linear Systems, 2003, Sec. 13). Where the fine operator has no
Dirichlet row (closed or periodic boxes) it is singular, and so is every Galerkin product (the
constants are their null space): the coarsest matrix gets a rank-one term
``eps 1 1^T / n`` over its occupied cells (eps its mean diagonal), which makes it definite.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax.numpy as jnp
import jax.scipy.linalg as jsla
import numpy as np
from jaxtyping import Array, Bool, Float, Int

from jaxsph.neighbors import materialize

# Jacobi damping. Every level's operator is a weighted graph Laplacian (the Galerkin products of
# one stay one), so the eigenvalues of D^-1 A lie in [0, 2] and omega * max eig <= 1.8 < 2: the
# smoother contracts in the energy norm and the V(1,1) cycle stays SPD. As a preconditioner
# (not a solver) a larger omega than the smoothing-optimal 2/3 pays: with CORRECTION_SCALE it
# cuts the PCG iterations to 1e-8 on a developed TGV state at N = 40,000 from 23 to 15
# (docs/performance.md, "The pressure solve: Jacobi or multigrid").
OMEGA = 0.9
# Coarsening stops at or below this many cells (dense Cholesky there). Below 128 rows,
# OpenBLAS's dpotrf/spotrf (which jaxlib's CPU Cholesky calls, through scipy) factor on one
# thread on any core count (interface/lapack/potrf.c: threads = min(cores, n / 64) in double);
# from 128 rows on a second thread competes with XLA's own and slows the factorization by
# orders of magnitude (docs/performance.md, "The pressure solve: Jacobi or multigrid").
COARSEST_CELLS = 127
# Over-correction of every coarse-grid correction, x += CORRECTION_SCALE P e. Piecewise-constant
# aggregation makes P^T A P about twice too stiff for smooth errors, so the plain (scale 1)
# correction falls short (Braess 1995 over-corrects; smoothed aggregation, Vanek, Mandel &
# Brezina 1996, smooths P instead). With an exact coarse solve, I - s Pi (Pi the A-orthogonal
# projection onto the coarse space) contracts in the energy norm for 0 < s < 2, so the
# two-level cycle stays SPD; the nested cycle is checked by the tests. 1.7, tuned with OMEGA
# on developed states, keeps a margin below 2 for the inexact nested cycle
# (docs/performance.md, "The pressure solve: Jacobi or multigrid").
CORRECTION_SCALE = 1.7
CENTRE = 4  # stencil slot of offset (0, 0); slot = 3 (ox + 1) + (oy + 1)


class Grid(NamedTuple):
    """The cell-list grid (``Config.cells_per_axis``, ``Config.periodic``), each particle's
    flat cell (``Neighbors.cell``) and the stencil slot of each neighbour's cell around it
    (``Neighbors.block``)."""

    shape: tuple[int, int]
    periodic: tuple[bool, bool]
    cell: Int[Array, " n"]
    block: Int[Array, "n k"]


class Level:
    """Static index tables of one cell grid (numpy; built once per grid shape)."""

    def __init__(self, shape: tuple[int, int], periodic: tuple[bool, bool]):
        self.shape, self.periodic = shape, periodic
        self.size = shape[0] * shape[1]
        gx, gy = np.meshgrid(np.arange(shape[0]), np.arange(shape[1]), indexing="ij")
        gx, gy = gx.ravel(), gy.ravel()
        # neighbour[c, slot]: flat index of the cell at offset slot, or size (a zero pad)
        self.neighbor = np.empty((self.size, 9), dtype=np.int32)
        self.coarse_shape = tuple((n + 1) // 2 for n in shape)
        coarse_ny = self.coarse_shape[1]
        # destination of stencil entry (c, slot) in the coarse stencil (flat), or a dump slot
        self.coarse_slot = np.empty((self.size, 9), dtype=np.int32)
        dump = self.coarse_shape[0] * coarse_ny * 9
        for slot in range(9):
            ox, oy = divmod(slot, 3)
            target, ok = [], np.ones(self.size, dtype=bool)
            for t, n, per in (
                (gx + ox - 1, shape[0], periodic[0]),
                (gy + oy - 1, shape[1], periodic[1]),
            ):
                if per:
                    t = t % n
                else:
                    ok &= (t >= 0) & (t < n)
                target.append(np.clip(t, 0, n - 1))
            tx, ty = target
            self.neighbor[:, slot] = np.where(ok, tx * shape[1] + ty, self.size)
            offsets = []
            for p, q, nc, per in (
                (gx // 2, tx // 2, self.coarse_shape[0], periodic[0]),
                (gy // 2, ty // 2, coarse_ny, periodic[1]),
            ):
                d = q - p
                if per and nc >= 3:  # wrap to -1, 0, 1 (on 1 or 2 cells they alias anyway)
                    d = (d + 1) % nc - 1
                offsets.append(d)
            coarse = (gx // 2) * coarse_ny + gy // 2
            dest = coarse * 9 + 3 * (offsets[0] + 1) + offsets[1] + 1
            self.coarse_slot[:, slot] = np.where(ok, dest, dump)
        self.parent = ((gx // 2) * coarse_ny + gy // 2).astype(np.int32)


@functools.lru_cache(maxsize=32)
def hierarchy(shape: tuple[int, int], periodic: tuple[bool, bool]) -> tuple[Level, ...]:
    """Grids from the cell list's (``shape``) down to at most ``COARSEST_CELLS`` cells."""
    levels = [Level(shape, periodic)]
    while levels[-1].size > COARSEST_CELLS:
        levels.append(Level(levels[-1].coarse_shape, periodic))
    return tuple(levels)


def stencil_apply(level: Level, stencil: Float[Array, "c 9"], x: Float[Array, " c"]):
    """(A x)_c = sum over slots of A[c, slot] x[neighbour of c at slot]."""
    padded = materialize(jnp.concatenate([x, jnp.zeros(1, dtype=x.dtype)]))
    return jnp.sum(stencil * padded[jnp.asarray(level.neighbor)], axis=1)


def coarsen(level: Level, stencil: Float[Array, "c 9"]) -> Float[Array, "cc 9"]:
    """Galerkin stencil of the next grid (2 x 2 aggregation)."""
    n_coarse = level.coarse_shape[0] * level.coarse_shape[1]
    flat = jnp.zeros(n_coarse * 9 + 1, dtype=stencil.dtype)
    flat = flat.at[jnp.asarray(level.coarse_slot).ravel()].add(stencil.ravel())
    return flat[:-1].reshape(n_coarse, 9)


def restrict(level: Level, r: Float[Array, " c"]) -> Float[Array, " cc"]:
    """P^T r: sums over the 2 x 2 cells of each coarse cell."""
    n_coarse = level.coarse_shape[0] * level.coarse_shape[1]
    return jnp.zeros(n_coarse, dtype=r.dtype).at[jnp.asarray(level.parent)].add(r)


def dense_matrix(level: Level, stencil: Float[Array, "c 9"]) -> Float[Array, "c c"]:
    """The stencil as a dense matrix (for the coarsest grid's Cholesky factor)."""
    rows = jnp.repeat(jnp.arange(level.size), 9)
    dense = jnp.zeros((level.size, level.size + 1), dtype=stencil.dtype)
    dense = dense.at[rows, jnp.asarray(level.neighbor).ravel()].add(stencil.ravel())
    return dense[:, :-1]


def cell_couplings(
    diagonal: Float[Array, " n"],
    to_unknown: Float[Array, "n k"],
    block: Int[Array, "n k"],
    unknown: Bool[Array, " n"],
) -> Float[Array, "n 9"]:
    """Rows of ``A P`` on the first grid: ``C[i, slot]`` couples particle i to the cell at
    ``slot`` around its own (its diagonal on the centre, minus its couplings to the unknowns
    in that cell); zero off ``unknown``. Every neighbour lies in that 3 x 3 block, so
    ``(A P e)_i = sum_slot C[i, slot] e[cell around i at slot]``.
    ``block`` is the slot of each neighbour's cell (``Neighbors.block``)."""
    one_hot = block[:, :, None] == jnp.arange(9, dtype=block.dtype)[None, None, :]
    couplings = jnp.sum(jnp.where(one_hot, -to_unknown[:, :, None], 0.0), axis=1)
    couplings = couplings + jnp.where(jnp.arange(9) == CENTRE, diagonal[:, None], 0.0)
    return jnp.where(unknown[:, None], couplings, 0.0)


def prolonged_product(
    level: Level,
    couplings: Float[Array, "n 9"],
    cell: Int[Array, " n"],
    unknown: Bool[Array, " n"],
):
    """Return ``e -> (P e, A P e)`` on the particles for first-grid vectors ``e`` padded with
    a zero (``e[n_cells] = 0``), A the fine operator of ``pressure.poisson_operator``:
    ``cell_couplings`` on the cells around each particle's."""
    n_cells = level.size
    # the cells around each particle's cell (the padding cell n_cells around other rows)
    pad = np.full((1, 9), n_cells, np.int32)
    around = jnp.asarray(np.vstack([level.neighbor, pad]))[cell]

    def apply(e):
        pe = jnp.where(unknown, e[cell], 0.0)
        ape = jnp.sum(couplings * e[around], axis=1)
        return pe, ape

    return apply


def galerkin_stencils(
    levels: tuple[Level, ...], couplings: Float[Array, "n 9"], cell: Int[Array, " n"]
) -> list[Float[Array, "c 9"]]:
    """Stencils ``P^T A P`` of every level: level 1 sums the rows of ``A P``
    (``cell_couplings``) over each cell; coarser levels by ``coarsen``."""
    n_cells = levels[0].size
    dest = cell[:, None] * 9 + jnp.arange(9)[None, :]
    flat = jnp.zeros(n_cells * 9 + 9, dtype=couplings.dtype).at[dest.ravel()].add(couplings.ravel())
    stencils = [flat[:-9].reshape(n_cells, 9)]
    for level in levels[:-1]:
        stencils.append(coarsen(level, stencils[-1]))
    return stencils


def v_cycle_preconditioner(
    grid: Grid,
    matvec,
    diagonal: Float[Array, " n"],
    to_unknown: Float[Array, "n k"],
    unknown: Bool[Array, " n"],
    *,
    singular: bool,
):
    """The V-cycle ``r -> M^-1 r`` for the PPE operator of ``pressure.poisson_operator``.

    Args:
        grid: the cell-list grid, each particle's cell and its neighbours' cell slots.
        matvec (Callable): the fine operator, ``x -> A x`` (identity rows off ``unknown``).
        diagonal: the fine operator's diagonal (1 off ``unknown``).
        to_unknown: [N, K] couplings a_ij to unknown neighbours (zero elsewhere).
        unknown: [N] rows solved for (each with a coupling: diagonal > 0).
        singular: the operator has no Dirichlet row (its null space is the constants).

    On the particles the cycle takes one matvec: the residual after the coarse correction
    is that before it minus ``A P e`` (``cell_couplings``, a [N, 9] pass instead of an
    [N, K] matvec).
    """
    levels = hierarchy(grid.shape, grid.periodic)
    n_cells = levels[0].size
    cell = jnp.where(unknown, grid.cell, n_cells)
    couplings = cell_couplings(diagonal, to_unknown, grid.block, unknown)
    stencils = galerkin_stencils(levels, couplings, cell)
    prolong = prolonged_product(levels[0], couplings, cell, unknown)

    def safe_diagonal(stencil):
        d = stencil[:, CENTRE]
        return jnp.where(d > 0, d, 1.0)  # empty cells: r = 0 there, any scale will do

    diagonals = [safe_diagonal(s) for s in stencils]
    coarsest, top = levels[-1], stencils[-1]
    dense = dense_matrix(coarsest, top)
    empty = top[:, CENTRE] <= 0
    dense = dense + jnp.diag(jnp.where(empty, 1.0, 0.0))
    if singular:
        occupied = (~empty).astype(dense.dtype)
        eps = jnp.sum(jnp.where(empty, 0.0, top[:, CENTRE])) / jnp.maximum(jnp.sum(occupied), 1)
        dense = dense + eps * jnp.outer(occupied, occupied) / jnp.maximum(jnp.sum(occupied), 1)
    factor = jsla.cho_factor(dense, lower=True)

    def smooth(apply, d, r, x):
        return x + OMEGA * (r - apply(x)) / d

    def cycle(depth: int, r):
        level = levels[depth]
        if depth == len(levels) - 1:
            return jsla.cho_solve(factor, r)
        stencil, d = stencils[depth], diagonals[depth]

        def apply(x):
            return stencil_apply(level, stencil, x)

        x = OMEGA * r / d
        e = cycle(depth + 1, restrict(level, r - apply(x)))
        x = x + CORRECTION_SCALE * materialize(e)[jnp.asarray(level.parent)]
        return smooth(apply, d, r, x)

    def precondition(r):
        x = jnp.where(unknown, OMEGA * r / diagonal, 0.0)
        residual = materialize(jnp.where(unknown, r - matvec(x), 0.0))
        coarse_r = jnp.zeros(n_cells + 1, dtype=r.dtype).at[cell].add(residual)
        e = materialize(jnp.concatenate([cycle(0, coarse_r[:-1]), jnp.zeros(1, dtype=r.dtype)]))
        # every gathered vector is materialised first: XLA's fusion would otherwise recompute
        # it once per gathered element (``neighbors.materialize``)
        pe, ape = prolong(e)
        x = x + CORRECTION_SCALE * pe
        residual = residual - CORRECTION_SCALE * ape
        return jnp.where(unknown, x + OMEGA * residual / diagonal, r)

    return precondition
