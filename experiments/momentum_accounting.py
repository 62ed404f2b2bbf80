"""x-momentum accounting of the cylinder channel on one snapshot (issue #6, momentum balance).

Rebuilds the step's terms at a snapshot of a default-channel cylinder run and sums them over
the fluid between two sections (x = 1 D and two supports before the outflow): the pressure
gradient force (split by the kind of neighbour), the viscous force and the shifting Taylor
correction per unit time, against the section integrals of p and u_x^2 and the measured body
pressure force. In a steady state the forces plus the momentum-flux difference should vanish.

    jaxsph run cylinder --out runs/cylinder
    python experiments/momentum_accounting.py runs/cylinder/snapshots/snap_000010.h5
"""

from __future__ import annotations

import argparse

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from jaxsph import diagnostics, integrate, io, operators, scenes
from jaxsph.neighbors import find_neighbors
from jaxsph.scenes import cylinder
from jaxsph.state import Kind

FIELDS = ("position", "velocity", "pressure", "kind", "density")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("snapshot", help="snapshot of a run with the default cylinder channel")
    args = parser.parse_args()
    data, _ = io.read_snapshot(args.snapshot)
    scene = scenes.build("cylinder", {})
    config, params, geometry = scene.config, scene.params, scene.geometry
    mass = jnp.full(data["kind"].shape, float(scene.state.mass[0]))
    state = eqx.tree_at(
        lambda s: (*(getattr(s, f) for f in FIELDS), s.mass),
        scene.state,
        (*(jnp.asarray(data[f]) for f in FIELDS), mass),
    )
    pairs = operators.pair_geometry(
        config, state.position, find_neighbors(config, state.position, state.active)
    )
    rho = operators.summation_density(config, pairs, state.mass, state.active)
    volume, rho_model = integrate.particle_volume(config, state, rho, params)
    correction, _ = integrate.kernel_gradient_for(config, pairs, volume)
    terms = operators.pressure_pair_terms(
        config, pairs, state.pressure, rho_model, state.mass, correction, params.gradient_blend
    )
    walls = integrate.wall_pairs(config, state, pairs)
    wall_j, _, owner = walls
    x, m = np.asarray(state.position), np.asarray(state.mass)
    x1, x2 = 1.0, geometry["length"] - 2 * config.cutoff
    inside = np.asarray(state.is_fluid) & (x[:, 0] > x1) & (x[:, 0] < x2)

    def total(per_particle):
        return float(np.sum((m * np.asarray(per_particle)[:, 0])[inside]))

    def pressure_from(mask_j):
        return total(jnp.sum(jnp.where(mask_j[..., None], terms, 0.0), axis=1))

    lap = operators.laplacian_coefficients(config, pairs, volume)
    viscous = jnp.sum(integrate.viscous_pair_terms(config, state, pairs, lap, params, walls), 1)
    shifted = integrate.shift_particles(config, state, pairs, params)
    shift_rate = (shifted.velocity - state.velocity) / params.dt
    body_j = wall_j & (owner == config.force_solid)
    reference = integrate.body_reference_pressure(state, pairs, state.pressure, body_j)
    exchange = operators.sum_pressure_pair_terms(
        pairs, state.pressure - reference, rho_model, state.mass
    )
    body_pressure = float(integrate.body_force(state, exchange, body_j)[0])

    fluid = np.asarray(state.kind) == Kind.FLUID
    ys = np.arange(0.25 * config.dx, geometry["width"], 0.5 * config.dx)
    fields = np.stack(
        [np.asarray(state.pressure)[fluid], np.asarray(state.velocity)[fluid, 0] ** 2]
    )
    sections = {}
    for name, xs in (("upstream", x1), ("downstream", x2)):
        probes = np.stack([np.full_like(ys, xs), ys], axis=1)
        values, _ = diagnostics.sph_interpolate(
            x[fluid], fields.T, np.asarray(volume)[fluid], probes, h=config.h, kernel=config.kernel
        )
        p_int, m_int = np.nan_to_num(values).sum(axis=0) * 0.5 * config.dx
        sections[name] = {"int_p_dy": round(float(p_int), 4), "int_u2_dy": round(float(m_int), 4)}
    pressure = pressure_from(pairs.mask)
    flux = sections["upstream"]["int_u2_dy"] - sections["downstream"]["int_u2_dy"]
    report = {
        "sections": sections,
        "pressure_force": pressure,
        "pressure_force_from_body_pairs": pressure_from(body_j),
        "section_pressures_minus_body_force": sections["upstream"]["int_p_dy"]
        - sections["downstream"]["int_p_dy"]
        - body_pressure,
        "viscous_force": total(viscous),
        "shifting_rate": total(shift_rate),
        "momentum_flux_difference": flux,
        "body_cd_pressure": body_pressure / cylinder.FORCE_SCALE,
        "fluid_momentum_between_sections": float(
            np.sum((m * np.asarray(state.velocity)[:, 0])[inside])
        ),
    }
    report["imbalance"] = (
        pressure
        + report["viscous_force"]
        + report["shifting_rate"]
        + report["momentum_flux_difference"]
    )
    for key, value in report.items():
        print(f"{key}: {value}")


if __name__ == "__main__":
    main()
