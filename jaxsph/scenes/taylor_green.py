"""Taylor-Green vortex in the unit periodic box (U = 1, Re = U L / nu).

Metrics (``metrics``): errors of the final state against the analytic decay. Differentiable
outputs (``outputs``, for ``jaxsph.sensitivity``): ``kinetic_energy_decay`` and
``kinetic_energy_rel_error``.
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from jaxsph import analytic
from jaxsph.scenes._build import initial_state, lattice_mass
from jaxsph.scenes.spec import (
    Parameter,
    Scene,
    SceneSpec,
    checked_capacity,
    lattice,
    make_config,
    numerics_parameters,
    scene_params,
)
from jaxsph.state import Kind

OUTPUTS = ("kinetic_energy_decay", "kinetic_energy_rel_error")


def speed_floor(dtype) -> float:
    """The smallest exact speed, as a fraction of the initial one, that errors are relative to.

    sqrt(eps) of the state's precision (1.5e-8 in float64, 3.5e-4 in float32; eps for the
    kinetic energy, which goes as u^2): velocities carry round-off of order eps times their
    initial amplitude, more than sqrt(eps) relative to an exact value below this floor.
    """
    return float(np.sqrt(np.finfo(np.dtype(dtype)).eps))


def parameters() -> tuple[Parameter, ...]:
    """The scene's parameters: the shared numerical ones with this scene's defaults."""
    return numerics_parameters(
        nx=50,
        nx_min=8,
        re=100.0,
        t_end=1.0,
        shifting=True,
        no_slip=False,
        preconditioner="auto",
    )


def build(values: dict) -> Scene:
    """The vortex on an nx x nx lattice with the analytic velocity and pressure at t = 0."""
    nx, re = values["nx"], values["re"]
    dx = 1.0 / nx
    position = lattice(nx, nx, dx)
    n = position.shape[0]
    viscosity = 1.0 / re
    config = make_config(
        values,
        capacity=checked_capacity(values, n),
        dx=dx,
        u_ref=1.0,
        viscosity=viscosity,
        lower=(0.0, 0.0),
        upper=(1.0, 1.0),
        periodic=(True, True),
    )
    state = initial_state(
        config,
        position=position,
        velocity=analytic.taylor_green_velocity(position, 0.0, re),
        pressure=analytic.taylor_green_pressure(position, 0.0, re),
        kind=np.full(n, Kind.FLUID),
        mass=lattice_mass(config, 1.0),
    )
    params, n_steps, limits = scene_params(values, config, viscosity=viscosity, u_ref=1.0)
    scene = Scene("taylor-green", values, config, params, state, n_steps, limits, None)
    scene.metrics = functools.partial(metrics, scene=scene)
    return scene


def outputs(scene, initial, final, history: dict, params) -> dict[str, jax.Array]:
    """The differentiable outputs: ``kinetic_energy_decay`` KE(t) / KE(0) and
    ``kinetic_energy_rel_error`` (``kinetic_energy_error``, unsigned), as 0-d arrays.

    jax.numpy throughout, differentiable with respect to the states and ``params.viscosity``:
    the analytic decay is that of the scene's Re scaled by the viscosity ``params`` gives it,
    Re = Re_scene nu_scene / nu (the scene's own Re, exactly, for its own ``params``).
    ``history`` is not used.
    """
    f64 = _wide()
    nu_ratio = jnp.asarray(scene.params.viscosity, f64) / jnp.asarray(params.viscosity, f64)
    re = scene.values["re"] * nu_ratio
    return {
        "kinetic_energy_decay": kinetic_energy(final) / kinetic_energy(initial),
        "kinetic_energy_rel_error": jnp.abs(kinetic_energy_error(initial, final, re)),
    }


def metrics(initial, final, history: dict, *, scene: Scene) -> dict:
    """Errors against the analytic solution at the final time (fluid particles only).

    ``u_max_rel_error`` compares max|u| with its initial value times the analytic decay
    e^{bt} (the initial value, not U: on a lattice of nx points the largest sampled speed is
    U cos(pi / nx), a sampling offset of 2 % at nx = 16 that is not a simulation error);
    ``u_max_at_particles_rel_error`` compares it with the largest exact speed at the final
    particle positions, max_i |u_exact(x_i, t)|: the particles move relative to the speed
    maxima, so the first one carries a sampling offset of up to (pi / nx)^2 (0.1 % at nx 100)
    that an exact solver would show too (docs/validation/core.md);
    ``kinetic_energy_rel_error`` (from ``outputs``) compares the kinetic energy with its
    initial value times e^{2bt}; ``velocity_l2_rel_error`` is |u - u_exact(x)|_2 /
    |u_exact(x)|_2 at the particle positions; ``kinetic_energy_decay`` (from ``outputs``) is
    KE(t) / KE(0), so that every differentiable output is a metric of a sweep's rows too.

    Where the exact value has decayed below ``speed_floor`` of its initial value (eps of it for
    the kinetic energy), an error is relative to that floor instead: |a - a_exact| /
    max(a_exact, floor a(0)), a small number for a run that decayed to round-off.
    """
    re = scene.values["re"]
    fluid = np.asarray(final.kind) == Kind.FLUID
    x = np.asarray(final.position)[fluid].astype(np.float64)
    u = np.asarray(final.velocity)[fluid].astype(np.float64)
    t = float(final.time)
    exact = analytic.taylor_green_velocity(x, t, re)
    speed = np.linalg.norm(u, axis=1)
    floor = speed_floor(final.velocity.dtype)
    u_max_initial = initial_max_speed(initial)
    u_max_exact = u_max_initial * analytic.taylor_green_decay(t, re)
    u_initial = np.asarray(initial.velocity, np.float64)[np.asarray(initial.kind) == Kind.FLUID]
    l2_exact = max(np.sum(exact**2), floor**2 * np.sum(u_initial**2))
    u_max_at_particles = np.linalg.norm(exact, axis=1).max()
    return {
        "u_max_rel_error": abs(speed.max() - u_max_exact) / max(u_max_exact, floor * u_max_initial),
        "u_max_at_particles_rel_error": abs(speed.max() - u_max_at_particles)
        / max(u_max_at_particles, floor * u_max_initial),
        "velocity_l2_rel_error": float(np.sqrt(np.sum((u - exact) ** 2) / l2_exact)),
        **{
            name: float(value)
            for name, value in outputs(scene, initial, final, history, scene.params).items()
        },
    }


def kinetic_energy_error(initial, final, re) -> jax.Array:
    """Signed relative error of the final kinetic energy against its initial value times the
    analytic decay e^{2bt}, b = -8 pi^2 / Re (positive: the vortex decays too slowly); below
    eps KE(0) (``speed_floor`` squared) relative to that floor instead.

    A 0-d array (jax.numpy: differentiable in the states and in ``re``)."""
    elapsed = jnp.asarray(final.time, _wide()) - jnp.asarray(initial.time, _wide())
    ke_initial = kinetic_energy(initial)
    ke_exact = ke_initial * jnp.exp(-16.0 * math.pi**2 * elapsed / re)
    ke_floor = speed_floor(final.velocity.dtype) ** 2 * ke_initial
    return (kinetic_energy(final) - ke_exact) / jnp.maximum(ke_exact, ke_floor)


def _wide():
    """float64 for the sums below, or float32 where JAX's 64-bit mode is off."""
    return jax.dtypes.canonicalize_dtype(jnp.float64)


def kinetic_energy(state) -> jax.Array:
    """Kinetic energy of the fluid, sum_i m_i |u_i|^2 / 2, as a float64 0-d array
    (float32 with JAX's 64-bit mode off).

    jax.numpy, differentiable with respect to the state (float32 states are summed in float64).
    """
    u = jnp.asarray(state.velocity, _wide())
    m = jnp.asarray(state.mass, _wide())
    return 0.5 * jnp.sum(jnp.where(state.kind == Kind.FLUID, m * jnp.sum(u**2, axis=1), 0.0))


def initial_max_speed(state) -> float:
    """Largest fluid speed max_i |u_i| of ``state`` (host-side float)."""
    fluid = np.asarray(state.kind) == Kind.FLUID
    return float(np.max(np.linalg.norm(np.asarray(state.velocity, np.float64)[fluid], axis=1)))


SPEC = SceneSpec(
    name="taylor-green",
    doc="Taylor-Green vortex in the unit periodic box (U = 1); analytic decay",
    parameters=parameters(),
    build=build,
    outputs=outputs,
    output_names=OUTPUTS,
)
