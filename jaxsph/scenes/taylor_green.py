"""Taylor-Green vortex in the unit periodic box (U = 1, Re = U L / nu)."""

from __future__ import annotations

import functools

import numpy as np

from jaxsph import analytic
from jaxsph.scenes._build import initial_state, lattice_mass
from jaxsph.scenes._spec import (
    Scene,
    checked_capacity,
    lattice,
    make_config,
    scene_params,
)
from jaxsph.state import Kind


def build(values: dict) -> Scene:
    nx, re = values["nx"], values["re"]
    dx = 1.0 / nx
    position = lattice(nx, nx, dx)
    n = position.shape[0]
    config = make_config(
        values,
        capacity=checked_capacity(values, n),
        dx=dx,
        lower=(0.0, 0.0),
        upper=(1.0, 1.0),
        periodic=(True, True),
    )
    viscosity = 1.0 / re
    state = initial_state(
        config,
        position=position,
        velocity=analytic.taylor_green_velocity(position, 0.0, re),
        pressure=analytic.taylor_green_pressure(position, 0.0, re),
        kind=np.full(n, Kind.FLUID),
        mass=lattice_mass(config, 1.0),
    )
    params, n_steps, limits = scene_params(values, config, viscosity=viscosity, u_ref=1.0)
    score = functools.partial(metrics, re=re)
    return Scene("taylor-green", values, config, params, state, n_steps, limits, score)


def metrics(initial, final, history: dict, *, re: float) -> dict:
    """Errors against the analytic solution at the final time (fluid particles only).

    ``u_max_rel_error`` compares max|u| with its initial value times the analytic decay
    e^{bt} (the initial value, not U: on a lattice of nx points the largest sampled speed is
    U cos(pi / nx), a sampling offset of 2 % at nx = 16 that is not a simulation error);
    ``kinetic_energy_rel_error`` likewise compares the kinetic energy with its initial value
    times e^{2bt}; ``velocity_l2_rel_error`` is |u - u_exact(x)|_2 / |u_exact(x)|_2 at the
    particle positions.
    """
    fluid = np.asarray(final.kind) == Kind.FLUID
    x = np.asarray(final.position)[fluid].astype(np.float64)
    u = np.asarray(final.velocity)[fluid].astype(np.float64)
    t = float(final.time)
    exact = analytic.taylor_green_velocity(x, t, re)
    speed = np.linalg.norm(u, axis=1)
    u_max_exact = initial_max_speed(initial) * analytic.taylor_green_decay(t, re)
    return {
        "u_max_rel_error": abs(speed.max() - u_max_exact) / u_max_exact,
        "velocity_l2_rel_error": float(np.sqrt(np.sum((u - exact) ** 2) / np.sum(exact**2))),
        "kinetic_energy_rel_error": abs(kinetic_energy_error(initial, final, re)),
    }


def kinetic_energy_error(initial, final, re: float) -> float:
    """Signed relative error of the final kinetic energy against its initial value times the
    analytic decay e^{2bt} (positive: the vortex decays too slowly)."""
    ke_exact = kinetic_energy(initial) * analytic.taylor_green_decay(float(final.time), re) ** 2
    return (kinetic_energy(final) - ke_exact) / ke_exact


def kinetic_energy(state) -> float:
    fluid = np.asarray(state.kind) == Kind.FLUID
    m = np.asarray(state.mass, dtype=np.float64)[fluid]
    u = np.asarray(state.velocity, dtype=np.float64)[fluid]
    return float(0.5 * np.sum(m * np.sum(u**2, axis=1)))


def initial_max_speed(state) -> float:
    fluid = np.asarray(state.kind) == Kind.FLUID
    return float(np.max(np.linalg.norm(np.asarray(state.velocity, np.float64)[fluid], axis=1)))
