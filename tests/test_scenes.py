"""Scene building and scoring without a simulation: the t_end refusal of the shared step-count
helper, and the Taylor-Green errors of a vortex that has decayed to round-off.

Building a scene compiles nothing; the final states here are made by hand from the initial one.
"""

import math
import re

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxsph import analytic, scenes
from jaxsph.scenes import ParameterError, spec, taylor_green
from jaxsph.scenes.cylinder import SPEED_FACTOR

TINY = {
    "taylor-green": {"nx": 8},
    "poiseuille": {"nx": 6},
    "lid-driven-cavity": {"nx": 10},
    "cylinder": {"resolution": 4, "upstream": 2, "downstream": 3, "width": 4},
}


def _u_ref(scene) -> float:
    if scene.name == "cylinder":
        return SPEED_FACTOR * (1.5 if scene.values["inflow_profile"] == "parabolic" else 1.0)
    return 1.0


@pytest.mark.parametrize("name", list(TINY))
def test_a_t_end_shorter_than_one_step_is_refused_naming_the_smallest_value(name):
    """With ``whole_step`` the message names t_end and one time step at the scene's settings,
    min(cfl h/U, 0.125 h^2/nu); that value itself is accepted as one step."""
    scene = scenes.build(name, TINY[name])
    dt = min(scene.dt_limits.values())
    values = {**scene.values, "t_end": 0.5 * dt}
    kwargs = {"viscosity": float(scene.params.viscosity), "u_ref": _u_ref(scene)}
    with pytest.raises(ParameterError) as err:
        spec.scene_params(values, scene.config, whole_step=True, **kwargs)
    message = str(err.value)
    smallest = re.match(r"parameter 't_end' must be >= (\S+) \(one time step at these", message)
    assert smallest, message
    assert float(smallest.group(1)) == pytest.approx(dt, rel=1e-5)
    assert float(smallest.group(1)) <= dt  # rounded down: the printed value is one step
    assert f"cfl h/U = {scene.dt_limits['dt_advective']:.6g}" in message
    assert f"0.125 h^2/nu = {scene.dt_limits['dt_viscous']:.6g}" in message
    values["t_end"] = float(smallest.group(1))
    _, n_steps, _ = spec.scene_params(values, scene.config, whole_step=True, **kwargs)
    assert n_steps == 1
    values["t_end"] = 0.5 * dt  # without whole_step: one step of dt = t_end
    params, n_steps, _ = spec.scene_params(values, scene.config, **kwargs)
    assert (n_steps, float(params.dt)) == (1, 0.5 * dt)


def test_an_explicit_dt_sets_the_smallest_t_end():
    scene = scenes.build("taylor-green", {**TINY["taylor-green"], "dt": 0.01, "t_end": 1.0})
    values = {**scene.values, "t_end": 0.004}
    with pytest.raises(ParameterError, match=r"'t_end' must be >= 0.01 \(the explicit 'dt'\)"):
        spec.scene_params(values, scene.config, viscosity=0.01, u_ref=1.0, whole_step=True)


def test_steps_for_rounds_the_smallest_t_end_down():
    with pytest.raises(ParameterError, match=r">= 0.0541666 \(one time step\); got 0.01"):
        spec.steps_for(0.01, 0.054166666666666667, whole_step=True)
    assert spec.steps_for(0.0541666, 0.054166666666666667, whole_step=True) == (1, 0.0541666)


def _tgv(t: float, scale: float):
    """The TGV scene at nx = 8 and a final state: the initial one at time t, velocities scaled."""
    scene = scenes.build("taylor-green", TINY["taylor-green"])
    initial = scene.state
    final = eqx.tree_at(
        lambda s: (s.velocity, s.time),
        initial,
        (initial.velocity * scale, jnp.asarray(t, initial.time.dtype)),
    )
    return scene, initial, final


def test_tgv_errors_of_a_vortex_decayed_to_round_off_are_small():
    """Re = 100, t = 100: the exact speed is e^-79 = 5e-35 of the initial one, the run's 1e-17
    (round-off). Relative to the exact value the errors would be 1e17 and more; relative to
    the floor sqrt(eps) of the initial speed (eps of the initial energy) they are small."""
    scene, initial, final = _tgv(100.0, 1e-17)
    assert analytic.taylor_green_decay(100.0, 100.0) < 1e-34
    metrics = scene.metrics(initial, final, {})
    floor = taylor_green.speed_floor(np.float64)
    assert floor == pytest.approx(math.sqrt(np.finfo(np.float64).eps))
    assert metrics["u_max_rel_error"] == pytest.approx(1e-17 / floor, rel=1e-6)
    assert metrics["velocity_l2_rel_error"] == pytest.approx(1e-17 / floor, rel=1e-6)
    assert float(metrics["kinetic_energy_rel_error"]) == pytest.approx(1e-34 / floor**2, rel=1e-6)


def test_tgv_errors_of_a_normal_run_are_relative_to_the_exact_value():
    """Above the floor the errors are the plain relative errors, bit for bit."""
    t, re_ = 0.5, 100.0
    decay = analytic.taylor_green_decay(t, re_)
    scene, initial, final = _tgv(t, decay * (1 + 1e-3))
    metrics = scene.metrics(initial, final, {})
    u0 = np.linalg.norm(np.asarray(initial.velocity), axis=1)
    u = np.asarray(final.velocity)
    x = np.asarray(final.position)
    exact = analytic.taylor_green_velocity(x, t, re_)
    u_max_exact = u0.max() * decay
    assert metrics["u_max_rel_error"] == abs(u0.max() * decay * (1 + 1e-3) - u_max_exact) / (
        u_max_exact
    )
    assert metrics["velocity_l2_rel_error"] == float(
        np.sqrt(np.sum((u - exact) ** 2) / np.sum(exact**2))
    )
    ke = taylor_green.kinetic_energy
    ke_exact = ke(initial) * jnp.exp(-16.0 * math.pi**2 * t / re_)
    assert float(metrics["kinetic_energy_rel_error"]) == float(
        jnp.abs((ke(final) - ke_exact) / ke_exact)
    )


def test_tgv_u_max_at_particles_has_no_sampling_offset():
    """Particles moved off the lattice (towards the speed maxima) carrying the exact velocity:
    an exact solution. u_max_at_particles_rel_error reads round-off; u_max_rel_error, taken
    against the lattice's initial sample, reads the sampling offset, of order (pi / nx)^2."""
    t, re_ = 0.5, 100.0
    scene, initial, _ = _tgv(t, 1.0)
    rng = np.random.default_rng(3)
    dx = scene.config.dx
    shift = rng.uniform(-0.5, 0.5, initial.position.shape) * dx
    x = np.mod(np.asarray(initial.position) + shift, 1.0)
    exact = analytic.taylor_green_velocity(x, t, re_)
    final = eqx.tree_at(
        lambda s: (s.position, s.velocity, s.time),
        initial,
        (jnp.asarray(x), jnp.asarray(exact), jnp.asarray(t, initial.time.dtype)),
    )
    metrics = scene.metrics(initial, final, {})
    assert metrics["u_max_at_particles_rel_error"] < 1e-14
    assert metrics["u_max_rel_error"] > 0.1 * (math.pi / scene.values["nx"]) ** 2


@pytest.mark.parametrize(("t", "scale"), [(0.5, 0.9), (100.0, 1e-17)])
def test_tgv_outputs_stay_differentiable_under_jit(t, scale):
    """d kinetic_energy_rel_error / d(velocity scale) under jit: 2 s KE / KE_ref in both regimes
    (KE_ref the exact energy, or eps KE(0) below it)."""
    scene, initial, final = _tgv(t, 1.0)

    def error(s, viscosity):
        state = eqx.tree_at(lambda f: f.velocity, final, final.velocity * s)
        params = eqx.tree_at(lambda p: p.viscosity, scene.params, viscosity)
        return taylor_green.outputs(scene, initial, state, {}, params)["kinetic_energy_rel_error"]

    grads = jax.jit(jax.grad(error, argnums=(0, 1)))(jnp.asarray(scale), scene.params.viscosity)
    assert all(np.isfinite(float(g)) for g in grads)
    ke0 = float(taylor_green.kinetic_energy(initial))
    ke_ref = max(ke0 * math.exp(-16 * math.pi**2 * t / 100.0), np.finfo(np.float64).eps * ke0)
    assert float(grads[0]) == pytest.approx(2 * scale * ke0 / ke_ref, rel=1e-9)


def test_a_cylinder_run_shorter_than_one_step_is_refused_when_built():
    """Its metrics need a force history: ``scenes.build`` refuses it naming t_end, so the CLI
    prints one line and exits 2 before compiling."""
    small = {"resolution": 4, "upstream": 2, "downstream": 3, "width": 4}
    with pytest.raises(ParameterError, match=r"parameter 't_end' must be >= 0\.054"):
        scenes.build("cylinder", {**small, "t_end": 0.01})
    assert scenes.build("cylinder", {**small, "t_end": 0.06}).n_steps == 2
