"""Cylinder in a circulating channel: buffers, slot recycling, forces (fast CPU checks)."""

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxsph import (
    boundaries,
    diagnostics,
    driver,
    health,
    integrate,
    operators,
    scenes,
    shifting,
)
from jaxsph.boundaries import ChannelBuffers, Disk, buffer_transitions, buffer_velocity
from jaxsph.integrate import rollout
from jaxsph.neighbors import find_neighbors, sort_by_cell
from jaxsph.state import Kind, Params, State, Status

SMALL = {"resolution": 6, "upstream": 2.0, "downstream": 3.0, "width": 4.0, "re": 5.0}


@pytest.fixture(scope="module")
def small():
    return scenes.build("cylinder", {**SMALL, "t_end": 3.0, "ramp_time": 0.5})


# one compiled program per (config, step count), shared by the tests that call it
_ROLLOUT = jax.jit(rollout, static_argnums=(0, 3))


def run_steps(scene, params, n, state=None):
    return _ROLLOUT(scene.config, scene.state if state is None else state, params, n)


def test_force_on_cylinder_in_still_fluid_is_zero(small):
    still = eqx.tree_at(lambda p: p.inflow_speed, small.params, 0 * small.params.inflow_speed)
    final, diags, _ = run_steps(small, still, 5)
    assert int(final.status) == 0
    force = np.abs(np.asarray(diags.force_pressure)) + np.abs(np.asarray(diags.force_viscous))
    assert force.max() < 1e-10
    assert float(jnp.max(jnp.abs(final.velocity))) < 1e-10


@pytest.fixture(scope="module")
def small_rollout(small):
    """The whole small run as one ``rollout`` (slots keep their identity: no relabelling)."""
    return run_steps(small, small.params, small.n_steps)


def test_circulating_channel_keeps_its_budget_and_books_no_slot_twice(small, small_rollout):
    final, diags, _ = small_rollout
    n0 = int(np.sum(np.asarray(small.state.kind) == Kind.FLUID))
    n_fluid = np.asarray(diags.n_fluid)
    print(f"fluid particles: initial {n0}, min {n_fluid.min()}, max {n_fluid.max()}")
    # n_fluid - n0 is the inflow's arrivals minus the outflow's departures. Uniform inflow
    # brings whole lattice columns across the inflow edge at once (+1 column in one step); the
    # departures follow the mean flux but still leave in partial columns where the lattice
    # reaches the outflow edge intact, so in a step with an arrival the count can lie up to
    # half a column above it: 1.5 columns bound the deviation (measured: -8 to +24, one column
    # 24). Particles lost or counted twice would accumulate instead: once the inflow
    # is up to speed (t > 1) the mean deviation is the same in the middle and the last third
    # of the run, to within a quarter column (measured 3.6; the thirds' centres are six
    # columns' passage apart, so losing two particles per column would shift it by 12).
    column = round(SMALL["width"] * SMALL["resolution"])
    assert np.all(np.abs(n_fluid - n0) <= 1.5 * column)
    thirds = np.array_split(n_fluid - n0, 3)
    assert abs(thirds[2].mean() - thirds[1].mean()) <= 0.25 * column
    kind = np.asarray(final.kind)
    # the inflow buffer stays full: every crossing spawned exactly one replacement
    assert np.sum(kind == Kind.INFLOW) == np.sum(np.asarray(small.state.kind) == Kind.INFLOW)
    # particles flowed through: slots were freed and reused
    x0 = np.asarray(small.state.position)
    moved_in = (kind == Kind.INFLOW) & (np.abs(np.asarray(final.position)[:, 0] - x0[:, 0]) > 1)
    assert moved_in.any()
    # no two live particles share a place (a double-booked slot would)
    active = kind != Kind.INACTIVE
    x = np.asarray(final.position)[active]
    d = np.linalg.norm(x[:, None, :] - x[None, :, :], axis=-1) + np.eye(len(x))
    assert d.min() > 0.2 * small.config.dx
    assert int(final.status) == 0


def test_relabelling_the_slots_changes_no_physics(small, small_rollout):
    """``jaxsph.run`` sorts the slots by cell before every chunk (``sort_by_cell``). From a
    late state of the recycling channel (freed and reused slots), steps from the sorted state
    give the same particles as steps from the stored one, up to round-off; a whole driver run
    gives the same forces as one unsorted rollout until round-off has grown (it doubles about
    every 3 steps here; buffer crossings then come a step apart)."""
    late, diags, _ = small_rollout

    def particles(state):  # the live particles as rows, in a slot-independent order
        kind = np.asarray(state.kind)
        rows = np.column_stack(
            [np.asarray(state.position), np.asarray(state.velocity), np.asarray(state.pressure)]
        )[kind != Kind.INACTIVE]
        return rows[np.lexsort(np.round(rows[:, :2], 6).T)]

    sorted_late = sort_by_cell(small.config, late)
    assert not np.array_equal(np.asarray(sorted_late.kind), np.asarray(late.kind))
    stored, _, _ = run_steps(small, small.params, 5, late)
    relabelled, _, _ = run_steps(small, small.params, 5, sorted_late)
    np.testing.assert_allclose(particles(relabelled), particles(stored), rtol=0, atol=1e-11)

    history = driver.simulate(small).history
    np.testing.assert_array_equal(history["n_fluid"][:60], np.asarray(diags.n_fluid)[:60])
    force = np.asarray(diags.force_pressure) + np.asarray(diags.force_viscous)
    total = history["force_pressure_x"] + history["force_viscous_x"]
    np.testing.assert_allclose(total[:60], force[:60, 0], rtol=1e-9)
    np.testing.assert_allclose(total.mean(), force[:, 0].mean(), rtol=1e-3)


def test_buffer_transitions_recycle_each_free_slot_once():
    buffers = ChannelBuffers(
        inflow_start=-1.0,
        inflow_end=0.0,
        outflow_start=5.0,
        outflow_end=6.0,
        y_lower=0.0,
        y_upper=1.0,
    )
    kinds = [
        Kind.INFLOW,
        Kind.INFLOW,
        Kind.INFLOW,
        Kind.OUTFLOW,
        Kind.INACTIVE,
        Kind.FLUID,
        Kind.OUTFLOW,
    ]
    x = [[0.1, 0.2], [-0.5, 0.3], [0.2, 0.7], [6.5, 0.5], [0.0, 0.0], [5.2, 0.1], [5.5, 0.4]]
    n = len(kinds)
    state = State(
        position=jnp.asarray(x),
        velocity=jnp.zeros((n, 2)),
        pressure=jnp.arange(n) * 1.0,
        density=jnp.ones(n),
        mass=jnp.ones(n),
        kind=jnp.asarray(kinds, dtype=jnp.int32),
        time=jnp.asarray(1.0),
        step=jnp.asarray(0),
        status=jnp.asarray(0),
    )
    params = Params.create(viscosity=0.1, dt=0.01, inflow_speed=1.0)
    out = buffer_transitions(buffers, state, params)
    kind = np.asarray(out.kind)
    # particles 0 and 2 crossed into the fluid; slots 3 (freed outflow) and 4 (inactive) take
    # their replacements, one buffer length upstream, in order
    assert kind.tolist() == [
        Kind.FLUID,
        Kind.INFLOW,
        Kind.FLUID,
        Kind.INFLOW,
        Kind.INFLOW,
        Kind.OUTFLOW,
        Kind.OUTFLOW,
    ]
    np.testing.assert_allclose(out.position[3], [-0.9, 0.2])
    np.testing.assert_allclose(out.position[4], [-0.8, 0.7])
    np.testing.assert_allclose(out.velocity[3], [1.0, 0.0])
    # fluid entering the outflow buffer takes the reference pressure (the PPE's Dirichlet 0)
    assert float(out.pressure[5]) == 0.0
    assert int(out.status) == 0
    # three crossings but only two free slots: capacity overflow is reported
    crowded = eqx.tree_at(lambda s: s.position, state, state.position.at[1, 0].set(0.05))
    assert int(buffer_transitions(buffers, crowded, params).status) & Status.CAPACITY_OVERFLOW


def test_rotation_pulse_spins_the_wall_rigidly_and_lifts_the_cylinder_by_magnus(
    small, small_rollout
):
    """kick = 1 over t = 0.5-1.5: the cylinder's wall particles turn rigidly (tangential,
    |u| = Omega r, Omega = kick / R at mid-pulse), nothing else is touched; a counter-clockwise
    spin in flow along +x lifts the body downwards (Magnus: the flow above is slowed), where
    the symmetric run has no lift; after the pulse the wall is at rest again."""
    kicked = scenes.build(
        "cylinder", {**SMALL, "t_end": 3.0, "ramp_time": 0.5, "kick": 1.0, "kick_duration": 1.0}
    )
    pulse = kicked.config.rotation_pulse
    state = small_rollout[0]
    solids = boundaries.solid_geometry(kicked.config.solids, state.position)
    u = boundaries.pulse_velocity(kicked.config, state, jnp.asarray(1.0), solids)
    rel = np.asarray(state.position) - np.asarray(pulse.center)
    r = np.linalg.norm(rel, axis=1)
    body = np.asarray(state.kind == Kind.WALL) & (r < pulse.radius)
    u_body = np.asarray(u)[body]
    np.testing.assert_allclose(np.sum(u_body * rel[body], axis=1), 0.0, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(u_body, axis=1), r[body] / pulse.radius, rtol=1e-12)
    assert np.array_equal(np.asarray(u)[~body], np.asarray(state.velocity)[~body])
    assert np.all(
        np.asarray(boundaries.pulse_velocity(kicked.config, state, jnp.asarray(1.6), solids))[body]
        == 0
    )

    n = round(1.5 / float(kicked.params.dt))
    final, diags, _ = run_steps(kicked, kicked.params, n)
    assert int(final.status) == 0
    t = np.asarray(diags.time)
    during = (t > 0.75) & (t < 1.5)
    lift = np.asarray(diags.force_pressure)[:, 1] + np.asarray(diags.force_viscous)[:, 1]
    plain = (
        np.asarray(small_rollout[1].force_pressure)[:n, 1]
        + np.asarray(small_rollout[1].force_viscous)[:n, 1]
    )
    print(
        f"mean lift over the pulse: kicked {lift[during].mean():.4f},"
        f" plain {plain[during].mean():.4f}"
    )
    assert lift[during].mean() < -10 * abs(plain[during].mean())
    assert lift[during].mean() < 0


def test_low_reynolds_flow_is_steady_and_symmetric():
    scene = scenes.build("cylinder", {**SMALL, "t_end": 6.0, "ramp_time": 1.0})
    m = driver.simulate(scene).summary["metrics"]
    print("cylinder Re 5, D/dx 6:", {k: m[k] for k in ("cd_mean", "cl_mean", "cl_amplitude")})
    assert m["regime"] == "steady"
    assert abs(m["cl_mean"]) < 0.01 * m["cd_mean"]
    assert m["cd_mean"] > 0
    # what the channel loses between its sections is the force on the body (measured +5.8 %;
    # leaving out the viscous force would be off by 30 %)
    assert abs(m["cd_channel_balance"] - m["cd_mean"]) < 0.1 * m["cd_mean"]


def test_wake_length_is_the_zero_crossing_of_the_window_averaged_centreline(small):
    """Centreline u(x, t) = 1 - 3 exp(-s / b(t)) behind the rear, s = x - x_rear: the window
    average alternates b = 1 and b = 2 (mean u = 1 - 1.5 (e^{-s} + e^{-s/2}), zero where
    e^{-s/2} = (sqrt(1 + 8/3) - 1) / 2); an earlier b = 5 lies outside the window."""
    probe = small.config.wake_probe
    assert probe.x_start == pytest.approx(small.geometry["center"][0] + 0.5)
    s = np.asarray(probe.centres()) - probe.x_start
    time = np.arange(0.0, 20.25, 0.5)  # window t >= 10: ten b = 1 and ten b = 2 weights
    scale = np.where(time < 9.9, 5.0, np.where(np.arange(time.size) % 2, 1.0, 2.0))
    u = 1.0 - 3.0 * np.exp(-s[None, :] / scale[:, None])
    occupied = np.full_like(u, 0.02)
    history = {"wake_volume_velocity": occupied * u, "wake_volume": occupied}
    length = float(scenes.cylinder.wake_length(time, history, small.config, window=10.0))
    exact = -2.0 * np.log((np.sqrt(1.0 + 8.0 / 3.0) - 1.0) / 2.0)
    # linear interpolation between bins dx apart: error <= u'' dx^2 / 8 / u' ~ 0.01 D
    assert length == pytest.approx(exact, abs=0.02)
    assert abs(exact - 5.0 * np.log(3.0)) > 3.0  # the pre-window profile would differ


def test_channel_balance_integrates_the_momentum_flux_over_each_section(small):
    """J = int (p + rho u_x^2) dy for p = a + c y, u_x = U + e y on the initial lattice."""
    config, state, params = small.config, small.state, small.params
    y = state.position[:, 1]
    a, c, speed, e = 0.7, -0.3, 1.2, 0.1
    state = eqx.tree_at(
        lambda s: (s.pressure, s.velocity, s.density),
        state,
        (
            a + c * y,
            jnp.stack([speed + e * y, jnp.zeros_like(y)], axis=1),
            jnp.full_like(y, float(params.density)),
        ),
    )
    flux_in, flux_out, momentum = boundaries.channel_balance(config, state, params)
    h = SMALL["width"]
    rho = float(params.density)
    # exact integral; the lattice rows are the midpoint rule, exact up to rho e^2 dx^2 h / 12
    exact = a * h + c * h**2 / 2 + rho * (speed**2 * h + speed * e * h**2 + e**2 * h**3 / 3)
    for flux in (flux_in, flux_out):
        np.testing.assert_allclose(float(flux), exact, rtol=1e-3)
    x = np.asarray(state.position[:, 0])
    x_1, x_2 = config.buffers.balance_sections
    assert 0 < x_1 < small.geometry["center"][0] - 0.5 < small.geometry["center"][0] + 0.5 < x_2
    between = (np.asarray(state.kind) == Kind.FLUID) & (x > x_1) & (x < x_2)
    expected = np.sum((np.asarray(state.mass) * np.asarray(state.velocity[:, 0]))[between])
    np.testing.assert_allclose(float(momentum), expected, rtol=1e-12)


def test_outflow_moves_parallel_with_the_row_mean_of_the_fluid_upstream(small):
    """Outflow velocity (max(<u_x>_row, 0), 0), <u_x> over the fluid strip one support upstream."""
    config, state = small.config, small.state
    y = state.position[:, 1]
    row = jnp.floor(y / config.dx)
    # rows alternate between forward and backward flow, with a vertical component everywhere
    u_x = jnp.where(row % 2 == 0, 1.0 + y, -0.5)
    velocity = jnp.stack([u_x, 0.3 * jnp.ones_like(y)], axis=1)
    state = eqx.tree_at(lambda s: s.velocity, state, velocity)
    u = np.asarray(buffer_velocity(config, state, small.params))
    outflow = np.asarray(state.kind) == Kind.OUTFLOW
    rows = np.asarray(row)[outflow]
    # every particle of a forward row moves with its row's mean 1 + y (the lattice puts all
    # of a row at one height); backward rows are clamped to rest
    expected = np.where(rows % 2 == 0, 1.0 + (rows + 0.5) * config.dx, 0.0)
    np.testing.assert_allclose(u[outflow, 0], expected, rtol=1e-12)
    assert np.all(u[outflow, 1] == 0.0)


def test_a_particle_inside_the_body_or_beyond_the_box_stops_the_run_saying_where(small):
    """``health_bits`` flags a fluid particle more than dx / 2 inside a solid or beyond the
    box (not one just inside the surface), and the message names the solid and the depth."""
    config, state = small.config, small.state
    fluid = np.nonzero(np.asarray(state.kind) == Kind.FLUID)[0]
    disk = next(s for s in config.solids if isinstance(s, Disk))
    centre = np.asarray(disk.center)

    def bits(x):
        zero = jnp.zeros((), x.dtype)
        return int(health.health_bits(config, state, x, state.velocity, zero, zero))

    def moved(i, to):
        return state.position.at[i].set(jnp.asarray(to, state.position.dtype))

    def stopped(x):  # the state as the step that flagged it returns it
        escaped = jnp.asarray(Status.OUT_OF_DOMAIN, state.status.dtype)
        return eqx.tree_at(lambda s: (s.position, s.status), state, (x, escaped))

    assert bits(state.position) == 0
    # 0.4 dx inside the surface: within the tolerance; 0.6 dx: escaped
    shallow = centre + [disk.radius - 0.4 * config.dx, 0.0]
    assert bits(moved(fluid[0], shallow)) == 0
    deep = moved(fluid[0], centre + [disk.radius - 0.6 * config.dx, 0.0])
    assert bits(deep) == Status.OUT_OF_DOMAIN
    message = health.failure_message(
        config,
        stopped(deep),
        {"status": np.asarray([0, int(Status.OUT_OF_DOMAIN)]), "time": np.asarray([0.1, 0.2])},
    )
    assert "run stopped at step 2 (t = 0.2)" in message and "reduce the time step" in message
    assert health.stopped_at(message) == (2, 0.2) and health.stopped_at("ok") is None
    assert f"index {fluid[0]} (1 of 1)" in message and "0.6 dx inside solid" in message
    assert "Disk(" in message
    # beyond the box on the bounded x axis
    past = moved(fluid[1], [config.upper[0] + config.dx, float(state.position[fluid[1], 1])])
    assert bits(past) == Status.OUT_OF_DOMAIN
    message = health.failure_message(
        config,
        stopped(past),
        {"status": np.asarray([int(Status.OUT_OF_DOMAIN)]), "time": np.asarray([0.1])},
    )
    assert f"index {fluid[1]} (1 of 1)" in message and "beyond the box's x range" in message
    # the step checks the fluid before its buffer transitions, which may make the escaped
    # particle an outflow particle: the message still finds and names it
    relabelled = eqx.tree_at(
        lambda s: s.kind, stopped(past), state.kind.at[fluid[1]].set(Kind.OUTFLOW)
    )
    message = health.failure_message(
        config,
        relabelled,
        {"status": np.asarray([int(Status.OUT_OF_DOMAIN)]), "time": np.asarray([0.1])},
    )
    assert f"index {fluid[1]} (1 of 1, an outflow particle)" in message
    assert "beyond the box's x range" in message


def test_no_shift_carries_a_particle_across_a_surface(small):
    """One shift of the small cylinder's lattice flowing at U = 1 with a large coefficient
    (C = 1, most shifts at the 0.2 dx cap), with the body's wall particles less than 2 dx
    deep removed and the fluid's first layer moved to 0.1 dx from the surface, so that it has
    a void within one shift (as the particles packed against a D/dx 5 cylinder's stagnation
    point had between its wall particles): Xu's displacement alone carries particles across
    the surface into that void; the step's shift carries none across the surface of any
    solid and leaves every other shift as it was."""
    config = dataclasses.replace(small.config, shifting_order=1, shifting_model="xu")
    disk = next(s for s in config.solids if isinstance(s, Disk))
    x, fluid = small.state.position, small.state.is_fluid
    depth = disk.sdf(x)
    outer = small.state.is_wall & (depth < 2 * config.dx)
    # the fluid's first layer moved to 0.1 dx from the surface, within one shift of it
    centre = jnp.asarray(disk.center)[None, :]
    radial = x - centre
    radius = jnp.linalg.norm(radial, axis=1, keepdims=True)
    first = fluid & (depth > -config.dx)
    x = jnp.where(first[:, None], centre + radial / radius * (disk.radius + 0.1 * config.dx), x)
    state = eqx.tree_at(
        lambda s: (s.position, s.kind, s.velocity),
        small.state,
        (
            x,
            jnp.where(outer, Kind.INACTIVE, small.state.kind).astype(small.state.kind.dtype),
            jnp.where(fluid[:, None], jnp.asarray([1.0, 0.0]), 0.0),
        ),
    )
    params = eqx.tree_at(lambda p: p.shift_coefficient, small.params, jnp.asarray(1.0))

    @jax.jit
    def shifts(state, params):
        nbrs = find_neighbors(config, state.position, state.active)
        pairs = operators.pair_geometry(config, state.position, nbrs)
        rho = operators.summation_density(config, pairs, state.mass, state.active)
        volume, _ = integrate.particle_volume(config, state, rho, params)
        solids = boundaries.solid_geometry(config.solids, state.position)
        x, _, _, _ = integrate.shift_particles(
            config, state, pairs, solids, params, volume, None, None, state.velocity, state.pressure
        )
        raw, _ = shifting.shifting_displacement(
            pairs, fluid, jnp.asarray(1.0), params.dt, params.shift_coefficient, config.dx
        )
        return x - state.position, raw

    limited, raw = shifts(state, params)
    crossed = {"raw": jnp.zeros(fluid.shape, bool), "limited": jnp.zeros(fluid.shape, bool)}
    for solid in config.solids:
        before = solid.sdf(x)
        for name, shift in (("raw", raw), ("limited", limited)):
            across = fluid & (solid.sdf(x + shift) > jnp.maximum(before, 0.0) + 1e-12)
            crossed[name] = crossed[name] | across
    print("particles shifted across a surface:", {k: int(jnp.sum(v)) for k, v in crossed.items()})
    assert int(jnp.sum(crossed["raw"])) >= 10 and not bool(jnp.any(crossed["limited"]))
    kept = fluid & ~crossed["raw"]
    np.testing.assert_allclose(limited[kept], raw[kept], rtol=0, atol=1e-12 * config.dx)


def _synthetic_history(cl, dt=0.05, cd=1.5):
    """A cylinder run's force history with lift coefficient ``cl`` and a constant drag."""
    time = np.arange(1, cl.size + 1) * dt
    zero = np.zeros_like(time)
    scale = scenes.cylinder.FORCE_SCALE
    return {
        "time": time,
        "force_pressure_x": np.full_like(time, cd * scale),
        "force_viscous_x": zero,
        "force_pressure_y": cl * scale,
        "force_viscous_y": zero,
    }


def test_lift_windows_recover_the_frequency_and_growth_rate_of_a_growing_sine():
    """Cl = 0.02 e^{0.03 t} sin(2 pi 0.2 t + 0.3) over t = 0-100, windows of 20 D/U: in the
    inner windows (away from the envelope's mirror image at the ends) St within 0.1 % and the
    growth rate within 1 % (measured: 0.20004 and 0.0300); the drag mean is exact."""
    time = np.arange(1, 2001) * 0.05
    cl = 0.02 * np.exp(0.03 * time) * np.sin(2 * np.pi * 0.2 * time + 0.3)
    rows = scenes.cylinder.lift_windows(_synthetic_history(cl), window=20.0)
    edges = [(r["t_start"], r["t_end"]) for r in rows]
    np.testing.assert_allclose(edges, [(0, 20), (20, 40), (40, 60), (60, 80), (80, 100)], atol=1e-9)
    for r in rows:
        assert r["samples"] == 400
        assert r["cd_mean"] == pytest.approx(1.5, rel=1e-12)
        assert r["strouhal"] == pytest.approx(0.2, rel=1e-3)
    for r in rows[1:-1]:
        assert r["growth_rate"] == pytest.approx(0.03, rel=0.01)
    # amplitudes grow by e^{0.03 * 20} per window (the running mean scales all alike)
    amplitudes = np.array([r["cl_amplitude"] for r in rows[1:-1]])
    np.testing.assert_allclose(amplitudes[1:] / amplitudes[:-1], np.exp(0.6), rtol=0.02)
    with pytest.raises(ValueError, match="window"):
        scenes.cylinder.lift_windows(_synthetic_history(cl), window=0.0)


def test_landau_fit_recovers_the_growth_rate_and_landau_constant():
    """A(t) of dA/dt = sigma A - l A^3 (sigma 0.08, saturation 0.3) under a sine of frequency
    0.2, unfiltered: the fit over 0.03 < A < 0.2 gives sigma within 3 % and l = sigma / 0.3^2
    within 15 % (measured: 0.0792 and 0.973 against 0.889; the envelope's smoothing over
    about 1 / (2 pi band f) biases l)."""
    sigma, a_sat, a0 = 0.08, 0.3, 0.002
    time = np.arange(1, 3001) * 0.05
    amp = a_sat / np.sqrt(1 + (a_sat**2 / a0**2 - 1) * np.exp(-2 * sigma * time))
    history = _synthetic_history(amp * np.sin(2 * np.pi * 0.2 * time + 0.3))
    _, _, st, envelope = scenes.cylinder.lift_and_envelope(history, force_filter=0.0)
    assert st == pytest.approx(0.2, rel=1e-4)
    fit = diagnostics.landau_fit(history["time"], envelope, 0.03, 0.2)
    assert fit["sigma"] == pytest.approx(sigma, rel=0.03)
    assert fit["l"] == pytest.approx(sigma / a_sat**2, rel=0.15)
    assert fit["t_start"] < fit["t_end"] < 70.0  # the growth phase, not the saturation
    with pytest.raises(ValueError, match="fewer than 3 samples"):
        diagnostics.landau_fit(history["time"], envelope, 0.5, 0.6)


@pytest.mark.parametrize(
    ("values", "has_ring"),
    [
        ({}, True),
        ({"width": 4.1, "upstream": 2.0, "center_offset": -0.05, "sides": "no_slip"}, True),
        ({"width": 2.2, "resolution": 20}, True),
        ({"sides": "periodic", "width": 3.0}, True),
        ({"width": 2.0, "resolution": 10}, False),  # 0.74 D outer edge, 0.76 D inner
        ({"upstream": 1.5, "resolution": 5}, False),  # 0.98 D outer edge, 1.02 D inner
    ],
)
def test_control_volume_ring_stays_clear_of_walls_inflow_and_surface(values, has_ring):
    """The control-volume drag's ring keeps a kernel support from the body's surface, the side
    walls and the inflow buffer, and is dropped where less than 4 dx of ramp would remain."""
    scene = scenes.build("cylinder", values)
    ring, geometry, cutoff = scene.config.force_volume, scene.geometry, scene.config.cutoff
    (xc, yc), radius = geometry["center"], geometry["radius"]
    walls = [xc] if values.get("sides") == "periodic" else [xc, yc, geometry["width"] - yc]
    assert (ring is not None) == has_ring
    if ring is None:
        assert min(walls) - cutoff - (radius + cutoff) < 4 * scene.config.dx
        return
    assert ring.inner >= radius + cutoff - 1e-12
    assert ring.outer <= min(walls) - cutoff + 1e-12
    assert ring.outer - ring.inner >= 4 * scene.config.dx


def test_fluid_content_stays_put_while_lattice_columns_cross_the_buffer_ends(small):
    """Moving the channel's whole lattice (fluid and buffers) by s in [0, dx] along x carries a
    column across each buffer end: the raw fluid count jumps by a column, ``fluid_content``
    (each particle counted by the part of its cell between the buffers) stays at N0."""
    buffers, dx = small.config.buffers, small.config.dx
    kind = np.asarray(small.state.kind)
    assert buffers.fluid_particles == np.sum(kind == Kind.FLUID)
    lattice = jnp.asarray((kind != Kind.WALL) & (kind != Kind.INACTIVE))
    counts = set()
    for s in np.linspace(0.0, 1.0, 9) * dx:
        x = small.state.position.at[:, 0].add(jnp.where(lattice, s, 0.0))
        moved = eqx.tree_at(lambda st: st.position, small.state, x)
        content = float(boundaries.fluid_content(buffers, moved, dx))
        assert content == pytest.approx(buffers.fluid_particles, abs=1e-9)
        inside = (np.asarray(x[:, 0]) >= buffers.inflow_end) & (
            np.asarray(x[:, 0]) < buffers.outflow_start
        )
        counts.add(int(np.sum(inside & np.asarray(lattice))))
    assert len(counts) > 1  # the raw count did jump


def test_budget_source_is_zero_at_the_budget_and_compresses_after_a_loss(small):
    """``budget_source`` vanishes at the initial count and, after a loss of k particles,
    is beta rho0 (N0 / (N0 - k) - 1) / dt^2 (a uniform compression of the rest)."""
    buffers, params, dx = small.config.buffers, small.params, small.config.dx
    assert buffers.budget_relaxation == 0.1  # the scene's default
    assert float(boundaries.budget_source(buffers, small.state, params, dx)) == 0.0
    fluid = np.flatnonzero(np.asarray(small.state.kind) == Kind.FLUID)
    lost = small.state.kind.at[fluid[:20]].set(Kind.INACTIVE)
    thinner = eqx.tree_at(lambda s: s.kind, small.state, lost)
    n0 = buffers.fluid_particles
    expected = 0.1 * float(params.density) * (n0 / (n0 - 20) - 1.0) / float(params.dt) ** 2
    source = float(boundaries.budget_source(buffers, thinner, params, dx))
    assert source == pytest.approx(expected, rel=1e-12)
    assert source > 0
