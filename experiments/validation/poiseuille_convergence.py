"""Start-up Poiseuille flow against the series solution: both no-slip models, two resolutions,
both Laplacian renormalisations (``laplacian_moment``), the transient (t = 1) and the steady
state (t = 10 = Re).

Each row is ``jaxsph run poiseuille --set nx=NX --set no_slip=MODEL --set t_end=T --set
laplacian_moment=M``; the error is ``u_linf_error_over_umax``. Stores the rows with the commit
in docs/figures/poiseuille_convergence.json (``--store``) and prints the markdown table of
docs/validation/core.md; ``--table`` prints it from the stored record alone.

    python experiments/validation/poiseuille_convergence.py          # about 4 min on 2 cores
    python experiments/validation/poiseuille_convergence.py --table
"""

from __future__ import annotations

import argparse
import json
import pathlib
import subprocess
import warnings

import jax

from jaxsph import driver, scenes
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
    args = parser.parse_args(argv)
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
