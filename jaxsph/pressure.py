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
the identity with zero right-hand side, as are unknowns without any coupling (p = 0 there).
Dirichlet particles (the outflow buffer's reference pressure 0) are identity rows too; their
couplings move to the right-hand side. Without any Dirichlet particle (periodic or closed
boxes) the system is singular with the constants as null space: the source is projected to
zero mean, CG solves the consistent system as it is (its iterates stay in the range, up to a
constant), and the pressure is then shifted to zero mean. No rank-one gauge term in the
matvec: it would cost a reduction over the unknowns in every CG iteration (docs/design.md,
"Operators and the pressure solve").

``cg`` reports nothing about convergence (``info`` is None), so the true relative residual
``|b - A p| / |b|`` is computed after the solve and returned. Warm start: previous pressure.
Preconditioner: Jacobi, solved as plain CG on the symmetrically scaled system
(``jacobi_scaled_solve``), or one aggregation multigrid V-cycle on the cell-list grids
(``multigrid``; far fewer iterations where the domain is long in units of dx, e.g. the
cylinder's channel). Reverse mode differentiates through the solve by the adjoint CG solve
(``lax.custom_linear_solve``, ``conjugate_gradient``), which is exact because the operator is
symmetric (the cotangent of a zero-mean pressure has zero mean, so the adjoint system is
consistent too); the adjoint starts from zero, not from the warm start.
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
    unknown rows: ``(A x)_i = d_i x_i - sum_j a_ij x_j`` with ``d_i = sum_j a_ij`` over
    unknown and ``fixed`` neighbours (0 on other rows)."""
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
    """Return (matvec, diagonal, a_ij, to_unknown, rows) of the PPE operator A.

    ``rows`` are the unknowns with a coupling (``diagonal > 0``); every other row is the
    identity (diagonal 1). A is symmetric positive definite when some row couples to a
    Dirichlet particle, else positive semi-definite with the constants on ``rows`` as its null
    space. ``to_unknown`` holds the couplings a_ij to unknown neighbours.

    Args:
        pairs: neighbour pairs.
        laplacian_coeff: c_ij = V_j F_ij (kappa_ij) from ``laplacian_coefficients``.
        volume: particle volumes V_i.
        unknown: rows solved for.
        fixed: Dirichlet particles (their couplings add to the diagonal; their values go to
            the right-hand side), or None.
    """
    a_ij, to_unknown, diagonal = pair_couplings(pairs, laplacian_coeff, volume, unknown, fixed)
    rows = unknown & (diagonal > 0)
    diagonal = jnp.where(rows, diagonal, 1.0)

    def matvec(x):
        return jnp.where(rows, laplacian_matvec(diagonal, to_unknown, pairs.index, x), x)

    return matvec, diagonal, a_ij, to_unknown, rows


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
        pairs: neighbour pairs, as for ``poisson_operator``.
        laplacian_coeff: c_ij, as for ``poisson_operator``.
        volume: particle volumes V_i.
        source: right-hand side of seed Eq. 1 per particle (read on unknown rows only).
        unknown: rows solved for (fluid particles).
        x0: warm start; on ``fixed`` rows, their prescribed (Dirichlet) pressure.
        tol: CG relative tolerance.
        maxiter: CG iteration budget.
        fixed: Dirichlet particles, or None for a zero-mean solution (no Dirichlet row).
        grid: precondition with the multigrid V-cycle on these cells (``multigrid``);
            None: Jacobi.

    Returns:
        (pressure, true relative residual |b - A p| / |b|); fixed rows keep their value,
        other rows outside ``poisson_operator``'s ``rows`` are 0.
    """
    matvec, diagonal, a_ij, to_unknown, rows = poisson_operator(
        pairs, laplacian_coeff, volume, unknown, fixed
    )
    b, x0, p_fixed = right_hand_side(pairs, a_ij, volume, source, rows, x0, fixed)
    if grid is None:
        p, residual = jacobi_scaled_solve(pairs, diagonal, to_unknown, rows, b, x0, tol, maxiter)
    else:
        precondition = multigrid.v_cycle_preconditioner(
            grid, matvec, diagonal, to_unknown, rows, singular=fixed is None
        )
        p = conjugate_gradient(matvec, b, x0, tol=tol, maxiter=maxiter, precondition=precondition)
        residual = relative_residual(matvec, p, b)
    if fixed is not None:
        return jnp.where(fixed, p_fixed, p), residual
    # the singular system's solutions differ by constants on the rows: the zero-mean one
    mean = jnp.sum(jnp.where(rows, p, 0.0)) / jnp.maximum(jnp.sum(rows), 1)
    return jnp.where(rows, p - mean, 0.0), residual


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


def jacobi_scaled_solve(pairs: Pairs, diagonal, to_unknown, rows, b, x0, tol, maxiter):
    """Jacobi-preconditioned CG as plain CG on the symmetrically scaled system
    ``(S A S) y = S b``, ``S = D^-1/2``, ``p = S y`` (the same Krylov iterates; Saad 2003,
    Sec. 9.2): S A S has unit diagonal, so each iteration skips the preconditioner's pass
    and the separate r . r of the stop test (CG tests r . r = r . z). Returns (p, the true
    relative residual of A p = b).
    """
    root = jnp.sqrt(diagonal)
    scale = jnp.where(rows, 1.0 / root, 0.0)
    coupling = scale[:, None] * to_unknown * pairs.gather(scale)

    def scaled_matvec(y):
        return y - jnp.sum(coupling * y[pairs.index], axis=1)

    y = conjugate_gradient(scaled_matvec, scale * b, root * x0, tol=tol, maxiter=maxiter)
    # A p = S^-1 (S A S) y on the solved rows
    residual = relative_residual(lambda v: root * scaled_matvec(v), y, b)
    return scale * y, residual


def conjugate_gradient(matvec, b, x0, *, tol: float, maxiter: int, precondition=None):
    """``jax.scipy.sparse.linalg.cg`` from the warm start ``x0`` for A x = b (A symmetric),
    differentiated implicitly (``lax.custom_linear_solve``), with the adjoint system of
    reverse mode solved by the same CG from a zero start.

    ``jsl.cg`` alone starts every solve of its derivatives from ``x0``; the warm start guesses
    the pressure, not the adjoint, whose right-hand side is the cotangent. Forward-mode
    tangent solves still start from ``x0`` (``custom_linear_solve`` gives them the primal's
    solve).
    """

    def solve(start):
        def run(operator, rhs):
            x, _ = jsl.cg(
                operator, rhs, x0=start, tol=tol, atol=0.0, maxiter=maxiter, M=precondition
            )
            return x

        return run

    return jax.lax.custom_linear_solve(
        matvec, b, solve=solve(x0), transpose_solve=solve(jnp.zeros_like(b)), symmetric=True
    )


def keep_solutions(primitive, *_, **__) -> bool:
    """``jax.checkpoint`` policy that keeps the linear solves' solutions (the outputs of
    ``custom_linear_solve``), so that the step recomputed in reverse mode skips its forward
    CG solve. (A ``checkpoint_name`` on the solution would not do: the derivative rule of
    ``custom_linear_solve`` reads the unnamed solution.)"""
    return primitive.name == "custom_linear_solve"


def relative_residual(matvec, x: Array, b: Array) -> Float[Array, ""]:
    """|b - A x| / |b| (0 when b = 0)."""
    b_norm = jnp.linalg.norm(b)
    safe = jnp.where(b_norm > 0, b_norm, 1.0)
    return jnp.where(b_norm > 0, jnp.linalg.norm(b - matvec(x)) / safe, 0.0)
