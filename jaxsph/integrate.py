"""The stabilised ISPH step (projection method; Cummins & Rudman 1999, Asai et al. 2012).

One step, drift-kick-drift, for fluid particles (walls keep their positions and prescribed
velocities, free-slip walls the tangential velocity of the fluid around them):

0. drift ``x^{n+1/2} = x^n + dt/2 u^n``; neighbour list and pair geometry at x^{n+1/2} (the
   only ones built per step); free-slip wall particles take the fluid's tangential velocity;
1. predictor ``u* = u^n + dt (nu <lap u^n> + f)`` (Morris Laplacian; wall pairs through the
   configured no-slip model);
2. pressure (seed Eq. 1) at x^{n+1/2}:
   ``<lap p> = rho0/dt <div u*> - rho0/2 tr(grad u^n grad u^n) + alpha (rho0 - rho)/dt^2``;
3. corrector ``u^{n+1} = u* - dt <grad p / rho>`` with the configured gradient model;
4. optional particle shifting (Xu et al. 2009) of the fluid at x^{n+1/2} with the Taylor
   transfer of u^{n+1} and p^{n+1} (to second order in u when ``Config.shifting_order`` is
   2), on the step's own geometry; then the drift ``x^{n+1} = x^{n+1/2} + dr + dt/2 u^{n+1}``
   and periodic wrap.

Why the middle term: the projection must make u^{n+1} divergence-free where it will be used,
at x^{n+1}, but the divergence is measured at x^{n+1/2}. Moving points by ``delta = dt/2 u``
changes the divergence of a carried field by ``-tr(grad u grad delta)``, so the target at
x^{n+1/2} is ``dt/2 tr(grad u grad u)`` instead of 0. Without it the pressure of the first step
is half the physical one and the whole run lags by dt/2, a first-order error (measured on the
Taylor-Green vortex, nx = 32, t = 0.1, no shifting: velocity L2 error 3.4, 1.8, 0.83, 0.39 % at
cfl = 0.4, 0.2, 0.1, 0.05 without the term; 0.30, 0.30, 0.34, 0.38 % with it, where the
spatial error dominates).

Only the components a configuration needs are traced: no correction matrix for the sum or
difference models, no shifting pass when shifting is off, no wall terms without walls, no body
force unless ``Config.body_force``.

``make_step(config)`` returns ``step(state, params) -> (state, diagnostics)``. ``rollout``
scans it; it is pure and un-jitted, so ``grad``/``vmap``/``jit`` compose outside it.
"""

from __future__ import annotations

import functools
import math

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from jaxsph import boundaries, diagnostics, multigrid, operators, pressure, shifting
from jaxsph.neighbors import find_neighbors, wrap_periodic
from jaxsph.state import Config, Kind, Params, State, Status

CG_FAIL_FACTOR = 10.0  # flag CG_NOT_CONVERGED when the true residual exceeds this x cg_tol


class StepDiagnostics(eqx.Module):
    """Per-step scalars recorded in the time history.

    ``force_pressure`` and ``force_viscous`` are the pressure and viscous parts of the force
    of the fluid on the body ``Config.force_solid`` (zero when there is none).
    ``channel_flux_in``, ``channel_flux_out`` and ``channel_momentum`` are the terms of the
    channel's x-momentum balance (``channel_balance``; zero without ``balance_sections``).
    ``wake_volume_velocity`` and ``wake_volume`` are the per-bin sums of ``Config.wake_probe``
    (``diagnostics.line_sums``; length 0 without a probe), kept as [steps, bins] series.
    """

    PROFILES = ("wake_volume_velocity", "wake_volume")

    time: Float[Array, ""]
    kinetic_energy: Float[Array, ""]
    max_speed: Float[Array, ""]
    cg_residual: Float[Array, ""]
    density_error: Float[Array, ""]
    n_fluid: Array
    force_pressure: Float[Array, " 2"]
    force_viscous: Float[Array, " 2"]
    channel_flux_in: Float[Array, ""]
    channel_flux_out: Float[Array, ""]
    channel_momentum: Float[Array, ""]
    wake_volume_velocity: Float[Array, " b"]
    wake_volume: Float[Array, " b"]
    status: Array


def uses_correction(config: Config) -> bool:
    return config.gradient_model in ("corrected", "blend")


def particle_volume(config: Config, state: State, density, params: Params):
    """V = m / rho with the summation density for fluid and rho0 for walls and buffers."""
    rho = jnp.where(state.is_fluid, density, params.density)
    return state.mass / rho, rho


def correction_for(config: Config, pairs, volume):
    """The Oger correction matrices L_i where the gradient model uses them, else None."""
    return operators.correction_matrix(pairs, volume) if uses_correction(config) else None


def wall_pairs(config: Config, state: State, pairs):
    """(wall-neighbour mask, no-slip factor beta_ij, owning solid of each neighbour) per pair.

    Each wall particle belongs to the solid it lies deepest in; beta follows that solid's
    wall-velocity model with distances to that solid's surface (Morris et al. 1997).
    """
    sdfs = [solid.sdf(state.position) for solid in config.solids]
    owner = pairs.gather(boundaries.solid_owner(config.solids, sdfs))
    beta = jnp.zeros(pairs.mask.shape, dtype=state.position.dtype)
    for k, solid in enumerate(config.solids):
        model = solid.model or config.wall_velocity_model
        b_k = boundaries.no_slip_factor(model, -sdfs[k], pairs.gather(sdfs[k]), config.dx)
        beta = jnp.where(owner == k, b_k, beta)
    return pairs.gather(state.is_wall), beta, owner


def velocity_laplacian_terms(state: State, pairs, lap_coeff, walls):
    """c_ij (u_i - u_j) per pair, the terms of <lap u>_i; wall pairs through the no-slip
    model: u_i - u_j is replaced by beta_ij (u_i - u_w) (Morris et al. 1997)."""
    u = state.velocity
    du = u[:, None, :] - pairs.gather(u)
    if walls is not None:
        wall_j, beta, _ = walls
        du = jnp.where(wall_j[..., None], beta[..., None] * du, du)
    return lap_coeff[..., None] * du


def body_reference_pressure(state: State, pairs, pressure, body_j):
    """Mean pressure of a body's particles over the fluid-body pairs (their pressure is
    extrapolated from the fluid): the constant subtracted before the momentum exchange.

    A constant pressure exerts no net force on a closed body, but the discrete exchange sum over
    disordered particles does not vanish for it: measured at Re 100, D/dx 6, t = 30-31, 0.03-0.27
    in Cd and up to 0.11 in Cl per unit of pressure offset. Measured from p minus this mean, the
    force does not depend on the level of the PPE's pressure.
    """
    sel = body_j & state.is_fluid[:, None]
    total = jnp.sum(jnp.where(sel, pairs.gather(pressure), 0.0))
    return total / jnp.maximum(jnp.sum(sel), 1)


@jax.named_scope("diagnostics")
def body_force(state: State, terms, body_j):
    """Force on a body: minus the sum over fluid i of m_i times its acceleration terms from the
    body's particles (Newton's third law for pair forces)."""
    per_particle = jnp.sum(jnp.where(body_j[..., None], terms, 0.0), axis=1)
    return -jnp.sum(jnp.where(state.is_fluid[:, None], state.mass[:, None] * per_particle, 0), 0)


@jax.named_scope("shifting")
def shift_particles(
    config: Config,
    state: State,
    pairs,
    params: Params,
    volume,
    correction,
    lap_terms,
    velocity,
    pressure,
):
    """Xu et al. (2009) shifting of the fluid particles at x^{n+1/2}, after the corrector, with
    the Taylor transfer of u^{n+1} and p^{n+1} to the shifted positions; no shift carries a
    particle across a solid's surface (``shifting.stop_at_surfaces``). The step's pairs,
    volumes and correction matrices are those of x^{n+1/2}, so the shift needs no pair
    geometry of its own. Returns (shifted positions, velocity, pressure).

    The second-order transfer takes its Hessian from the predictor's Laplacian pair terms of
    u^n (one step old: an O(dt) change of an O(|dr|^2) term)."""
    fluid = state.is_fluid
    if correction is None:  # gradient models without it still transfer with it
        correction = operators.correction_matrix(pairs, volume)
    speed2 = jnp.max(jnp.where(fluid, jnp.sum(velocity**2, -1), 0.0))
    # double where: d sqrt(x)/dx is infinite at x = 0 (a fluid at rest, e.g. the cylinder's start)
    speed = jnp.where(speed2 > 0, jnp.sqrt(jnp.where(speed2 > 0, speed2, 1.0)), 0.0)
    shift = shifting.shifting_displacement(
        pairs,
        fluid,
        speed,
        params.dt,
        params.shift_coefficient,
        config.dx,
        taper_radius=config.cutoff if config.shifting_taper else None,
    )
    for solid in config.solids:
        normal = -jax.vmap(jax.grad(solid.sdf))(state.position)
        shift = shifting.stop_at_surfaces(shift, -solid.sdf(state.position), normal)
    shifted_u, shifted_p = shifting.taylor_correct(
        pairs, correction, volume, shift, velocity, pressure
    )
    if config.shifting_order == 2:
        shifted_u = shifted_u + shifting.second_order_transfer(pairs, lap_terms, shift)
    return (
        state.position + shift,
        jnp.where(fluid[:, None], shifted_u, velocity),
        jnp.where(fluid, shifted_p, pressure),
    )


def pressure_rows(config: Config, state: State, nbrs) -> dict:
    """The PPE's Dirichlet rows (the outflow buffer at p = 0, if any) and, for the multigrid
    preconditioner, the cell grid: the ``fixed`` and ``grid`` of ``pressure.solve_pressure``."""
    fixed = state.kind == Kind.OUTFLOW if config.buffers is not None else None
    grid = (
        multigrid.Grid(config.cells_per_axis, config.periodic, nbrs.cell, nbrs.block)
        if config.preconditioner == "multigrid"
        else None
    )
    return {"fixed": fixed, "grid": grid}


def make_step(config: Config):
    """Build the ISPH step for a static configuration."""
    buffers = config.buffers

    def step(state: State, params: Params) -> tuple[State, StepDiagnostics]:
        fluid, active, moving = state.is_fluid, state.active, state.moving
        dt = params.dt
        if buffers is not None:
            state = eqx.tree_at(lambda s: s.velocity, state, buffer_velocity(config, state, params))
        if config.rotation_pulse is not None:
            velocity = pulse_velocity(config, state, state.time + 0.5 * dt)
            state = eqx.tree_at(lambda s: s.velocity, state, velocity)
        # 0. drift to the mid-step positions x^{n+1/2} = x^n + dt/2 u^n
        x_half = jnp.where(
            moving[:, None], state.position + 0.5 * dt * state.velocity, state.position
        )
        state = eqx.tree_at(lambda s: s.position, state, wrap_periodic(config, x_half))
        nbrs = find_neighbors(config, state.position, active)
        pairs = operators.pair_geometry(config, state.position, nbrs)
        if config.free_slip_solids:
            state = eqx.tree_at(lambda s: s.velocity, state, free_slip_walls(config, state, pairs))

        rho = operators.summation_density(config, pairs, state.mass, active)
        volume, rho_model = particle_volume(config, state, rho, params)
        correction = correction_for(config, pairs, volume)
        lap_coeff = operators.laplacian_coefficients(config, pairs, volume)
        walls = wall_pairs(config, state, pairs) if config.has_walls else None

        # 1. predictor
        lap_terms = velocity_laplacian_terms(state, pairs, lap_coeff, walls)
        visc_terms = params.viscosity * lap_terms
        accel = jnp.sum(visc_terms, axis=1)
        if config.body_force:
            accel = accel + params.body_force[None, :]
        u_star = state.velocity + dt * accel
        u_star = jnp.where(fluid[:, None], u_star, state.velocity)

        # 2. pressure Poisson equation (seed Eq. 1)
        # u^{n+1} must be divergence-free at x^{n+1}, half a drift beyond x^{n+1/2}: moving
        # the points by dt/2 u changes the divergence by -dt/2 tr(grad u grad u)
        jac = operators.difference_gradient(pairs, state.velocity, volume, correction)
        div = operators.divergence(pairs, u_star, volume, correction)
        strain = jnp.einsum("nab,nba->n", jac, jac)
        source = (
            params.density / dt * div
            - 0.5 * params.density * strain
            + params.alpha * (params.density - rho) / dt**2
        )
        p, residual = pressure.solve_pressure(
            pairs,
            lap_coeff,
            volume,
            source,
            unknown=fluid,
            x0=state.pressure,
            tol=config.cg_tol,
            maxiter=config.cg_maxiter,
            **pressure_rows(config, state, nbrs),
        )
        # walls and the inflow buffer take the pressure extrapolated from the fluid (Neumann)
        neumann = state.is_wall if buffers is None else state.is_wall | (state.kind == Kind.INFLOW)
        if config.has_walls or buffers is not None:
            force = params.body_force if config.body_force else None
            p = boundaries.extrapolate_wall_pressure(pairs, p, rho_model, fluid, neumann, force)

        # 3. corrector; 4. drift x^{n+1} = x^{n+1/2} + dt/2 u^{n+1}
        a_p = operators.pressure_acceleration(
            config, pairs, p, rho_model, state.mass, correction, params.gradient_blend
        )
        u_new = jnp.where(fluid[:, None], u_star + dt * a_p, state.velocity)
        # the forces below use p and the pairs at x^{n+1/2}; the state carries the transfer
        x_shifted, p_new = state.position, p
        if config.shifting:
            x_shifted, u_new, p_new = shift_particles(
                config, state, pairs, params, volume, correction, lap_terms, u_new, p
            )
        x_new = x_shifted + 0.5 * dt * u_new
        x_new = wrap_periodic(config, jnp.where(moving[:, None], x_new, state.position))

        zero2 = jnp.zeros(2, dtype=x_new.dtype)
        f_pressure, f_viscous = zero2, zero2
        if config.force_solid is not None:
            wall_j, _, owner = walls
            body_j = wall_j & (owner == config.force_solid)
            # momentum exchange with the body: the antisymmetric sum-model pair force, whose
            # continuum limit is the surface integral of p n whatever the gradient model,
            # evaluated with the pressure relative to the body's mean
            exchange = operators.sum_pressure_pair_terms(
                pairs, p - body_reference_pressure(state, pairs, p, body_j), rho_model, state.mass
            )
            f_pressure = body_force(state, exchange, body_j)
            f_viscous = body_force(state, visc_terms, body_j)

        density_error = jnp.max(jnp.where(fluid, jnp.abs(rho / params.density - 1.0), 0.0))
        new = State(
            position=x_new,
            velocity=u_new,
            pressure=p_new,
            density=rho,
            mass=state.mass,
            kind=state.kind,
            time=state.time + dt,
            step=state.step + 1,
            status=state.status
            | nbrs.status
            | health_bits(config, state, x_new, u_new, residual, density_error),
        )
        if buffers is not None:
            new = buffer_transitions(buffers, new, params)
        balance = (
            channel_balance(config, new, params)
            if buffers is not None and buffers.balance_sections is not None
            else (jnp.zeros((), dtype=x_new.dtype),) * 3
        )
        wake = (
            diagnostics.line_sums(
                config.wake_probe,
                new.position,
                new.velocity[:, 0],
                new.mass / new.density,
                new.is_fluid,
            )
            if config.wake_probe is not None
            else (jnp.zeros(0, dtype=x_new.dtype),) * 2
        )
        speed2 = jnp.sum(u_new**2, axis=-1)
        diag = StepDiagnostics(
            time=new.time,
            kinetic_energy=0.5 * jnp.sum(jnp.where(fluid, state.mass * speed2, 0.0)),
            max_speed=jnp.sqrt(jnp.max(jnp.where(fluid, speed2, 0.0))),
            cg_residual=residual,
            density_error=density_error,
            n_fluid=jnp.sum(new.is_fluid).astype(jnp.int32),
            force_pressure=f_pressure,
            force_viscous=f_viscous,
            channel_flux_in=balance[0],
            channel_flux_out=balance[1],
            channel_momentum=balance[2],
            wake_volume_velocity=wake[0],
            wake_volume=wake[1],
            status=new.status,
        )
        return new, diag

    return step


@jax.named_scope("boundaries")
def free_slip_walls(config: Config, state: State, pairs):
    """Velocities with the particles of free-slip solids moving tangentially with the fluid
    around them (``boundaries.free_slip_velocity``; normal from the gradient of the solid's
    signed distance)."""
    sdfs = [solid.sdf(state.position) for solid in config.solids]
    owner = boundaries.solid_owner(config.solids, sdfs)
    velocity = state.velocity
    for k in config.free_slip_solids:
        normal = jax.vmap(jax.grad(config.solids[k].sdf))(state.position)
        u_wall, has_fluid = boundaries.free_slip_velocity(
            pairs, state.velocity, state.is_fluid, normal
        )
        own = state.is_wall & (owner == k) & has_fluid
        velocity = jnp.where(own[:, None], u_wall, velocity)
    return velocity


@jax.named_scope("boundaries")
def pulse_velocity(config: Config, state: State, t):
    """Velocities with the wall particles of ``config.rotation_pulse``'s solid in its rigid
    rotation at time t (the mid-step time; zero outside the pulse)."""
    pulse = config.rotation_pulse
    sdfs = [solid.sdf(state.position) for solid in config.solids]
    own = state.is_wall & (boundaries.solid_owner(config.solids, sdfs) == pulse.solid)
    return jnp.where(own[:, None], pulse.velocity(state.position, t), state.velocity)


@jax.named_scope("boundaries")
def buffer_velocity(config: Config, state: State, params: Params):
    """Velocities of buffer particles at the start of a step.

    Inflow: the prescribed profile. Outflow: zero-gradient in x, row by row, parallel to the
    axis: each outflow particle moves with (max(<u_x>, 0), 0), <u_x> the mean of the fluid in
    its row (height dx) of the strip one kernel support upstream of ``outflow_start`` (a row
    without fluid keeps its velocity). Velocities frozen at crossing, the alternative, let the
    slow particles of a wake be overtaken inside the buffer and pile up until the cell list
    overflows (measured: every Re >= 70 run at D/dx 6 stopped so at t ~ 25-29 D/U). The row
    mean of u_y was tried too: rows moving towards each other piled up in one cell (pseudo
    no-slip, Re 80, D/dx 6: 13 outflow particles at t = 28); with u_y = 0 the run ends healthy.
    """
    buffers = config.buffers
    kind, x, y, t = state.kind, state.position[:, 0], state.position[:, 1], state.time
    u_in = buffers.inflow_velocity(y, t, params.inflow_speed)
    u = jnp.where((kind == Kind.INFLOW)[:, None], u_in, state.velocity)

    n_rows = max(1, round((buffers.y_upper - buffers.y_lower) / config.dx))
    row = jnp.clip(jnp.floor((y - buffers.y_lower) / config.dx), 0, n_rows - 1).astype(jnp.int32)
    strip = (
        (kind == Kind.FLUID)
        & (x >= buffers.outflow_start - config.cutoff)
        & (x < buffers.outflow_start)
    )
    weight = strip.astype(u.dtype)
    count = jax.ops.segment_sum(weight, row, num_segments=n_rows)
    total = jax.ops.segment_sum(weight[:, None] * state.velocity, row, num_segments=n_rows)
    mean = total / jnp.maximum(count, 1.0)[:, None]
    mean = jnp.stack([jnp.maximum(mean[:, 0], 0.0), jnp.zeros_like(mean[:, 1])], axis=1)
    filled = count[row] > 0
    outflow = (kind == Kind.OUTFLOW) & filled
    return jnp.where(outflow[:, None], mean[row], u)


@jax.named_scope("boundaries")
def buffer_transitions(buffers, state: State, params: Params) -> State:
    """Kind changes at the channel buffers, with slot recycling (fixed capacity).

    Outflow particles past ``outflow_end`` free their slot; fluid past ``outflow_start``
    becomes outflow (reference pressure 0 from now on, velocity from ``buffer_velocity``); inflow
    particles past ``inflow_end`` become fluid, and each spawns a replacement one buffer length
    upstream in a free slot (the i-th crossing particle takes the i-th free slot, so no slot is
    booked twice). Too few free slots sets ``CAPACITY_OVERFLOW``. Inflow velocities are set to
    the profile at the new time.
    """
    x, kind = state.position, state.kind
    n = kind.shape[0]
    freed = (kind == Kind.OUTFLOW) & (x[:, 0] >= buffers.outflow_end)
    leaving = (kind == Kind.FLUID) & (x[:, 0] >= buffers.outflow_start)
    crossing = (kind == Kind.INFLOW) & (x[:, 0] >= buffers.inflow_end)
    kind = jnp.where(freed, Kind.INACTIVE, kind)
    kind = jnp.where(leaving, Kind.OUTFLOW, kind)
    kind = jnp.where(crossing, Kind.FLUID, kind)

    free = kind == Kind.INACTIVE
    n_cross = jnp.sum(crossing)
    source = jnp.nonzero(crossing, size=n, fill_value=0)[0]
    free_rank = jnp.cumsum(free) - 1
    take = free & (free_rank < n_cross)
    src = source[jnp.clip(free_rank, 0, n - 1)]
    length = buffers.inflow_end - buffers.inflow_start
    spawn_x = x[src] - jnp.asarray([length, 0.0], dtype=x.dtype)[None, :]
    x = jnp.where(take[:, None], spawn_x, x)  # freed slots stay put: inactive is masked out
    kind = jnp.where(take, Kind.INFLOW, kind)
    pressure = jnp.where(take, state.pressure[src], jnp.where(freed | leaving, 0.0, state.pressure))
    inflow = kind == Kind.INFLOW
    u_in = buffers.inflow_velocity(x[:, 1], state.time, params.inflow_speed)
    velocity = jnp.where(inflow[:, None], u_in, jnp.where(freed[:, None], 0.0, state.velocity))
    overflow = n_cross > jnp.sum(free)
    status = state.status | jnp.where(overflow, Status.CAPACITY_OVERFLOW, 0).astype(jnp.int32)
    return State(
        position=x,
        velocity=velocity,
        pressure=pressure,
        density=state.density,
        mass=state.mass,
        kind=kind.astype(jnp.int32),
        time=state.time,
        step=state.step,
        status=status,
    )


@jax.named_scope("diagnostics")
def channel_balance(config: Config, state: State, params: Params):
    """Terms of the channel's x-momentum balance between the sections x_1 < x_2.

    Returns (J_1, J_2, M): the momentum flux ``J = int (p + rho0 u_x^2) dy`` through each section
    (the volume-weighted mean over the fluid within dx of it, times the channel width) and the
    x-momentum ``M = sum m u_x`` of the fluid between them. Control-volume balance: the x-force
    of the fluid on everything between the sections is ``F = J_1 - J_2 - dM/dt``; free-slip or
    periodic sides carry no x-force, viscous normal stresses at the sections are neglected.
    Checks the momentum-exchange force on a body against what the channel loses.
    """
    buffers = config.buffers
    fluid, x = state.is_fluid, state.position[:, 0]
    volume = state.mass / state.density
    flux_density = state.pressure + params.density * state.velocity[:, 0] ** 2
    width = buffers.y_upper - buffers.y_lower
    fluxes = []
    for x_s in buffers.balance_sections:
        near = fluid & (jnp.abs(x - x_s) < config.dx)
        weight = jnp.where(near, volume, 0.0)
        mean = jnp.sum(weight * flux_density) / jnp.maximum(jnp.sum(weight), 1e-30)
        fluxes.append(width * mean)
    x_1, x_2 = buffers.balance_sections
    between = fluid & (x > x_1) & (x < x_2)
    momentum = jnp.sum(jnp.where(between, state.mass * state.velocity[:, 0], 0.0))
    return fluxes[0], fluxes[1], momentum


def skipped_diagnostics(config: Config, state: State) -> StepDiagnostics:
    """Diagnostics of a step that was not taken (stopped run or past ``stop_at``)."""
    zero = jnp.zeros((), dtype=state.time.dtype)
    bins = jnp.zeros(0 if config.wake_probe is None else config.wake_probe.n_bins, zero.dtype)
    return StepDiagnostics(
        time=state.time,
        kinetic_energy=zero,
        max_speed=zero,
        cg_residual=zero,
        density_error=zero,
        n_fluid=jnp.sum(state.is_fluid).astype(jnp.int32),
        force_pressure=jnp.zeros(2, dtype=state.time.dtype),
        force_viscous=jnp.zeros(2, dtype=state.time.dtype),
        channel_flux_in=zero,
        channel_flux_out=zero,
        channel_momentum=zero,
        wake_volume_velocity=bins,
        wake_volume=bins,
        status=state.status,
    )


ESCAPE_DEPTH = 0.5  # dx: how deep inside a solid a fluid particle may sit before it escaped


def escaped(config: Config, x: Array, fluid: Array):
    """Where fluid particles have left the fluid region: (beyond [n, 2], the bounded axes on
    which x lies outside the box; inside [n, S], deeper than ``ESCAPE_DEPTH`` dx in solid s;
    depth [n, S] in dx, the solids' signed distances, positive inside; S = 0 without walls).
    jax.numpy throughout: the step's health check and the driver's diagnosis share it."""
    bounded = jnp.asarray([[not p for p in config.periodic]])
    lower, upper = (jnp.asarray([bound], x.dtype) for bound in (config.lower, config.upper))
    beyond = fluid[:, None] & bounded & ((x < lower) | (x > upper))
    sdfs = [s.sdf(x) for s in (config.solids if config.has_walls else ())]
    sdf = jnp.stack(sdfs, axis=1) if sdfs else jnp.zeros((x.shape[0], 0), x.dtype)
    return beyond, fluid[:, None] & (sdf > ESCAPE_DEPTH * config.dx), sdf / config.dx


@jax.named_scope("diagnostics")
def health_bits(config: Config, state: State, x_new, u_new, residual, density_error) -> Array:
    """Status bits for non-finite values, escaped particles (``escaped``), an unconverged PPE
    and (when ``config.max_density_error`` > 0) a density error above it."""
    fluid = state.is_fluid
    finite = jnp.all(jnp.where(fluid[:, None], jnp.isfinite(x_new) & jnp.isfinite(u_new), True))
    beyond, inside, _ = escaped(config, x_new, fluid)
    outside = jnp.any(beyond) | jnp.any(inside)
    cg_failed = ~(residual <= CG_FAIL_FACTOR * config.cg_tol)  # NaN residual counts as failed
    bits = (
        jnp.where(finite, 0, Status.NONFINITE)
        | jnp.where(outside, Status.OUT_OF_DOMAIN, 0)
        | jnp.where(cg_failed, Status.CG_NOT_CONVERGED, 0)
    )
    if config.max_density_error > 0:
        too_far = density_error > config.max_density_error
        bits = bits | jnp.where(too_far, Status.DENSITY_ERROR, 0)
    return bits.astype(jnp.int32)


def rollout(
    config: Config,
    state: State,
    params: Params,
    n_steps: int,
    *,
    stop_at: Array | int | None = None,
    checkpoint: bool = False,
    throw: bool = False,
) -> tuple[State, StepDiagnostics, Array]:
    """Advance up to ``n_steps`` steps with ``lax.scan``.

    A step is taken only while ``state.status == 0`` and ``state.step < stop_at``; otherwise
    the state is carried unchanged (``lax.cond``: nothing is computed for skipped steps, except
    under ``vmap`` where both branches run). So a run that fails keeps its failing state, and a
    fixed chunk length can end exactly on the requested step.

    Args:
        config: static configuration.
        state, params: initial state and parameters.
        n_steps: scan length (static).
        stop_at: absolute step index at which to stop (default: no limit).
        checkpoint: recompute each step in reverse mode (``jax.checkpoint``): O(1) memory per
            step instead of every intermediate (the step's input and its PPE solution).
        throw: raise (``eqx.error_if``, works under jit) if the final status is non-zero.
            Sweeps use ``throw=False`` and read ``status`` per member.

    Returns:
        (final state, stacked per-step diagnostics, per-step flag "step was taken").
    """
    step = make_step(config)
    if checkpoint:
        step = jax.checkpoint(step, policy=pressure.keep_solutions)
    limit = jnp.iinfo(jnp.int32).max if stop_at is None else stop_at

    def body(s, _):
        take = (s.status == 0) & (s.step < limit)
        new, diag = jax.lax.cond(
            take, lambda st: step(st, params), lambda st: (st, skipped_diagnostics(config, st)), s
        )
        return new, (diag, take)

    final, (diags, taken) = jax.lax.scan(body, state, None, length=n_steps)
    if throw:
        final = eqx.error_if(final, final.status != 0, "jaxsph: the run stopped unhealthy")
    return final, diags, taken


def rollout_checkpointed(
    config: Config,
    state: State,
    params: Params,
    n_steps: int,
    *,
    segment: int | None = None,
    keep_solutions: bool = True,
) -> tuple[State, StepDiagnostics, Array]:
    """``rollout`` with two-level checkpointing for reverse mode.

    The run is a scan over ``ceil(n_steps / segment)`` segments; each segment is a
    ``jax.checkpoint``-ed scan of ``segment`` per-step-checkpointed steps. Reverse mode keeps
    one state per segment boundary plus, while one segment is replayed, one state per step of
    it: about ``n_steps / segment + segment`` states (``2 sqrt(n_steps)`` at the default
    ``segment = ceil(sqrt(n_steps))``) instead of every intermediate of every step, for about
    one extra forward pass of compute. With ``keep_solutions`` the segments also keep every
    step's PPE solution (``pressure.keep_solutions``: one [N] array per step), so that the
    replay solves no PPE; without it the memory is O(sqrt(n_steps)). Steps past ``n_steps`` in
    the last segment are skipped (``taken`` is False there), so the result equals
    ``rollout(..., n_steps)``.
    """
    segment = segment or max(1, math.isqrt(n_steps - 1) + 1)
    n_segments = -(-n_steps // segment)
    stop = state.step + n_steps
    policy = pressure.keep_solutions if keep_solutions else None

    @functools.partial(jax.checkpoint, policy=policy)
    def run_segment(s, p):
        return rollout(config, s, p, segment, stop_at=stop, checkpoint=True)

    def body(s, _):
        s, diags, taken = run_segment(s, params)
        return s, (diags, taken)

    final, (diags, taken) = jax.lax.scan(body, state, None, length=n_segments)

    def flatten(x):
        return x.reshape((x.shape[0] * x.shape[1], *x.shape[2:]))[:n_steps]  # -1: not if size 0

    return final, jax.tree_util.tree_map(flatten, diags), flatten(taken)


def vorticity(config: Config, state: State, params: Params) -> Float[Array, " n"]:
    """omega = dv/dx - du/dy at every particle from the corrected difference gradient of u
    (seed Eqs. 3+4 applied to velocity; wall particles carry their wall velocity)."""
    nbrs = find_neighbors(config, state.position, state.active)
    pairs = operators.pair_geometry(config, state.position, nbrs)
    rho = operators.summation_density(config, pairs, state.mass, state.active)
    volume, _ = particle_volume(config, state, rho, params)
    correction = operators.correction_matrix(pairs, volume)
    jac = operators.difference_gradient(pairs, state.velocity, volume, correction)  # d u_c/d x_a
    return jnp.where(state.active, jac[:, 1, 0] - jac[:, 0, 1], 0.0)
