"""Convergence of the Taylor-Green vortex (Re 100, t = 1) with resolution, and what limits it.

For each variant (scene parameters on top of the defaults) and each nx this runs
``jaxsph run taylor-green --set nx=NX ...`` and records the signed errors at t = 1: of
max |u| against its initial value times the analytic decay (``u_max``), of max |u| against the
exact field's largest speed at the final particle positions (``u_max_at_particles``, free of
the sampling offset), of the kinetic energy (KE), and the velocity L2 error; the observed order
between successive nx is log2(e(nx) / e(2 nx)) of the unsigned errors. A positive signed error
is too slow a decay (under-dissipation). ``--seeds`` repeats each row from initial states
perturbed by 1e-3 dx: the spread of a chaotic particle system's result. Writes
experiments/results/NAME.json; ``--store`` also writes the record there (the docs' tables come
from docs/figures/tgv_convergence.json), and ``--table`` prints a stored record as markdown.

    python experiments/studies/tgv_convergence.py                       # nx 25, 50, 100, 200
    python experiments/studies/tgv_convergence.py --nx 50 100 --variant viscous_order=2 \\
        --variant viscous_order=2,cfl=0.0625
    python experiments/studies/tgv_convergence.py --table docs/figures/tgv_convergence*.json
    python experiments/studies/tgv_convergence.py --operator --nx 25 50 100 200
        # the Laplacian's smoothing deficit on the vortex mode, on the initial lattice
"""

from __future__ import annotations

import argparse
import json
import math
import pathlib
import subprocess
import sys
import time

import jax
import numpy as np

from jaxsph import analytic, bench, driver, integrate, scenes
from jaxsph.cli import parse_assignments
from jaxsph.scenes.taylor_green import kinetic_energy_error

jax.config.update("jax_enable_x64", True)  # float64, the default precision, needs it

RESULTS = pathlib.Path(__file__).parents[1] / "results"


def signed_errors(nx: int, overrides: dict, seed: int | None = None) -> dict:
    start = time.perf_counter()
    scene = scenes.build("taylor-green", {"nx": nx, "snapshots": 0, **overrides})
    if seed is not None:
        scene = scenes.perturbed(scene, 1e-3, seed)
    result = driver.simulate(scene)
    re = scene.values["re"]
    fluid0, fluid = np.asarray(scene.state.is_fluid), np.asarray(result.final.is_fluid)
    speed0 = np.linalg.norm(np.asarray(scene.state.velocity)[fluid0], axis=-1).max()
    speed = np.linalg.norm(np.asarray(result.final.velocity)[fluid], axis=-1).max()
    t = float(result.final.time)
    exact = speed0 * math.exp(-8 * math.pi**2 * t / re)
    x = np.asarray(result.final.position)[fluid]
    exact_here = np.linalg.norm(analytic.taylor_green_velocity(x, t, re), axis=-1).max()
    return {
        "nx": nx,
        "seed": seed,
        "steps": result.summary["steps"],
        "dt": result.summary["dt"],
        "u_max_signed_percent": round(100 * (speed / exact - 1), 4),
        "u_max_at_particles_signed_percent": round(100 * (speed / exact_here - 1), 4),
        "ke_signed_percent": round(
            100 * float(kinetic_energy_error(scene.state, result.final, re)), 4
        ),
        "l2_percent": round(100 * result.summary["metrics"]["velocity_l2_rel_error"], 4),
        "wall_time_s": round(time.perf_counter() - start, 1),
    }


KEYS = ("u_max", "u_max_at_particles", "ke", "l2")


def laplacian_deficit(nx: int, overrides: dict) -> float:
    """1 - <lap_h u, u> / <lap u, u> for the vortex mode on the initial lattice: how much
    weaker than nabla^2 = -8 pi^2 the scene's viscous Laplacian acts on it (its smoothing
    error, second order in h); the decay rate is too slow by that fraction."""
    scene = scenes.build("taylor-green", {"nx": nx, "snapshots": 0, **overrides})
    config, state = scene.config, scene.state
    _, pairs, _, coefficient = bench.kernel_inputs(config, state, scene.params)
    _, lap = integrate.viscous_laplacian(config, state, pairs, coefficient, None)
    lap, u = np.asarray(lap), np.asarray(state.velocity)
    return float(1.0 - np.sum(lap * u) / np.sum(-8 * math.pi**2 * u * u))


def summarised(rows: list[dict]) -> dict:
    """Mean and standard deviation over the repeats of one nx (one row: its values)."""
    out = {"nx": rows[0]["nx"], "steps": rows[0]["steps"], "repeats": len(rows)}
    for key in KEYS:
        column = f"{key}_signed_percent" if key != "l2" else "l2_percent"
        values = np.array([r[column] for r in rows])
        out[key] = round(float(values.mean()), 4)
        out[f"{key}_sd"] = round(float(values.std(ddof=1)), 4) if len(rows) > 1 else None
    return out


def with_orders(rows: list[dict]) -> list[dict]:
    for coarse, fine in zip(rows, rows[1:], strict=False):
        if fine["nx"] == 2 * coarse["nx"]:
            for key in KEYS:
                a, b = abs(coarse[key]), abs(fine[key])
                fine[f"order_{key}"] = round(math.log2(a / b), 2) if a > 0 and b > 0 else None
    return rows


def markdown(record: dict) -> str:
    """The table of docs/validation/core.md: signed errors in %, mean +- sd where repeated."""

    def cell(row, key):
        sd = row.get(f"{key}_sd")
        return f"{row[key]:+.3f}" + (f" +- {sd:.3f}" if sd is not None else "")

    lines = [
        "| variant | nx | steps | u_max | u_max at the particles | kinetic energy | L2 |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, rows in record["variants"].items():
        for row in rows:
            l2 = f"{row['l2']:.3f}" + (f" +- {row['l2_sd']:.3f}" if row.get("l2_sd") else "")
            lines.append(
                f"| {name} | {row['nx']} | {row['steps']} | {cell(row, 'u_max')} | "
                f"{cell(row, 'u_max_at_particles')} | {cell(row, 'ke')} | {l2} |"
            )
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--nx", type=int, nargs="+", default=[25, 50, 100, 200])
    parser.add_argument(
        "--variant",
        action="append",
        default=None,
        metavar="A=1,B=2",
        help="scene parameters on top of the defaults (repeatable; default: the defaults)",
    )
    parser.add_argument("--seeds", type=int, nargs="+", default=None, help="perturbed repeats")
    parser.add_argument("--operator", action="store_true", help="the Laplacian's deficit only")
    parser.add_argument("--name", default="tgv_convergence")
    parser.add_argument("--store", type=pathlib.Path, default=None, help="also write here")
    parser.add_argument(
        "--table", type=pathlib.Path, nargs="+", default=None, help="print these records"
    )
    args = parser.parse_args()
    if args.table is not None:
        merged = {"variants": {}}
        for path in args.table:
            record = json.loads(path.read_text())
            print(f"{path.name}: commit {record['commit']}")
            for name, rows in record["variants"].items():
                merged["variants"].setdefault(name, []).extend(rows)
        for rows in merged["variants"].values():
            rows.sort(key=lambda row: row["nx"])
        print(markdown(merged))
        return
    if args.operator:
        for variant in args.variant or [""]:
            overrides = parse_assignments([v for v in variant.split(",") if v])
            for nx in args.nx:
                deficit = laplacian_deficit(nx, overrides)
                print(f"{variant or 'defaults'} nx {nx}: Laplacian deficit {100 * deficit:.4f} %")
        return
    commit = subprocess.run(
        ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=False
    ).stdout.strip()
    record = {"commit": commit, "command": " ".join(sys.argv), "variants": {}, "runs": {}}
    for variant in args.variant or [""]:
        name = variant or "defaults"
        overrides = parse_assignments([v for v in variant.split(",") if v])
        rows, runs = [], []
        for nx in args.nx:
            repeats = [signed_errors(nx, overrides, seed) for seed in args.seeds or [None]]
            for run in repeats:
                print(name, json.dumps(run), flush=True)
            runs += repeats
            rows.append(summarised(repeats))
        record["variants"][name] = with_orders(rows)
        record["runs"][name] = runs
    RESULTS.mkdir(parents=True, exist_ok=True)
    text = json.dumps(record, indent=1)
    (RESULTS / f"{args.name}.json").write_text(text)
    if args.store is not None:
        args.store.write_text(text)
    print(markdown(record))


if __name__ == "__main__":
    main()
