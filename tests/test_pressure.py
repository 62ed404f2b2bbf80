"""The PPE operator is SPD and the projection removes the divergence (DESIGN sec. 6)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from ppe_problem import jittered_ppe

from jaxsph import operators, pressure
from jaxsph.boundaries import extrapolate_wall_pressure
from jaxsph.integrate import correction_for


@pytest.fixture(scope="module")
def cavity_geometry():
    """A small cavity (fluid + walls) with spare inactive slots, particles jittered."""
    p = jittered_ppe("lid-driven-cavity", {"nx": 16, "capacity": 700}, seed=1)
    return p.scene, p.state, p.pairs, p.volume, p.coeff


@pytest.mark.parametrize("dirichlet", [False, True])
def test_operator_is_symmetric_semi_definite_with_the_constants_as_null_space(
    cavity_geometry, dirichlet
):
    """Without Dirichlet rows A is symmetric, x^T A x > 0 off the constants and A 1 = 0 on
    the solved rows; with the top wall as Dirichlet rows, A 1 != 0 (definite)."""
    scene, state, pairs, volume, coeff = cavity_geometry
    unknown = state.is_fluid
    fixed = state.is_wall & (state.position[:, 1] > 0.5) if dirichlet else None
    assert int(jnp.sum(~state.active)) > 0  # padded slots are part of the system
    matvec, diagonal, _, _, rows = pressure.poisson_operator(pairs, coeff, volume, unknown, fixed)
    assert bool(jnp.all(rows == unknown))  # every fluid particle of the cavity is coupled
    keys = jax.random.split(jax.random.PRNGKey(0), 4)
    for kx, ky in (keys[:2], keys[2:]):
        x = jax.random.normal(kx, volume.shape)
        y = jax.random.normal(ky, volume.shape)
        lhs, rhs = jnp.dot(matvec(x), y), jnp.dot(x, matvec(y))
        assert abs(float(lhs - rhs)) <= 1e-12 * abs(float(lhs))
        assert float(jnp.dot(x, matvec(x))) > 0
    ones = jnp.where(rows, 1.0, 0.0)
    on_rows = jnp.max(jnp.abs(jnp.where(rows, matvec(ones), 0.0)))
    if dirichlet:
        assert float(on_rows) > 0.1 * float(jnp.max(diagonal[rows]))
    else:
        assert float(on_rows) <= 1e-12 * float(jnp.max(diagonal[rows]))


def test_projection_reduces_divergence(cavity_geometry):
    """alpha = 0: CG reaches its tolerance; div u falls well below that of u*.

    u* is a smooth, compressible field with zero normal velocity on the walls (the wall
    particles carry zero velocity, as after a predictor step).
    """
    scene, state, pairs, volume, coeff = cavity_geometry
    config, params = scene.config, scene.params
    fluid = state.is_fluid
    x = state.position
    u_star = jnp.where(
        fluid[:, None],
        jnp.stack(
            [
                jnp.sin(jnp.pi * x[:, 0]) * jnp.sin(jnp.pi * x[:, 1]) ** 2,
                x[:, 0] * (1 - x[:, 0]) * jnp.sin(2 * jnp.pi * x[:, 1]),
            ],
            1,
        ),
        state.velocity,
    )
    correction = correction_for(config, pairs, volume)
    dt = params.dt
    div_star = operators.divergence(pairs, u_star, volume, correction)
    tol = 1e-10
    p_fluid, residual = pressure.solve_pressure(
        pairs,
        coeff,
        volume,
        params.density / dt * div_star,
        unknown=fluid,
        x0=jnp.zeros_like(volume),
        tol=tol,
        maxiter=5000,
    )
    assert float(residual) <= 1.5 * tol
    rho = jnp.full_like(volume, params.density)
    p = extrapolate_wall_pressure(pairs, p_fluid, rho, fluid, state.is_wall, None)
    a_p = operators.pressure_acceleration(config, pairs, p, rho, state.mass, correction, 1.0)
    u_new = jnp.where(fluid[:, None], u_star + dt * a_p, u_star)
    div_new = operators.divergence(pairs, u_new, volume, correction)
    before = float(jnp.sqrt(jnp.mean(div_star[fluid] ** 2)))
    after = float(jnp.sqrt(jnp.mean(div_new[fluid] ** 2)))
    print(f"rms divergence: u* {before:.3e} -> u^n+1 {after:.3e} (factor {before / after:.1f})")
    assert after < before / 5
    # the gauge: zero mean over the unknowns, inactive slots untouched
    unknown = fluid
    total = float(jnp.sum(jnp.where(unknown, p_fluid, 0.0)))
    assert abs(total) < 1e-8 * float(jnp.sum(jnp.abs(p_fluid)))
    assert bool(jnp.all(jnp.where(state.active, True, p == 0.0)))


@pytest.mark.parametrize("dirichlet", [False, True])
def test_scaled_jacobi_cg_matches_a_dense_solve(cavity_geometry, dirichlet):
    """The Jacobi path (plain CG on D^-1/2 A D^-1/2) gives the solution of the dense system:
    the zero-mean one without Dirichlet rows, the unique one with the top wall's particles as
    Dirichlet rows at p = 0.5."""
    scene, state, pairs, volume, coeff = cavity_geometry
    unknown = state.is_fluid
    top = state.is_wall & (state.position[:, 1] > 0.5)
    fixed = top if dirichlet else None
    x = state.position
    source = jnp.where(unknown, 1e3 * jnp.sin(7.0 * x[:, 0]) * jnp.cos(5.0 * x[:, 1]), 0.0)
    x0 = jnp.where(top, 0.5, 0.0) if dirichlet else jnp.zeros_like(volume)
    p, residual = pressure.solve_pressure(
        pairs, coeff, volume, source, unknown=unknown, x0=x0, tol=1e-12, maxiter=5000, fixed=fixed
    )
    assert float(residual) <= 2e-12
    matvec, _, a_ij, _, rows = pressure.poisson_operator(pairs, coeff, volume, unknown, fixed)
    dense = jax.vmap(matvec)(jnp.eye(volume.shape[0])).T
    b = jnp.where(unknown, -volume * source, 0.0)
    if dirichlet:
        b = b + jnp.sum(jnp.where(pairs.gather(fixed), a_ij, 0.0) * pairs.gather(x0), 1)
    else:
        b = jnp.where(unknown, b - jnp.sum(b) / jnp.sum(unknown), 0.0)
        # A + u u^T (u: the rows' indicator) is definite; for b with zero mean its solution
        # is A's zero-mean one
        u = jnp.where(rows, 1.0, 0.0)
        dense = dense + jnp.outer(u, u)
    expected = jnp.where(unknown, jnp.linalg.solve(dense, b), 0.0)
    scale = float(jnp.max(jnp.abs(expected)))
    np.testing.assert_allclose(jnp.where(unknown, p, 0.0), expected, rtol=0, atol=1e-9 * scale)
    if dirichlet:
        assert bool(jnp.all(jnp.where(top, p == 0.5, True)))


def test_the_gradient_of_the_solution_does_not_depend_on_the_warm_start(cavity_geometry):
    """Reverse mode solves the adjoint system from a zero start (``conjugate_gradient``): the
    forward's warm start guesses the pressure, not the adjoint, so the gradient is the same
    to the bit whatever the warm start. ``jsl.cg`` alone would start the adjoint from it
    (measured: 7e-12 relative off with this start, 9e-8 with one 1e9 off, and more
    iterations)."""
    scene, state, pairs, volume, coeff = cavity_geometry
    unknown = state.is_fluid
    x = state.position
    weight = jnp.where(unknown, jnp.cos(3.0 * x[:, 0] + x[:, 1]), 0.0)
    source = jnp.where(unknown, 1e3 * jnp.sin(7.0 * x[:, 0]) * jnp.cos(5.0 * x[:, 1]), 0.0)

    def gradient(x0):
        def objective(s):
            p, _ = pressure.solve_pressure(
                pairs, coeff, volume, s, unknown=unknown, x0=x0, tol=1e-10, maxiter=2000
            )
            return jnp.sum(weight * p)

        return jax.jit(jax.grad(objective))(source)

    noise = np.random.default_rng(3).standard_normal(volume.shape[0])
    cold = gradient(jnp.zeros_like(volume))
    warm = gradient(jnp.where(unknown, 1e3 * noise, 0.0))
    np.testing.assert_array_equal(warm, cold)
