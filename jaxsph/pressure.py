"""Pressure Poisson equation of stabilised ISPH (seed Eq. 1; Asai et al. 2012).

    <lap p^{n+1}>_i = rho0/dt <div u*>_i + alpha (rho0 - <rho^n>_i) / dt^2

is discretised with the Morris Laplacian, ``<lap p>_i = sum_j c_ij (p_i - p_j)`` (see
``operators.laplacian_coefficients``), and solved matrix-free with
``jax.scipy.sparse.linalg.cg``.

Sign convention and symmetry: row i is multiplied by ``-V_i``, giving

    (A p)_i = sum_j a_ij (p_i - p_j),   a_ij = -V_i c_ij = -V_i V_j F_ij kappa_ij >= 0,

a weighted graph Laplacian whose entries are exactly symmetric, hence symmetric positive
semi-definite. Rows that are not unknowns (inactive slots; wall and inflow particles, which the
step leaves out so that no flux crosses a wall: a discrete homogeneous Neumann condition) are
the identity with zero right-hand side. Dirichlet particles (the outflow buffer's reference
pressure 0) are identity rows too; their couplings move to the right-hand side. Without any
Dirichlet particle (periodic or closed boxes) the source is projected to zero mean and the
pressure is the zero-mean solution of the singular, consistent system.

``cg`` reports nothing about convergence (``info`` is None), so the true relative residual
``|b - A p| / |b|`` is computed after the solve and returned. Warm start: previous pressure.
Preconditioner: Jacobi, solved as plain CG on the symmetrically scaled system
(``jacobi_scaled_solve``), or one aggregation multigrid V-cycle on the cell-list grids
(``multigrid``; far fewer iterations where the domain is long in units of dx, e.g. the
cylinder's channel), whose operator carries a rank-one gauge term ``eps 1 1^T / n`` over the
unknowns instead, so that it is SPD. Reverse mode differentiates through the solve by the
adjoint CG solve (``lax.custom_linear_solve``), which is exact because the operator is
symmetric.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import jax.scipy.sparse.linalg as jsl
from jaxtyping import Array, Bool, Float

from jaxsph import multigrid
from jaxsph.operators import Pairs


def pair_couplings(
    pairs: Pairs,
    laplacian_coeff: Float[Array, "n k"],
    volume: Float[Array, " n"],
    unknown: Bool[Array, " n"],
    fixed: Bool[Array, " n"] | None,
):
    """(a_ij, the couplings to unknown neighbours, diagonal) of the PPE operator A over the
    unknown rows, without the gauge term: ``(A x)_i = d_i x_i - sum_j a_ij x_j`` with
    ``d_i = sum_j a_ij`` over unknown and ``fixed`` neighbours (0 on other rows)."""
    a_ij = jnp.where(pairs.mask, -volume[:, None] * laplacian_coeff, 0.0)
    a_ij = jnp.where(unknown[:, None], a_ij, 0.0)
    to_unknown = jnp.where(pairs.gather(unknown), a_ij, 0.0)
    coupled = unknown if fixed is None else unknown | fixed
    diagonal = jnp.sum(jnp.where(pairs.gather(coupled), a_ij, 0.0), axis=1)
    return a_ij, to_unknown, diagonal


def poisson_operator(
    pairs: Pairs,
    laplacian_coeff: Float[Array, "n k"],
    volume: Float[Array, " n"],
    unknown: Bool[Array, " n"],
    fixed: Bool[Array, " n"] | None,
):
    """Return (matvec, diagonal, a_ij, to_unknown, gauge_weight) of the SPD PPE operator A
    over the unknown rows (``to_unknown``: the couplings a_ij to unknown neighbours). Where
    there is no Dirichlet row, A carries the rank-one gauge term ``w 1 1^T`` over the unknowns,
    ``w = eps / n`` with eps the mean diagonal; ``gauge_weight`` is w, or None.

    Args:
        pairs: neighbour pairs.
        laplacian_coeff: c_ij = V_j F_ij (kappa_ij) from ``laplacian_coefficients``.
        volume: particle volumes V_i.
        unknown: rows solved for; other rows are identity rows.
        fixed: Dirichlet particles (their couplings add to the diagonal; their values go to
            the right-hand side), or None: then the constant null space is removed.
    """
    a_ij, to_unknown, diagonal = pair_couplings(pairs, laplacian_coeff, volume, unknown, fixed)
    weight = None
    if fixed is None:
        n_unknown = jnp.maximum(jnp.sum(unknown), 1)
        weight = jnp.sum(jnp.where(unknown, diagonal, 0.0)) / n_unknown**2  # mean diagonal / n
        diagonal = diagonal + weight
    diagonal = jnp.where(unknown, diagonal, 1.0)

    def matvec(x):
        ax = laplacian_matvec(diagonal, to_unknown, pairs.index, x)
        if weight is not None:
            ax = ax + weight * (jnp.sum(jnp.where(unknown, x, 0.0)) - x)
        return jnp.where(unknown, ax, x)

    return matvec, diagonal, a_ij, to_unknown, weight


def laplacian_matvec(
    diagonal: Float[Array, " n"],
    coupling: Float[Array, "n k"],
    index: Array,
    x: Float[Array, " n"],
) -> Float[Array, " n"]:
    """(A x)_i = d_i x_i - sum_j a_ij x_j with precomputed pair coefficients a_ij.

    ``x`` is CG's loop carry, already in memory: a plain gather (no ``materialize``).
    """
    return diagonal * x - jnp.sum(coupling * x[index], axis=1)


@jax.named_scope("ppe")
def solve_pressure(
    pairs: Pairs,
    laplacian_coeff: Float[Array, "n k"],
    volume: Float[Array, " n"],
    source: Float[Array, " n"],
    *,
    unknown: Bool[Array, " n"],
    x0: Float[Array, " n"],
    tol: float,
    maxiter: int,
    fixed: Bool[Array, " n"] | None = None,
    grid: multigrid.Grid | None = None,
) -> tuple[Float[Array, " n"], Float[Array, ""]]:
    """Solve <lap p>_i = source_i for the unknown rows.

    Args:
        pairs, laplacian_coeff, volume: as for ``poisson_operator``.
        source: right-hand side of seed Eq. 1 per particle (read on unknown rows only).
        unknown: rows solved for (fluid particles).
        x0: warm start; on ``fixed`` rows, their prescribed (Dirichlet) pressure.
        tol, maxiter: CG relative tolerance and iteration budget.
        fixed: Dirichlet particles, or None for a zero-mean solution (no Dirichlet row).
        grid: precondition with the multigrid V-cycle on these cells (``multigrid``);
            None: Jacobi.

    Returns:
        (pressure, true relative residual |b - A p| / |b|); fixed rows keep their value,
        other non-unknown rows are 0.
    """
    if grid is None:
        return jacobi_scaled_solve(
            pairs, laplacian_coeff, volume, source, unknown, x0, tol, maxiter, fixed
        )
    matvec, diagonal, a_ij, to_unknown, gauge_weight = poisson_operator(
        pairs, laplacian_coeff, volume, unknown, fixed
    )
    b, x0, p_fixed = right_hand_side(pairs, a_ij, volume, source, unknown, x0, fixed)
    precondition = multigrid.v_cycle_preconditioner(
        grid, matvec, diagonal, to_unknown, unknown, gauge_weight
    )
    x, _ = jsl.cg(matvec, b, x0=x0, tol=tol, atol=0.0, maxiter=maxiter, M=precondition)
    residual = relative_residual(matvec, x, b)
    if fixed is not None:
        x = jnp.where(fixed, p_fixed, x)
    return x, residual


def right_hand_side(pairs: Pairs, a_ij, volume, source, rows, x0, fixed):
    """(b, warm start, Dirichlet values) of ``A p = b = -V source`` on ``rows``: without a
    Dirichlet row b is projected to zero mean over ``rows`` (the range of the singular
    operator); with them their couplings move to b."""
    b = jnp.where(rows, -volume * source, 0.0)
    if fixed is None:
        n_rows = jnp.maximum(jnp.sum(rows), 1)
        return jnp.where(rows, b - jnp.sum(b) / n_rows, 0.0), jnp.where(rows, x0, 0.0), None
    p_fixed = jnp.where(fixed, x0, 0.0)
    b = b + jnp.sum(jnp.where(pairs.gather(fixed), a_ij, 0.0) * pairs.gather(p_fixed), 1)
    return b, jnp.where(rows, x0, 0.0), p_fixed


def jacobi_scaled_solve(
    pairs: Pairs, laplacian_coeff, volume, source, unknown, x0, tol, maxiter, fixed
):
    """Jacobi-preconditioned CG as plain CG on the symmetrically scaled system
    ``(S A S) y = S b``, ``S = D^-1/2``, ``p = S y`` (the same Krylov iterates; Saad 2003,
    Sec. 9.2): S A S has unit diagonal, so each iteration skips the preconditioner's pass
    and the separate r . r of the stop test (CG tests r . r = r . z). Without Dirichlet rows
    the singular, consistent system is solved as it is (CG stays in the range of S A S, to
    which S b belongs) and p is then shifted to zero mean over the unknowns, instead of a
    rank-one gauge term in every matvec. Rows without any coupling (a particle with no
    unknown or Dirichlet neighbour) are left out: p = 0 there.
    """
    a_ij, to_unknown, diagonal = pair_couplings(pairs, laplacian_coeff, volume, unknown, fixed)
    rows = unknown & (diagonal > 0)
    root = jnp.sqrt(jnp.where(rows, diagonal, 1.0))
    scale = jnp.where(rows, 1.0 / root, 0.0)
    coupling = scale[:, None] * to_unknown * pairs.gather(scale)
    b, x0, p_fixed = right_hand_side(pairs, a_ij, volume, source, rows, x0, fixed)

    def matvec(y):
        return y - jnp.sum(coupling * y[pairs.index], axis=1)

    y, _ = jsl.cg(matvec, scale * b, x0=root * x0, tol=tol, atol=0.0, maxiter=maxiter)
    # A p = S^-1 (S A S) y on the solved rows
    residual = relative_residual(lambda v: root * matvec(v), y, b)
    p = scale * y
    if fixed is None:
        mean = jnp.sum(jnp.where(unknown, p, 0.0)) / jnp.maximum(jnp.sum(unknown), 1)
        return jnp.where(unknown, p - mean, 0.0), residual
    return jnp.where(fixed, p_fixed, p), residual


def relative_residual(matvec, x: Array, b: Array) -> Float[Array, ""]:
    """|b - A x| / |b| (0 when b = 0)."""
    b_norm = jnp.linalg.norm(b)
    safe = jnp.where(b_norm > 0, b_norm, 1.0)
    return jnp.where(b_norm > 0, jnp.linalg.norm(b - matvec(x)) / safe, 0.0)
