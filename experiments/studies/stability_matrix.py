"""Stability matrix: which settings run to the end and which stop, with what
diagnostic, at which step.

One factor at a time around a base configuration, plus the extremes: Re, alpha, shifting,
gradient model, precision, time-step factor, resolution and kernel, for the Taylor-Green
vortex (nx 32, t = 1; Re 1 to t = 0.1 because of its viscous time step) and the cylinder
(D/dx 6 to 10, short channel, t = 20). Every run uses ``throw=False``; a run either ends
``ok`` or its summary carries the diagnosed stop. Writes experiments/results/stability.csv and
prints a Markdown table.

    python experiments/studies/stability_matrix.py            # all (~30 min on 2 cores)
    python experiments/studies/stability_matrix.py --only taylor-green
    python experiments/studies/stability_matrix.py --table docs/figures/stability_taylor-green.csv
        # the markdown table of docs/validation/reliability.md from stored CSVs
"""

from __future__ import annotations

import argparse
import csv
import math
import pathlib
import time

import jax
import numpy as np

import jaxsph
from jaxsph import health

jax.config.update("jax_enable_x64", True)  # float64, the default precision, needs it

RESULTS = pathlib.Path(__file__).parents[1] / "results"
TGV = {"nx": 32, "t_end": 1.0, "snapshots": 0}
CYL = {
    "resolution": 6,
    "upstream": 3.0,
    "downstream": 8.0,
    "width": 6.0,
    "t_end": 20.0,
    "snapshots": 0,
    "re": 100.0,
}


def tgv_cases():
    yield {}
    for re in (1.0, 10.0, 1000.0, 1e4, 1e5):
        yield {"re": re, **({"t_end": 0.1} if re < 10 else {})}
    for alpha in (0.01, 0.1, 1.0):
        yield {"alpha": alpha}
    for model in ("sum", "difference", "blend"):
        yield {"gradient_model": model}
        yield {"gradient_model": model, "shifting": False}
    yield {"shifting": False}
    yield {"shift_coefficient": 1.0}
    yield {"shifting_model": "fickian"}
    for cfl in (0.5, 1.0):
        yield {"cfl": cfl}
        yield {"cfl": cfl, "precision": "float32"}
    yield {"precision": "float32"}
    yield {"precision": "float32", "re": 1e4}
    for kernel in ("cubic_spline", "quintic_spline"):
        yield {"kernel": kernel}
    yield {"h_over_dx": 1.0}
    yield {"h_over_dx": 2.0, "max_neighbors": 64}
    yield {"nx": 8}
    yield {"nx": 100}
    yield {"re": 1e4, "shifting": False, "gradient_model": "sum"}


def cylinder_cases():
    yield {}
    yield {"re": 1.0}
    yield {"re": 20.0}
    yield {"re": 200.0}
    yield {"re": 1000.0}
    yield {"shifting_model": "xu"}
    yield {"shifting_model": "xu", "re": 1000.0}
    yield {"shift_coefficient": 0.05}
    yield {"shift_coefficient": 1.0}
    yield {"gradient_model": "sum", "shifting": False}
    yield {"gradient_model": "sum"}
    yield {"gradient_model": "difference"}
    yield {"shifting": False}
    yield {"alpha": 0.1}
    yield {"alpha": 1.0}
    yield {"no_slip": "pseudo"}
    yield {"precision": "float32"}
    yield {"cfl": 0.5}
    yield {"resolution": 5}
    yield {"resolution": 10}


def run(scene: str, base: dict, case: dict) -> dict:
    start = time.perf_counter()
    try:
        result = jaxsph.run(scene, throw=False, **{**base, **case})
    except jaxsph.ParameterError as err:
        return {"scene": scene, "case": _label(case), "status": f"refused: {err}"}
    s = result.summary
    history = result.history
    return {
        "scene": scene,
        "case": _label(case),
        "particles": s["particles"],
        "steps": s["steps"],
        "planned_steps": result.scene.n_steps,
        "t_end": round(s["t_end"], 4),
        "status": s["status"],
        "density_error_max": s["density_error_max"],
        "cg_residual_max": s["cg_residual_max"],
        "max_speed_max": float(np.max(history["max_speed"])),
        "wall_s": round(time.perf_counter() - start, 1),
    }


def _label(case: dict) -> str:
    return ", ".join(f"{k}={v:g}" if isinstance(v, float) else f"{k}={v}" for k, v in case.items())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", choices=("taylor-green", "cylinder"))
    parser.add_argument("--table", nargs="+", type=pathlib.Path, metavar="CSV")
    args = parser.parse_args()
    if args.table:
        print(markdown([row for path in args.table for row in csv.DictReader(path.open())]))
        return
    plan = []
    if args.only in (None, "taylor-green"):
        plan += [("taylor-green", TGV, c) for c in tgv_cases()]
    if args.only in (None, "cylinder"):
        plan += [("cylinder", CYL, c) for c in cylinder_cases()]
    rows = []
    RESULTS.mkdir(exist_ok=True)
    path = RESULTS / (f"stability_{args.only}.csv" if args.only else "stability.csv")
    for scene, base, case in plan:
        rows.append(run(scene, base, case))
        print(rows[-1], flush=True)
        keys = list(dict.fromkeys(k for r in rows for k in r))
        with path.open("w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=keys)
            writer.writeheader()
            writer.writerows(rows)
    print()
    print(markdown(rows))
    print(f"wrote {path}")


# the diagnoses of a stopped run's status, in the table's words
DIAGNOSES = (
    ("non-finite", "non-finite values"),
    ("Poisson solve did not reach", "CG not converged"),
    ("summation density", "density error"),
    ("left the fluid region", "particle left the domain"),
    ("neighbour", "neighbour overflow"),
)


def outcome(status: str) -> str:
    """``ok``, or where the run stopped and the diagnoses of its status."""
    stop = health.stopped_at(status)
    if stop is None:
        return status
    found = "; ".join(label for key, label in DIAGNOSES if key in status)
    return f"stopped at step {stop[0]} (t = {stop[1]:.3g}): {found or status}"


def markdown(rows: list[dict]) -> str:
    """One line per run: steps taken / planned, outcome, the largest density error and CG
    residual."""
    lines = [
        "| scene | case (vs base) | steps | outcome | max density error | max CG residual |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        steps = f"{r.get('steps', '-')}/{r.get('planned_steps', '-')}"
        density = float(r.get("density_error_max") or math.nan)
        cg = float(r.get("cg_residual_max") or math.nan)
        lines.append(
            f"| {r['scene']} | {r['case'] or 'base'} | {steps} | {outcome(r['status'])} | "
            f"{density:.2g} | {cg:.2g} |"
        )
    return "\n".join(lines)


if __name__ == "__main__":
    main()
