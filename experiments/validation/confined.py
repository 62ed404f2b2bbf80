"""The confined cylinder benchmark of Schaefer & Turek (1996), cases 2D-1 and 2D-2, rerun from
stored run data.

Geometry of the benchmark in diameters: a channel 4.1 D wide and 22 D long, the cylinder's
centre 2 D from the inflow and 0.05 D below the centreline (blockage 0.244), no-slip sides, a
parabolic inflow of mean speed U; Re = U D / nu. 2D-1 is Re 20 (steady), 2D-2 Re 100
(periodic). Reference ranges: ``jaxsph/data/schafer_turek_1996.csv``.

    python experiments/validation/confined.py run --resolution 10 [--re 20 100] [--runs DIR]
        # runs the rows (run folders under DIR, default experiments/results/confined_runs/),
        # stores each summary.json with the command, the machine and the window's force
        # peaks as docs/figures/confined/dx{res}_re{re}.json, then prints the table
        # --set KEY=VALUE adds a parameter to every row (use another --store for such rows)
    python experiments/validation/confined.py table [--store DIR]
        # the markdown table of docs/validation/cylinder.md from the stored records only
    python experiments/validation/confined.py peaks [--runs DIR] [--store DIR]
        # recompute the stored records' window peaks from their run folders

The runs filter the forces over 0.25 D/U (not the scene's default 1 D/U, which would scale
the 2D-2 lift, St 0.3, by 0.86); C_D max and C_L max are the means of each lift period's
maxima over the averaging window (``window_peaks``).
Where three or more resolutions are stored, each quantity is extrapolated to dx -> 0 from the
three finest by Richardson's rule with their observed order (left empty where they are not
monotone).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import pathlib
import sys

import jax
import numpy as np

from jaxsph import io, plotting, scenes
from jaxsph.cli import parse_assignments
from jaxsph.scenes import cylinder

HERE = pathlib.Path(__file__).resolve().parent
ROOT = HERE.parent.parent
STORE = ROOT / "docs" / "figures" / "confined"
RUNS = ROOT / "experiments" / "results" / "confined_runs"


def _neighbour(name: str):
    """A script of this folder, imported by path."""
    spec = importlib.util.spec_from_file_location(name, HERE / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


headline = _neighbour("headline")  # run_row, machine_text

BENCHMARK_CHANNEL = {
    "width": 4.1,
    "upstream": 2.0,
    "downstream": 20.0,
    "center_offset": -0.05,
    "inflow_profile": "parabolic",
    "sides": "no_slip",
    "force_filter": 0.25,
}
CASES = {
    20.0: {"t_end": 30.0, "average_window": 10.0},  # 2D-1, steady
    100.0: {"kick": 1.0, "t_end": 40.0, "average_window": 20.0},  # 2D-2, about 6 periods
}
RESOLUTIONS = (5, 10, 15, 20)


def row_params(resolution: int, re: float, extra: dict | None = None) -> dict:
    """The ``jaxsph run cylinder`` parameters of one row (``extra``: more ``--set`` values)."""
    return {"resolution": resolution, "re": re, **BENCHMARK_CHANNEL, **CASES[re], **(extra or {})}


PEAK_FILTER = 0.5  # D/U: the running mean of the peaks' force series (see window_peaks)


def window_peaks(run_dir: pathlib.Path, summary: dict) -> dict:
    """C_D max and C_L max over the averaging window as the means over its complete lift
    periods (between up-crossings of the mean by the lift smoothed over 1 D/U) of each
    period's maxima, from the run's
    history.h5 with the forces smoothed over ``PEAK_FILTER`` (a window's single maximum would
    pick the largest of the particle noise; the running mean scales a sinusoid at St 0.3 by
    0.96); and the recirculation length of the window-averaged centreline
    (``cylinder.wake_length``; the summary reports it only for a run it calls steady, and at
    D/dx 5 the lightly filtered lift noise crosses the regime's threshold)."""
    history = io.read_history(run_dir / "history.h5")
    params = summary["params"]
    config = scenes.build("cylinder", params).config
    cd_p, cd_v, cl = (
        np.asarray(c)
        for c in cylinder.force_coefficients(
            history, dt=summary["dt"], force_filter=PEAK_FILTER, scale=cylinder.FORCE_SCALE
        )
    )
    time = np.asarray(history["time"])
    inside = time >= time[-1] - params["average_window"]
    cd, lift = (cd_p + cd_v)[inside], cl[inside]
    # the periods from the lift smoothed over 1 D/U, which the particle noise does not cross
    _, _, slow = cylinder.force_coefficients(
        history, dt=summary["dt"], force_filter=1.0, scale=cylinder.FORCE_SCALE
    )
    centred = np.asarray(slow)[inside] - lift.mean()
    up = np.flatnonzero((centred[:-1] < 0) & (centred[1:] >= 0))
    periods = list(zip(up[:-1], up[1:], strict=True))
    length = cylinder.wake_length(time, history, config, params["average_window"])
    return {
        "recirculation_over_d": None if np.isnan(length) else float(length),
        "periods": len(periods),
        "cd_max": float(np.mean([cd[a:b].max() for a, b in periods])) if periods else None,
        "cl_max": float(np.mean([lift[a:b].max() for a, b in periods])) if periods else None,
    }


def run(
    resolution: int, re: float, runs: pathlib.Path, store: pathlib.Path, extra: dict | None = None
) -> dict:
    """Run one row, store its record (``headline.run_row``) with the window's peaks as
    ``store/dx{res}_re{re}.json``."""
    name = f"dx{resolution}_re{re:g}"
    record = headline.run_row(row_params(resolution, re, extra), runs=runs, store=store, name=name)
    record["peaks"] = window_peaks(runs / name, record)
    (store / f"{name}.json").write_text(json.dumps(record, indent=1) + "\n")
    return record


# ---- the table ----------------------------------------------------------------------------


def reference() -> dict[tuple[float, str], tuple[float, float]]:
    """{(Re, quantity): (lower, upper)} of the benchmark's reference ranges."""
    return {
        (float(r["Re"]), r["quantity"]): (float(r["lower"]), float(r["upper"]))
        for r in plotting.reference_rows("schafer_turek_1996.csv")
    }


def quantities(record: dict) -> dict[str, float | None]:
    """The benchmark's quantities of one stored record."""
    metrics, peaks = record["metrics"], record["peaks"]
    if float(record["params"]["re"]) == 20.0:
        return {
            "cd": metrics["cd_mean"],
            "cl": metrics["cl_mean"],
            "recirculation_over_d": peaks["recirculation_over_d"],
        }
    return {"cd_max": peaks["cd_max"], "cl_max": peaks["cl_max"], "strouhal": metrics["strouhal"]}


def richardson(dx: list[float], values: list[float]) -> float | None:
    """The dx -> 0 limit of q = q0 + C dx^p through the three finest levels (dx descending),
    the order p solved from their differences (the levels need not refine by equal ratios),
    or None where the differences change sign or do not shrink, or where the limit has the
    other sign than the finest level (a quantity in the noise, like the Re 20 lift)."""
    if len(values) < 3 or any(v is None for v in values[-3:]):
        return None
    (h1, h2, h3), (q1, q2, q3) = dx[-3:], values[-3:]
    d1, d2 = q2 - q1, q3 - q2
    if d1 == 0 or d2 / d1 <= 0 or abs(d2) >= abs(d1):
        return None

    def excess(p):  # zero where (h1^p - h2^p) / (h2^p - h3^p) matches d1 / d2
        return (h1**p - h2**p) / (h2**p - h3**p) - d1 / d2

    low, high = 0.05, 8.0
    if excess(low) * excess(high) > 0:
        return None
    for _ in range(100):
        mid = 0.5 * (low + high)
        low, high = (mid, high) if excess(low) * excess(mid) > 0 else (low, mid)
    p = 0.5 * (low + high)
    limit = q3 - (q2 - q3) / (h2**p - h3**p) * h3**p
    return limit if limit * q3 > 0 else None


def markdown(store: pathlib.Path) -> str:
    """The table: each quantity per D/dx, the extrapolation and the reference range."""
    records = [json.loads(p.read_text()) for p in sorted(store.glob("*.json"))]
    if not records:
        raise SystemExit(f"{store}: no stored rows (*.json); run `confined.py run` first")
    refs = reference()
    lines = []
    for re in sorted({float(r["params"]["re"]) for r in records}):
        rows = sorted(
            (r for r in records if float(r["params"]["re"]) == re),
            key=lambda r: r["params"]["resolution"],
        )
        resolutions = [r["params"]["resolution"] for r in rows]
        header = ["quantity", *(f"D/dx {n}" for n in resolutions), "extrapolated", "reference"]
        lines += [
            f"Re {re:g}:",
            "",
            "| " + " | ".join(header) + " |",
            "|" + "---|" * len(header),
        ]
        per_row = [quantities(r) for r in rows]
        for name in per_row[0]:
            values = [q[name] for q in per_row]
            limit = richardson([1.0 / n for n in resolutions], values)
            low, high = refs[re, name]
            cells = [
                name,
                *("-" if v is None else f"{v:.4g}" for v in values),
                "-" if limit is None else f"{limit:.4g}",
                f"{low:g}-{high:g}",
            ]
            lines.append("| " + " | ".join(cells) + " |")
        drift = [100.0 * r["metrics"]["fluid_count_drift"] for r in rows]
        lines.append(
            "| fluid count drift (%) | " + " | ".join(f"{d:+.2f}" for d in drift) + " | | |"
        )
        lines.append("")
    commits = sorted({f"{r['commit'][:7]}{'-dirty' if r['commit_dirty'] else ''}" for r in records})
    first = records[0]
    lines.append(
        f"Measured on: {headline.machine_text(first['machine'])}, "
        f"{first['params']['precision']}; commit {', '.join(commits)}."
    )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    """``run`` and ``table`` (see the module docstring)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    commands = parser.add_subparsers(dest="command", required=True)
    go = commands.add_parser("run", help="run rows and store their records")
    go.add_argument("--resolution", type=int, nargs="+", default=[10], choices=RESOLUTIONS)
    go.add_argument("--re", type=float, nargs="+", default=sorted(CASES), choices=sorted(CASES))
    go.add_argument("--runs", type=pathlib.Path, default=RUNS, help="run folders go here")
    go.add_argument(
        "--set", action="append", default=[], metavar="KEY=VALUE", help="another parameter"
    )
    show = commands.add_parser("table", help="the markdown table from stored records")
    again = commands.add_parser("peaks", help="recompute the stored records' peaks from --runs")
    again.add_argument("--runs", type=pathlib.Path, default=RUNS, help="the rows' run folders")
    for sub in (go, show, again):
        sub.add_argument("--store", type=pathlib.Path, default=STORE, help="stored records")
    args = parser.parse_args(argv)
    if args.command == "run":
        for resolution in args.resolution:
            for re in args.re:
                record = run(resolution, re, args.runs, args.store, parse_assignments(args.set))
                print(
                    f"Re {re:g}, D/dx {resolution}: status {record['status']}, "
                    f"{record['steps']} steps in {record['wall_time_s']:.0f} s",
                    flush=True,
                )
    if args.command == "peaks":
        for path in sorted(args.store.glob("*.json")):
            record = json.loads(path.read_text())
            record["peaks"] = window_peaks(args.runs / path.stem, record)
            path.write_text(json.dumps(record, indent=1) + "\n")
    print(markdown(args.store))


if __name__ == "__main__":
    jax.config.update("jax_enable_x64", True)
    main(sys.argv[1:])
