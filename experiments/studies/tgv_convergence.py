"""Convergence of the Taylor-Green vortex (Re 100, t = 1) with resolution, and what limits it.

For each variant (scene parameters on top of the defaults) and each nx this runs
``jaxsph run taylor-green --set nx=NX ...`` and records the signed errors at t = 1: of
max |u| against its initial value times the analytic decay, of the kinetic energy (KE), and the
velocity L2 error; the observed order between successive nx is log2(e(nx) / e(2 nx)) of the
unsigned errors. A positive signed error is too slow a decay (under-dissipation). Writes
experiments/results/tgv_convergence.json (and ``--name``).

    python experiments/studies/tgv_convergence.py                       # nx 25, 50, 100, 200
    python experiments/studies/tgv_convergence.py --nx 50 100 --variant viscous_order=2 \
        --variant viscous_order=2,cfl=0.0625
"""

from __future__ import annotations

import argparse
import json
import math
import pathlib
import subprocess
import time

import jax
import numpy as np

from jaxsph import driver, scenes
from jaxsph.cli import parse_assignments
from jaxsph.scenes.taylor_green import kinetic_energy_error

jax.config.update("jax_enable_x64", True)  # float64, the default precision, needs it

RESULTS = pathlib.Path(__file__).parents[1] / "results"


def signed_errors(nx: int, overrides: dict) -> dict:
    start = time.perf_counter()
    scene = scenes.build("taylor-green", {"nx": nx, "snapshots": 0, **overrides})
    result = driver.simulate(scene)
    re = scene.values["re"]
    fluid0, fluid = np.asarray(scene.state.is_fluid), np.asarray(result.final.is_fluid)
    speed0 = np.linalg.norm(np.asarray(scene.state.velocity)[fluid0], axis=-1).max()
    speed = np.linalg.norm(np.asarray(result.final.velocity)[fluid], axis=-1).max()
    exact = speed0 * math.exp(-8 * math.pi**2 * float(result.final.time) / re)
    return {
        "nx": nx,
        "steps": result.summary["steps"],
        "dt": result.summary["dt"],
        "u_max_signed_percent": round(100 * (speed / exact - 1), 4),
        "ke_signed_percent": round(
            100 * float(kinetic_energy_error(scene.state, result.final, re)), 4
        ),
        "l2_percent": round(100 * result.summary["metrics"]["velocity_l2_rel_error"], 4),
        "wall_time_s": round(time.perf_counter() - start, 1),
    }


def with_orders(rows: list[dict]) -> list[dict]:
    for coarse, fine in zip(rows, rows[1:], strict=False):
        if fine["nx"] == 2 * coarse["nx"]:
            for key in ("u_max_signed_percent", "ke_signed_percent", "l2_percent"):
                a, b = abs(coarse[key]), abs(fine[key])
                fine[f"order_{key.split('_percent')[0]}"] = (
                    round(math.log2(a / b), 2) if a > 0 and b > 0 else None
                )
    return rows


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
    parser.add_argument("--name", default="tgv_convergence")
    args = parser.parse_args()
    commit = subprocess.run(
        ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=False
    ).stdout.strip()
    record = {"commit": commit, "variants": {}}
    for variant in args.variant or [""]:
        overrides = parse_assignments([v for v in variant.split(",") if v])
        rows = []
        for nx in args.nx:
            rows.append(signed_errors(nx, overrides))
            print(variant or "defaults", json.dumps(rows[-1]), flush=True)
        record["variants"][variant or "defaults"] = with_orders(rows)
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / f"{args.name}.json").write_text(json.dumps(record, indent=1))
    for name, rows in record["variants"].items():
        print(f"\n{name}")
        for row in rows:
            print("  ", row)


if __name__ == "__main__":
    main()
