"""The steady wake's time-step dependence is the number of projections per unit time.

The cylinder at Re 40 (the Fickian shift, which never caps, so the shift's step is out of
the picture) in the default 4 D + 8 D x 10 D channel, statistics over t = 30-40. Each row runs
at a cfl with P projections per step: after the step's own pressure solve and corrector, P - 1
more solves of the same equation on the corrected velocity (the same geometry at x^{n+1/2},
the same target divergence dt/2 tr(grad u grad u)), each followed by its corrector. A
projection that removed all the divergence it sees would make the extra solves no-ops.

It also measures, at P = 1, the rms over the averaging window of the discrete divergence that
the step's projection leaves (div u^{n+1} at x^{n+1/2} minus the target), by region: fluid
within 3 dx of the body's surface, fluid with a side-wall, inflow or outflow neighbour, and the
interior (no neighbour other than fluid).

The extra projections and the measurement wrap ``integrate.shift_particles``, which the step
calls with u^{n+1} and the step's geometry; each row runs in a process of its own, since the
step's compiled program is shared between runs of one configuration. The drag is not
reported: the extra solves' pressure does not enter the step's force.

    python experiments/studies/projection_count.py              # D/dx 5, about 25 min
    python experiments/studies/projection_count.py --resolution 8
    python experiments/studies/projection_count.py --table      # from the record

Writes docs/figures/projection_count_dx{res}.json (docs/validation/cylinder.md,
"Order in time").
"""

from __future__ import annotations

import argparse
import json
import pathlib
import subprocess
import sys
import time
import warnings

import jax
import jax.numpy as jnp

RESULTS = pathlib.Path(__file__).parents[2] / "docs" / "figures"
# (cfl, projections per step): the projections per unit time double along each diagonal
ROWS = ((0.25, 1), (0.25, 2), (0.25, 4), (0.125, 1), (0.125, 2), (0.0625, 1))
CASE = {"re": 40.0, "t_end": 40.0, "average_window": 10.0, "shifting_model": "fickian"}
REGIONS = ("body", "side walls", "inflow", "outflow", "interior")


def with_extra_projections(extra: int, residuals: list | None):
    """``integrate.shift_particles`` preceded by ``extra`` more projections of its velocity,
    and (``residuals`` not None) the divergence the projection left, by region, appended per
    step as ``[rms, ...]`` in ``REGIONS`` order."""
    from jaxsph import boundaries, integrate, neighbors, operators, pressure
    from jaxsph.state import Kind

    original = integrate.shift_particles

    def shift_particles(config, state, pairs, solids, params, volume, correction, lap, u, p):
        fluid, dt, rho0 = state.is_fluid, params.dt, params.density
        jac = operators.difference_gradient(pairs, state.velocity, volume, correction)
        target = 0.5 * dt * jnp.einsum("nab,nba->n", jac, jac)
        if residuals is not None:
            left = operators.divergence(pairs, u, volume, correction) - target
            kind_j = pairs.gather(state.kind)

            def has(kind):
                return jnp.any(pairs.mask & (kind_j == kind), axis=1)

            sdf = solids.sdf[0]  # the cylinder; > 0 inside
            body = fluid & (sdf > -3.0 * config.dx)
            walls = fluid & ~body & has(Kind.WALL)
            masks = (body, walls, fluid & has(Kind.INFLOW), fluid & has(Kind.OUTFLOW))
            interior = fluid & ~jnp.any(pairs.mask & ~pairs.gather(fluid), axis=1)
            rms = [
                jnp.sqrt(jnp.sum(jnp.where(m, left**2, 0.0)) / jnp.maximum(jnp.sum(m), 1))
                for m in (*masks, interior)
            ]
            jax.debug.callback(lambda *v: residuals.append([float(x) for x in v]), *rms)
        if extra:
            nbrs = neighbors.find_neighbors(config, state.position, state.active)
            lap_coeff = operators.laplacian_coefficients(config, pairs, volume)
            rho_model = state.mass / volume
            neumann = state.is_wall | (state.kind == Kind.INFLOW)
            for _ in range(extra):
                div = operators.divergence(pairs, u, volume, correction) - target
                dp, _ = pressure.solve_pressure(
                    pairs,
                    lap_coeff,
                    volume,
                    rho0 / dt * div,
                    unknown=fluid,
                    x0=jnp.zeros_like(p),
                    tol=config.cg_tol,
                    maxiter=config.cg_maxiter,
                    **integrate.pressure_rows(config, state, nbrs),
                )
                dp = boundaries.extrapolate_wall_pressure(
                    pairs, dp, rho_model, fluid, neumann, None
                )
                a = operators.pressure_acceleration(
                    config, pairs, dp, rho_model, state.mass, correction, params.gradient_blend
                )
                u = jnp.where(fluid[:, None], u + dt * a, u)
                p = jnp.where(fluid, p + dp, p)
        return original(config, state, pairs, solids, params, volume, correction, lap, u, p)

    integrate.shift_particles = shift_particles


def one_row(resolution: int, cfl: float, projections: int) -> dict:
    """One run in this process; the residuals are measured where ``projections`` is 1."""
    import jaxsph

    jax.config.update("jax_enable_x64", True)
    residuals = [] if projections == 1 else None
    with_extra_projections(projections - 1, residuals)
    start = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the row reports its status
        result = jaxsph.run(
            "cylinder",
            out_dir=None,
            throw=False,
            resolution=resolution,
            cfl=cfl,
            snapshots=0,
            **CASE,
        )
    summary = result.summary
    row = {
        "cfl": cfl,
        "projections": projections,
        "status": summary["status"],
        "steps": summary["steps"],
        "wake_length_over_d": summary["metrics"].get("wake_length_over_d"),
        "wall_time_s": round(time.perf_counter() - start, 1),
    }
    if residuals:
        window = residuals[-round(len(residuals) * CASE["average_window"] / CASE["t_end"]) :]
        row["divergence_left"] = {
            name: sum(r[i] for r in window) / len(window) for i, name in enumerate(REGIONS)
        }
    return row


def table(record: dict) -> str:
    lines = [
        "| cfl | projections per step | per unit time (cfl 0.25 x 1 = 1) | L/D |",
        "|---|---|---|---|",
    ]
    for r in record["rows"]:
        per_time = r["projections"] * 0.25 / r["cfl"]
        ld = r["wake_length_over_d"]
        shown = f"{ld:.3f}" if ld is not None and r["status"] == "ok" else r["status"]
        lines.append(f"| {r['cfl']:g} | {r['projections']} | {per_time:g} | {shown} |")
    lines += ["", "| cfl | " + " | ".join(REGIONS) + " |", "|---" * (len(REGIONS) + 1) + "|"]
    for r in record["rows"]:
        if "divergence_left" in r:
            cells = " | ".join(f"{r['divergence_left'][k]:.4f}" for k in REGIONS)
            lines.append(f"| {r['cfl']:g} | {cells} |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--resolution", type=int, default=5)
    parser.add_argument("--table", action="store_true", help="print the record's tables")
    parser.add_argument("--one", nargs=2, metavar=("CFL", "P"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.resolution < 4:
        parser.error(f"--resolution must be >= 4; got {args.resolution}")
    out = RESULTS / f"projection_count_dx{args.resolution}.json"
    if args.one:
        print(json.dumps(one_row(args.resolution, float(args.one[0]), int(args.one[1]))))
        return
    if args.table:
        print(table(json.loads(out.read_text())))
        return
    from jaxsph import io

    record = {**io.code_version(), "resolution": args.resolution, "case": CASE, "rows": []}
    for cfl, projections in ROWS:
        done = subprocess.run(
            [
                sys.executable,
                __file__,
                "--resolution",
                str(args.resolution),
                "--one",
                str(cfl),
                str(projections),
            ],
            check=True,
            capture_output=True,
            text=True,
        )
        row = json.loads(done.stdout.strip().splitlines()[-1])
        print(json.dumps(row), flush=True)
        record["rows"].append(row)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(record, indent=1) + "\n")
    print(table(record))


if __name__ == "__main__":
    main()
