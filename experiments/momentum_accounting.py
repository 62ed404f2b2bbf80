"""x-momentum budget of the cylinder channel from a saved state (issue #6, momentum balance).

For the fluid particles between x = 1 D and x = 1 D before the outflow (none of them reaches a
buffer within the window) it reports (a) the pressure, viscous and shifting terms of the step
re-evaluated on the saved state, (b) the actual rate of change of their x-momentum over
``--steps`` steps of the real step from that state, and (c) the momentum-flux difference
int u_x^2 dy between the two ends (Shepard interpolation). A steady state needs (b) + (c) = 0.

    jaxsph run cylinder --out runs/cylinder
    python experiments/momentum_accounting.py runs/cylinder/snapshots/snap_000010.h5
"""

from __future__ import annotations

import argparse

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from jaxsph import diagnostics, integrate, io, operators, scenes
from jaxsph.neighbors import find_neighbors
from jaxsph.state import Kind

FIELDS = ("position", "velocity", "pressure", "kind", "density")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("snapshot", help="snapshot of a run with the default cylinder channel")
    parser.add_argument("--time", type=float, default=40.0, help="time of the snapshot")
    parser.add_argument("--steps", type=int, default=10)
    args = parser.parse_args()
    data, _ = io.read_snapshot(args.snapshot)
    scene = scenes.build("cylinder", {})
    config, params, geometry = scene.config, scene.params, scene.geometry
    mass = jnp.full(data["kind"].shape, float(scene.state.mass[0]))
    state = eqx.tree_at(
        lambda s: (*(getattr(s, f) for f in FIELDS), s.mass, s.time),
        scene.state,
        (*(jnp.asarray(data[f]) for f in FIELDS), mass, jnp.asarray(args.time)),
    )
    x, m = np.asarray(state.position), np.asarray(state.mass)
    x1, x2 = 1.0, geometry["length"] - 1.0
    inside = np.asarray(state.is_fluid) & (x[:, 0] > x1) & (x[:, 0] < x2)

    def momentum(per_particle):
        return float(np.sum((m * np.asarray(per_particle)[:, 0])[inside]))

    pairs = operators.pair_geometry(
        config, state.position, find_neighbors(config, state.position, state.active)
    )
    rho = operators.summation_density(config, pairs, state.mass, state.active)
    volume, rho_model = integrate.particle_volume(config, state, rho, params)
    correction, _ = integrate.kernel_gradient_for(config, pairs, volume)
    pressure = operators.pressure_pair_terms(
        config, pairs, state.pressure, rho_model, state.mass, correction, params.gradient_blend
    )
    walls = integrate.wall_pairs(config, state, pairs)
    lap = operators.laplacian_coefficients(config, pairs, volume)
    viscous = integrate.viscous_pair_terms(config, state, pairs, lap, params, walls)
    shifted = integrate.shift_particles(config, state, pairs, params)
    terms = {
        "pressure": momentum(jnp.sum(pressure, axis=1)),
        "viscous": momentum(jnp.sum(viscous, axis=1)),
        "shifting": momentum((shifted.velocity - state.velocity) / params.dt),
    }

    step = jax.jit(integrate.make_step(config))
    advanced = state
    for _ in range(args.steps):
        advanced, _ = step(advanced, params)
    stayed = bool(np.all(np.asarray(advanced.kind)[inside] == Kind.FLUID))
    rate = (momentum(advanced.velocity) - momentum(state.velocity)) / (
        args.steps * float(params.dt)
    )

    fluid = np.asarray(state.kind) == Kind.FLUID
    ys = np.arange(0.25 * config.dx, geometry["width"], 0.5 * config.dx)
    u2 = np.asarray(state.velocity)[fluid, :1] ** 2
    flux = []
    for xs in (x1, x2):
        probes = np.stack([np.full_like(ys, xs), ys], axis=1)
        values, _ = diagnostics.sph_interpolate(
            x[fluid], u2, np.asarray(volume)[fluid], probes, h=config.h, kernel=config.kernel
        )
        flux.append(float(np.nan_to_num(values).sum()) * 0.5 * config.dx)
    report = {
        "particles": int(inside.sum()),
        "terms_on_saved_state": terms,
        "terms_sum": sum(terms.values()),
        "actual_rate_over_steps": rate,
        "all_stayed_fluid": stayed,
        "momentum_flux_in_minus_out": flux[0] - flux[1],
        "budget_residual": rate + flux[0] - flux[1],
    }
    for key, value in report.items():
        print(f"{key}: {value}")


if __name__ == "__main__":
    main()
