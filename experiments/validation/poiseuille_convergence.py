"""Start-up Poiseuille flow against the series solution: both no-slip models, two resolutions,
both Laplacian renormalisations (``laplacian_moment``), the transient (t = 1) and the steady
state (t = 10 = Re).

Each row is ``jaxsph run poiseuille --set nx=NX --set no_slip=MODEL --set t_end=T --set
laplacian_moment=M``; the error is ``u_linf_error_over_umax``. Stores the rows with the commit
in docs/figures/poiseuille_convergence.json (``--store``) and prints the markdown table of
docs/validation/core.md; ``--table`` prints it from the stored record alone.

    python experiments/validation/poiseuille_convergence.py          # about 4 min on 2 cores
    python experiments/validation/poiseuille_convergence.py --table
    python experiments/validation/poiseuille_convergence.py --operator
        # each row's Laplacian of the exact steady profile on the particles at t = 10 (nx 20)
"""

from __future__ import annotations

import argparse
import json
import pathlib
import subprocess
import warnings

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from jaxsph import bench, boundaries, driver, integrate, scenes
from jaxsph.diagnostics import MeasurementWarning

jax.config.update("jax_enable_x64", True)  # float64, the default precision, needs it

STORE = pathlib.Path(__file__).parents[2] / "docs" / "figures" / "poiseuille_convergence.json"
MOMENTS = ("tensor", "trace")
MODELS = ("proper", "pseudo")
RESOLUTIONS = (20, 40)
TIMES = (1.0, 10.0)


def run_rows() -> list[dict]:
    rows = []
    for moment in MOMENTS:
        for model in MODELS:
            for nx in RESOLUTIONS:
                for t_end in TIMES:
                    values = {
                        "nx": nx,
                        "no_slip": model,
                        "t_end": t_end,
                        "laplacian_moment": moment,
                        "snapshots": 0,
                    }
                    with warnings.catch_warnings():
                        warnings.simplefilter("ignore", MeasurementWarning)
                        result = driver.simulate(scenes.build("poiseuille", values))
                    metrics = result.summary["metrics"]
                    row = {
                        "laplacian_moment": moment,
                        "no_slip": model,
                        "nx": nx,
                        "t_end": t_end,
                        "steps": result.summary["steps"],
                        "u_linf_error_over_umax": metrics["u_linf_error_over_umax"],
                        "centreline_u_over_umax": metrics["centreline_u_over_umax"],
                    }
                    print(json.dumps(row), flush=True)
                    rows.append(row)
    return rows


def row_laplacians(moment: str) -> list[tuple[float, float]]:
    """(row height, <lap u_exact> / lap u_exact) of the lower half's rows at t = 10 (nx 20),
    u_exact = 4 y (1 - y) the steady profile and the walls through the no-slip model: how far
    the scene's viscous operator is from reproducing the profile's curvature."""
    values = {"nx": 20, "snapshots": 0, "laplacian_moment": moment}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MeasurementWarning)
        scene = scenes.build("poiseuille", values)
        state = driver.simulate(scene).final
    config = scene.config
    _, pairs, _, coefficient = bench.kernel_inputs(config, state, scene.params)
    y = state.position[:, 1]
    profile = jnp.stack([4.0 * y * (1.0 - y), jnp.zeros_like(y)], -1)
    exact = eqx.tree_at(lambda s: s.velocity, state, profile)
    solids = boundaries.solid_geometry(config.solids, state.position)
    walls = boundaries.wall_pairs(config, exact, pairs, solids)
    terms = integrate.velocity_laplacian_terms(exact, pairs, coefficient, walls)
    lap = np.asarray(jnp.sum(terms, axis=1))[:, 0]
    fluid, y = np.asarray(state.is_fluid), np.asarray(y)
    rows = []
    for centre in (np.arange(10) + 0.5) * config.dx:
        near = fluid & (np.abs(y - centre) < 0.25 * config.dx)
        rows.append((float(centre), float(np.mean(lap[near]) / -8.0)))
    return rows


def markdown(record: dict) -> str:
    """Errors in % of u_max: one row per (moment, model, nx), columns t = 1 and t = 10."""
    cells: dict[tuple, dict] = {}
    for row in record["rows"]:
        key = (row["laplacian_moment"], row["no_slip"], row["nx"])
        cells.setdefault(key, {})[row["t_end"]] = row
    lines = [
        "| `laplacian_moment` | no-slip model | nx | t = 1 (transient) | t = 10 (steady) "
        "| steady centreline u / u_max |",
        "|---|---|---|---|---|---|",
    ]
    for (moment, model, nx), by_time in cells.items():
        transient, steady = by_time[1.0], by_time[10.0]
        lines.append(
            f"| {moment} | {model} | {nx} | {100 * transient['u_linf_error_over_umax']:.3f} % | "
            f"{100 * steady['u_linf_error_over_umax']:.3f} % | "
            f"{steady['centreline_u_over_umax']:.4f} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--table", action="store_true", help="print the stored record")
    parser.add_argument("--store", type=pathlib.Path, default=STORE)
    parser.add_argument("--operator", action="store_true", help="the rows' Laplacians only")
    args = parser.parse_args(argv)
    if args.operator:
        for moment in MOMENTS:
            cells = ", ".join(f"{y:.3f}: {ratio:.4f}" for y, ratio in row_laplacians(moment))
            print(f"{moment}: <lap u> / lap u by row height: {cells}")
        return
    if not args.table:
        commit = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=False
        ).stdout.strip()
        record = {"commit": commit, "rows": run_rows()}
        args.store.write_text(json.dumps(record, indent=1) + "\n")
    record = json.loads(args.store.read_text())
    print(f"commit {record['commit']}\n")
    print(markdown(record))


if __name__ == "__main__":
    main()
