"""The multigrid preconditioner: Galerkin stencils, SPD, faster CG, same solution and gradient."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from ppe_problem import jittered_ppe

from jaxsph import multigrid, operators, pressure, scenes
from jaxsph.state import Kind


def jittered_problem(name: str, values: dict):
    """PPE pieces of a scene with its fluid jittered by 0.15 dx, plus its Dirichlet rows and
    cell grid."""
    p = jittered_ppe(name, values, seed=3)
    config, state = p.scene.config, p.state
    fixed = state.kind == Kind.OUTFLOW if config.buffers is not None else None
    grid = multigrid.Grid(config.cells_per_axis, config.periodic, p.nbrs.cell, p.nbrs.block)
    return state, config, p.pairs, p.volume, p.coeff, fixed, grid


PROBLEMS = {
    # closed box with walls (singular: no Dirichlet row), spare inactive slots; 18 x 18 cells
    "cavity": ("lid-driven-cavity", {"nx": 40, "capacity": 2400}),
    # periodic box whose odd cell grid (19 x 19 -> 10 x 10) wraps at the coarse level too
    "periodic": ("taylor-green", {"nx": 50}),
    # channel with walls, inflow (Neumann) and outflow (Dirichlet) rows; 29 x 19 cells
    "channel": ("cylinder", {"resolution": 6, "width": 8.0}),
}


@pytest.fixture(scope="module", params=sorted(PROBLEMS))
def problem(request):
    name, values = PROBLEMS[request.param]
    return (request.param, *jittered_problem(name, values))


def test_coarse_stencils_are_the_galerkin_products(problem):
    """stencil_l x = P_l^T A P_l x for random coarse vectors, level by level."""
    _, state, config, pairs, volume, coeff, fixed, grid = problem
    levels = multigrid.hierarchy(grid.shape, grid.periodic)
    n_cells = levels[0].size

    @jax.jit  # one program (op by op, each primitive compiled on its own: about 4x the time)
    def products(key):
        matvec, diagonal, _, to_unknown, unknown = pressure.poisson_operator(
            pairs, coeff, volume, state.is_fluid, fixed
        )
        cell = jnp.where(unknown, grid.cell, n_cells)
        couplings = multigrid.cell_couplings(diagonal, to_unknown, grid.block, unknown)
        stencils = multigrid.galerkin_stencils(levels, couplings, cell)
        # the rows of A P: (A P e)_i from the [N, 9] couplings equals the matvec of P e
        key, sub = jax.random.split(key)
        e = jnp.concatenate([jax.random.normal(sub, (n_cells,)), jnp.zeros(1)])
        pe, ape = multigrid.prolonged_product(levels[0], couplings, cell, unknown)(e)
        checks = [(ape, jnp.where(unknown, matvec(pe), 0.0))]
        # P^T A P x_c on the particles against the finest stencil
        key, sub = jax.random.split(key)
        x_c = jax.random.normal(sub, (n_cells,))
        x = jnp.where(unknown, jnp.concatenate([x_c, jnp.zeros(1)])[cell], 0.0)
        ax = diagonal * x - jnp.sum(to_unknown * x[pairs.index], axis=1)
        fine_galerkin = jnp.zeros(n_cells + 1).at[cell].add(jnp.where(unknown, ax, 0.0))[:-1]
        checks.append((multigrid.stencil_apply(levels[0], stencils[0], x_c), fine_galerkin))
        # each coarser stencil against the restriction of the finer one's product
        pairs_of_levels = zip(levels, levels[1:], stencils, stencils[1:], strict=False)
        for fine, coarse, s_fine, s_coarse in pairs_of_levels:
            key, sub = jax.random.split(key)
            y = jax.random.normal(sub, (coarse.size,))
            expected = multigrid.restrict(
                fine, multigrid.stencil_apply(fine, s_fine, y[jnp.asarray(fine.parent)])
            )
            checks.append((multigrid.stencil_apply(coarse, s_coarse, y), expected))
        return checks

    checks = products(jax.random.PRNGKey(0))
    for level, (got, expected) in enumerate(checks):
        atol = (1e-12 if level == 0 else 1e-11) * float(jnp.max(jnp.abs(expected)))
        np.testing.assert_allclose(got, expected, rtol=0, atol=atol, err_msg=f"check {level}")
    assert len(levels) >= 2 and levels[-1].size <= multigrid.COARSEST_CELLS


def preconditioner(problem):
    _, state, config, pairs, volume, coeff, fixed, grid = problem
    unknown = state.is_fluid
    matvec, diagonal, _, to_unknown, rows = pressure.poisson_operator(
        pairs, coeff, volume, unknown, fixed
    )
    return jax.jit(
        multigrid.v_cycle_preconditioner(
            grid, matvec, diagonal, to_unknown, rows, singular=fixed is None
        )
    )


def test_v_cycle_is_symmetric_positive_definite(problem):
    precondition = preconditioner(problem)
    n = problem[4].shape[0]
    keys = jax.random.split(jax.random.PRNGKey(1), 6)
    for kx, ky in zip(keys[::2], keys[1::2], strict=True):
        x, y = jax.random.normal(kx, (n,)), jax.random.normal(ky, (n,))
        lhs, rhs = jnp.dot(precondition(x), y), jnp.dot(x, precondition(y))
        assert abs(float(lhs - rhs)) <= 1e-11 * float(jnp.abs(precondition(x)).sum() * 10)
        assert float(jnp.dot(x, precondition(x))) > 0


def solve(problem, source, *, use_grid, tol, maxiter, coeff=None, volume=None):
    _, state, config, pairs, volume0, coeff0, fixed, grid = problem
    return pressure.solve_pressure(
        pairs,
        coeff0 if coeff is None else coeff,
        volume0 if volume is None else volume,
        source,
        unknown=state.is_fluid,
        x0=jnp.zeros_like(volume0),
        tol=tol,
        maxiter=maxiter,
        fixed=fixed,
        grid=grid if use_grid else None,
    )


def smooth_source(state):
    x, y = state.position[:, 0], state.position[:, 1]
    return jnp.where(state.is_fluid, jnp.sin(3.0 * x / x.max()) * jnp.cos(2.0 * y / y.max()), 0)


@pytest.mark.integration
@pytest.mark.parametrize("name", ["cavity", "channel"])
def test_multigrid_cg_reaches_the_jacobi_solution_in_fewer_iterations(name):
    problem = (name, *jittered_problem(*PROBLEMS[name]))
    state = problem[1]
    source = 1e3 * smooth_source(state)
    reference, res_ref = solve(problem, source, use_grid=False, tol=1e-12, maxiter=20_000)
    assert float(res_ref) < 1e-11
    # the channel's hierarchy (640, 160, 40 cells) needs about 25 (33 without over-correction)
    budget = 27
    p_mg, res_mg = solve(problem, source, use_grid=True, tol=1e-8, maxiter=budget)
    _, res_jacobi = solve(problem, source, use_grid=False, tol=1e-8, maxiter=budget)
    print(
        f"{name}: residual after {budget} iterations: multigrid {float(res_mg):.1e}, "
        f"Jacobi {float(res_jacobi):.1e}"
    )
    assert float(res_mg) <= 1.5e-8
    assert float(res_jacobi) > 100 * float(res_mg)
    scale = float(jnp.max(jnp.abs(reference)))
    assert float(jnp.max(jnp.abs(p_mg - reference))) < 1e-6 * scale


@pytest.mark.integration
@pytest.mark.parametrize("name", ["channel", "cavity"])
def test_gradient_through_the_multigrid_solve_matches_finite_differences(name):
    """d/dtheta of sum(w p) with the volumes scaled by (1 + theta s): the adjoint solve of
    custom_linear_solve is preconditioned by the same V-cycle; in the closed cavity the
    system is singular, and the adjoint one is consistent because p is shifted to zero
    mean after the solve."""
    problem = (name, *jittered_problem(*PROBLEMS[name]))
    _, state, config, pairs, volume, coeff, fixed, grid = problem
    source = 1e3 * smooth_source(state)
    s = jnp.sin(7.0 * state.position[:, 1])
    w = jnp.cos(5.0 * state.position[:, 0])

    def objective(theta, use_grid):
        v = volume * (1.0 + theta * s)
        c = operators.laplacian_coefficients(config, pairs, v)
        p, _ = solve(problem, source, use_grid=use_grid, tol=1e-12, maxiter=5000, coeff=c, volume=v)
        return jnp.sum(jnp.where(state.is_fluid, w * p, 0.0))

    grad = jax.jit(jax.grad(objective), static_argnums=1)
    grad_mg, grad_jacobi = float(grad(0.0, True)), float(grad(0.0, False))
    value = jax.jit(objective, static_argnums=1)
    step = 1e-5
    fd = (value(step, True) - value(-step, True)) / (2 * step)
    assert abs(grad_mg - grad_jacobi) <= 1e-8 * abs(grad_jacobi)
    assert abs(grad_mg - float(fd)) <= 1e-6 * abs(grad_mg)


@pytest.mark.parametrize(
    ("values", "expected"),
    [
        ({"nx": 16}, "jacobi"),  # taylor-green's default "auto", 256 particles
        ({"nx": 64}, "multigrid"),  # 4,096 particles
        ({"nx": 64, "preconditioner": "jacobi"}, "jacobi"),  # an explicit choice stands
    ],
)
def test_auto_preconditioner_switches_to_multigrid_with_the_particle_count(values, expected):
    from jaxsph.scenes.spec import AUTO_MULTIGRID_SLOTS

    assert 16**2 < AUTO_MULTIGRID_SLOTS <= 64**2
    assert scenes.build("taylor-green", values).config.preconditioner == expected


def test_unknown_preconditioner_is_rejected_by_name():
    with pytest.raises(scenes.ParameterError, match="preconditioner"):
        scenes.build("cylinder", {"preconditioner": "ilu"})


def test_float32_step_keeps_its_precision_through_the_v_cycle():
    """A float32 cylinder step with the multigrid PPE runs and stays float32 (CG's loop carry
    must keep its dtype)."""
    from jaxsph.integrate import rollout

    scene = scenes.build("cylinder", {"resolution": 6, "precision": "float32"})
    state, history, _ = jax.jit(lambda s: rollout(scene.config, s, scene.params, 2))(scene.state)
    assert state.pressure.dtype == jnp.float32
    assert int(state.status) == 0 and float(jnp.max(history.cg_residual)) < 1e-3
