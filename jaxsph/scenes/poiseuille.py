"""Plane Poiseuille flow from rest: body force between no-slip walls (Morris et al. 1997).

The channel spans y in [0, 1] (walls at y = 0 and y = 1, wall particles filling one support
behind each), periodic in x. Re = u_max L / nu with the steady centreline speed u_max = 1, so
nu = 1 / Re and the body force is F = 8 nu.
"""

from __future__ import annotations

import functools
import math

import numpy as np

from jaxsph import analytic
from jaxsph.boundaries import SlabWalls
from jaxsph.scenes._build import initial_state, lattice_mass, wall_layers
from jaxsph.scenes.spec import (
    Parameter,
    Scene,
    SceneSpec,
    checked_capacity,
    lattice,
    make_config,
    numerics_parameters,
    scene_params,
    support_radius,
)
from jaxsph.state import Kind


def parameters() -> tuple[Parameter, ...]:
    """The scene's parameters: the shared numerical ones with this scene's defaults (``nx``:
    particles across the channel)."""
    return numerics_parameters(
        nx=20,
        nx_min=6,
        re=10.0,
        t_end=10.0,
        shifting=False,
        no_slip=True,
        laplacian_moment="tensor",
    )


def build(values: dict) -> Scene:
    """The periodic channel at rest: nx rows of fluid between two walls, body force 8 nu."""
    ny, re = values["nx"], values["re"]
    dx = 1.0 / ny
    cutoff = support_radius(values, dx)
    columns = max(12, math.ceil(3.2 * cutoff / dx))
    layers = wall_layers(cutoff, dx)
    fluid = lattice(columns, ny, dx)
    walls = np.concatenate(
        [
            lattice(columns, layers, dx, origin=(0.0, -layers * dx)),
            lattice(columns, layers, dx, origin=(0.0, 1.0)),
        ]
    )
    position = np.concatenate([fluid, walls])
    kind = np.concatenate([np.full(len(fluid), Kind.FLUID), np.full(len(walls), Kind.WALL)])
    viscosity = 1.0 / re
    config = make_config(
        values,
        capacity=checked_capacity(values, len(position)),
        dx=dx,
        u_ref=1.0,
        viscosity=viscosity,
        lower=(0.0, -layers * dx),
        upper=(columns * dx, 1.0 + layers * dx),
        periodic=(True, False),
        solids=(SlabWalls(axis=1, lower=0.0, upper=1.0),),
        body_force=True,
    )
    force = 8.0 * viscosity
    state = initial_state(
        config,
        position=position,
        velocity=np.zeros_like(position),
        kind=kind,
        mass=lattice_mass(config, 1.0),
    )
    params, n_steps, limits = scene_params(
        values, config, viscosity=viscosity, u_ref=1.0, body_force=(force, 0.0)
    )
    score = functools.partial(metrics, viscosity=viscosity, force=force)
    return Scene("poiseuille", values, config, params, state, n_steps, limits, score)


def metrics(initial, final, history: dict, *, viscosity: float, force: float) -> dict:
    """Max streamwise-velocity error against the series solution, over u_max = F/(8 nu)."""
    fluid = np.asarray(final.kind) == Kind.FLUID
    y = np.asarray(final.position, dtype=np.float64)[fluid, 1]
    u = np.asarray(final.velocity, dtype=np.float64)[fluid]
    t = float(final.time)
    exact = analytic.poiseuille_velocity(y, t, viscosity=viscosity, force=force, width=1.0)
    u_max = force / (8.0 * viscosity)
    return {
        "u_linf_error_over_umax": float(np.max(np.abs(u[:, 0] - exact)) / u_max),
        "v_linf_over_umax": float(np.max(np.abs(u[:, 1])) / u_max),
        "centreline_u_over_umax": float(np.max(u[:, 0]) / u_max),
    }


SPEC = SceneSpec(
    name="poiseuille",
    doc="body-force-driven channel between no-slip walls, from rest; series solution",
    parameters=parameters(),
    build=build,
)
