"""Fluid budget of the cylinder channel: how far the fluid count strays from its initial value.

Runs the cylinder scene for each combination of D/dx x ``inflow_profile`` x ``sides`` x Re x
``alpha`` (the PPE's density relaxation; default: the scene's) in a confined channel (width
4.1 D, upstream 2 D, downstream 8 D, centre 0.05 D below the centreline, 100 D/U) and records,
relative to the initial fluid count N0: the lowest, highest and final raw count, and
``fluid_count_drift``, the 1-D/U running mean farthest from N0 (``cylinder.fluid_budget``).
Writes experiments/results/fluid_budget.json (``--out``); ``--table FILE ...`` prints the
markdown matrix of docs/validation/reliability.md from stored files instead (the stored ones:
docs/figures/fluid_budget/*.json).

    python experiments/studies/fluid_budget.py                       # D/dx 5, Re 20 100 200
    python experiments/studies/fluid_budget.py --resolution 10 --re 100
    python experiments/studies/fluid_budget.py --alpha 0 --re 40 --set width=10 --set upstream=4
    python experiments/studies/fluid_budget.py --table docs/figures/fluid_budget/*.json
"""

from __future__ import annotations

import argparse
import itertools
import json
import pathlib
import subprocess
import sys
import time
import warnings

import jax
import numpy as np

from jaxsph import driver, health, scenes
from jaxsph.cli import parse_assignments
from jaxsph.diagnostics import MeasurementWarning

jax.config.update("jax_enable_x64", True)  # float64, the default precision, needs it

RESULTS = pathlib.Path(__file__).parents[1] / "results"
CONFINED = {
    "width": 4.1,
    "upstream": 2.0,
    "downstream": 8.0,
    "center_offset": -0.05,
    "t_end": 100.0,
    "snapshots": 0,
}


def budget_row(overrides: dict) -> dict:
    """One run's fluid counts relative to its initial count (percent)."""
    start = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MeasurementWarning)
        result = driver.simulate(scenes.build("cylinder", overrides), throw=False)
    count = np.asarray(result.history["n_fluid"])
    n0 = result.summary["fluid_particles"]
    metrics = result.summary["metrics"]

    def percent(n):
        return round(100.0 * (float(n) / n0 - 1.0), 2)

    return {
        **{k: overrides[k] for k in ("resolution", "inflow_profile", "sides", "re")},
        "alpha": result.summary["params"]["alpha"],
        "budget_relaxation": result.summary["params"]["budget_relaxation"],
        "shifting_model": result.summary["params"]["shifting_model"],
        "shifting_clumping": result.summary["params"]["shifting_clumping"],
        "status": result.summary["status"][:60],
        "n0": n0,
        "min_pct": percent(count.min()),
        "max_pct": percent(count.max()),
        "final_pct": percent(count[-1]),
        "drift_1du_pct": None
        if "fluid_count_drift" not in metrics
        else round(100.0 * metrics["fluid_count_drift"], 2),
        "cd_mean": metrics.get("cd_mean"),
        "wall_s": round(time.perf_counter() - start, 1),
    }


# a row's case
KEY = ("resolution", "inflow_profile", "sides", "re", "alpha", "budget_relaxation", "shift")


def shift_label(row: dict) -> str:
    """The row's shift: ``xu``, ``fickian`` or ``fickian, R 0.05`` (the anti-clumping term);
    records from before the shift was recorded ran with Xu's."""
    model = row.get("shifting_model", "xu")
    clumping = row.get("shifting_clumping", 0.0)
    return f"{model}, R {clumping:g}" if clumping else model


def markdown(files: list[pathlib.Path]) -> str:
    """One line per (inflow, sides, Re, alpha, budget_relaxation, shift) with min / max / final
    and the drift per D/dx."""
    stored = [json.loads(pathlib.Path(f).read_text()) for f in files]
    rows = [row | {"shift": shift_label(row)} for data in stored for row in data["rows"]]
    resolutions = sorted({row["resolution"] for row in rows})
    cases = sorted(
        {tuple(r[k] for k in KEY[1:]) for r in rows},
        key=lambda c: (c[5], c[3], c[4], c[0] != "uniform", c[1], c[2]),
    )
    header = ["inflow", "sides", "Re", "alpha", "budget", "shift"]
    for n in resolutions:
        header += [f"D/dx {n}: min / max / final", "drift"]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for case in cases:
        cells = [case[0], case[1].replace("_", "-"), *(f"{v:g}" for v in case[2:5]), case[5]]
        for n in resolutions:
            match = [r for r in rows if tuple(r[k] for k in KEY) == (n, *case)]
            if not match:
                cells += ["", ""]
                continue
            r = match[0]
            cells.append(f"{r['min_pct']:+.2f} / {r['max_pct']:+.2f} / {r['final_pct']:+.2f}")
            cells.append("-" if r["drift_1du_pct"] is None else f"{r['drift_1du_pct']:+.2f}")
            stop = health.stopped_at(r["status"])
            if stop:  # the drift is of the whole run, so there is none
                cells[-1] = f"stops at t = {stop[1]:.3g}"
            elif not r["status"].startswith("ok"):
                cells[-1] += f" ({r['status']})"
        lines.append("| " + " | ".join(cells) + " |")
    commits = sorted({data["commit"] for data in stored})
    lines.append("")
    lines.append(f"Counts in % of N0; commit {', '.join(commits)}.")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--set", action="append", default=[], metavar="K=V")
    parser.add_argument("--profiles", nargs="+", default=["uniform", "parabolic"])
    parser.add_argument("--sides", nargs="+", default=["free_slip", "no_slip", "periodic"])
    parser.add_argument("--resolution", nargs="+", type=int, default=[5])
    parser.add_argument("--re", nargs="+", type=float, default=[20.0, 100.0, 200.0])
    parser.add_argument("--alpha", nargs="+", type=float, default=[None])
    parser.add_argument("--out", default=str(RESULTS / "fluid_budget.json"))
    parser.add_argument("--table", nargs="+", type=pathlib.Path, metavar="FILE")
    args = parser.parse_args()
    if args.table:
        print(markdown(args.table))
        return
    base = CONFINED | parse_assignments(args.set)
    rows = []
    for resolution, profile, sides, re, alpha in itertools.product(
        args.resolution, args.profiles, args.sides, args.re, args.alpha
    ):
        overrides = base | {
            "resolution": resolution,
            "inflow_profile": profile,
            "sides": sides,
            "re": re,
        }
        if alpha is not None:
            overrides["alpha"] = alpha
        rows.append(budget_row(overrides))
        print(json.dumps(rows[-1]), flush=True)
    commit = subprocess.run(
        ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=False
    ).stdout.strip()
    out = pathlib.Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    command = "python experiments/studies/fluid_budget.py " + " ".join(sys.argv[1:])
    record = {"commit": commit, "command": command.strip(), "base": base, "rows": rows}
    out.write_text(json.dumps(record, indent=1))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
