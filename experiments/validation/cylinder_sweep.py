"""Cylinder runs over Re for the seed's Figs. 3 and 4, with reference data.

For each Re and variant (no-slip model, resolution) this runs ``jaxsph run cylinder`` through
the Python API, appends a row to ``experiments/results/cylinder_sweep.csv`` (every metric of
summary.json plus the wall time) and plots L/D vs Re against the published wake lengths and
St vs Re against Williamson (1988), both read from the package data (``jaxsph/data/``,
``plotting.cylinder_validation``). Members run one after another (``jaxsph sweep`` runs them
as one vmapped program).

    python experiments/validation/cylinder_sweep.py --quick     # Re 20, 40, 100 at D/dx 6
    python experiments/validation/cylinder_sweep.py --re 20 40 100 --resolution 10
                        # 10 D up, 12 D down, 20 D wide (the defaults)
    python experiments/validation/cylinder_sweep.py --re 100 --upstream 5 --width 10
                        # 5 D + 12 D x 10 D
    python experiments/validation/cylinder_sweep.py --re 50 60 80 100 150 --resolution 6 \
        --no-slip proper pseudo --upstream 4 --downstream 8 --width 8 --name cylinder_dx6_shedding
    python experiments/validation/cylinder_sweep.py --re 100 --resolution 6 --set cfl=0.125 \
        --name dx6_cfl
    python experiments/validation/cylinder_sweep.py \
        --replot experiments/results/cylinder_{sweep,dx6}.csv \
        --name cylinder_validation                  # one plot of several result files
    python experiments/validation/cylinder_sweep.py --from-runs runs/re60 runs/re100 \
        --name long_channel
                        # rows from finished `jaxsph run cylinder` folders (e.g. resumed runs)

Each plotted variant is one resolution, no-slip model and channel (upstream + downstream x
width, in D): St and L/D depend on the channel as much as on the numerics.
"""

from __future__ import annotations

import argparse
import csv
import json
import pathlib
import time

import jax
import numpy as np

import jaxsph
from jaxsph.cli import parse_assignments
from jaxsph.plotting import CHANNEL

jax.config.update("jax_enable_x64", True)  # float64, the default precision, needs it

HERE = pathlib.Path(__file__).parent
RESULTS = HERE.parent / "results"


def make_row(params: dict, metrics: dict, **bookkeeping) -> dict:
    """One CSV row: the run's identity (Re, resolution, no-slip model, channel), its metrics
    and ``bookkeeping`` (status, steps, particles, wall time)."""
    row = {key: params[key] for key in ("re", "resolution", "no_slip", *CHANNEL)}
    return {**row, **metrics, **bookkeeping}


def summary_row(summary: dict, wall_time_s: float) -> dict:
    """The row of a cylinder run's summary.json."""
    return make_row(
        summary["params"],
        summary["metrics"],
        status=summary["status"],
        steps=summary["steps"],
        particles=summary["particles"],
        wall_time_s=round(wall_time_s, 1),
    )


def run_one(re: float, resolution: int, no_slip: str, extra: dict) -> dict:
    shedding = re >= 45
    params = {
        "re": re,
        "resolution": resolution,
        "no_slip": no_slip,
        "t_end": 120.0 if shedding else 60.0,
        "average_window": 40.0 if shedding else 10.0,
        **extra,
    }
    start = time.perf_counter()
    result = jaxsph.run("cylinder", throw=False, **params)
    row = summary_row(result.summary, time.perf_counter() - start)
    row.update(extra)  # any further --set values, for the record
    return row


def from_runs(folders: list[pathlib.Path]) -> list[dict]:
    """Rows from finished ``jaxsph run cylinder`` folders (summary.json) and ``jaxsph sweep
    cylinder`` folders (sweep.csv; sweep.json records the parameters the members share)."""
    rows = []
    for folder in folders:
        if (folder / "sweep.json").exists():
            info = json.loads((folder / "sweep.json").read_text())
            if info["scene"] != "cylinder" or "params" not in info:
                raise SystemExit(f"{folder}: not a cylinder sweep that records its parameters")
            seconds = round(info["run_time_s"], 1)  # the members ran as one program
            own = {"status", "steps", "t_end", "fluid_particles", *info["varied"]}
            for member in csv.DictReader((folder / "sweep.csv").open()):
                metrics = {k: v for k, v in member.items() if k not in own}
                params = {**info["params"], **{k: member[k] for k in info["varied"]}}
                rows.append(
                    make_row(
                        params,
                        metrics,
                        status=member["status"],
                        steps=member["steps"],
                        particles="",
                        wall_time_s=seconds,
                    )
                )
            continue
        summary = json.loads((folder / "summary.json").read_text())
        if summary["scene"] != "cylinder":
            raise SystemExit(f"{folder}: scene {summary['scene']!r}, expected 'cylinder'")
        rows.append(summary_row(summary, summary["wall_time_s"]))
    return rows


def _numeric(row: dict) -> dict:
    """A CSV row with the plotted columns as numbers (empty: None)."""
    out = dict(row)
    for key in ("re", "wake_length_over_d", "strouhal"):
        out[key] = float(row[key]) if row[key] else None
    out["resolution"] = int(row["resolution"])
    for key in CHANNEL:  # CSVs written before the channel was recorded lack it
        out[key] = float(row[key]) if row.get(key) else None
    return out


def write_csv(rows: list[dict], path: pathlib.Path, keys: list[str] | None = None) -> None:
    """Write ``rows`` to ``path``, the columns ``keys`` in that order (None: every key, sorted)."""
    keys = keys or sorted({k for r in rows for k in r})
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=keys)
        writer.writeheader()
        writer.writerows(rows)


def plot(rows: list[dict], out: pathlib.Path) -> None:
    from jaxsph import plotting

    plotting.cylinder_validation(rows, out)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--re", type=float, nargs="+", default=[20, 40, 100])
    parser.add_argument("--resolution", type=int, nargs="+", default=[10])
    parser.add_argument("--no-slip", nargs="+", default=["proper"])
    # the channel where St meets Williamson at D/dx 10; the narrower 5 D + 12 D x 10 D channel
    # reads St high (docs/validation/cylinder.md, "Tried and not kept")
    parser.add_argument("--upstream", type=float, default=10.0)
    parser.add_argument("--downstream", type=float, default=12.0)
    parser.add_argument(
        "--width", type=float, default=20.0, help="channel width (blockage 1/width)"
    )
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="any other scene parameter, e.g. cfl=0.125 (repeatable)",
    )
    parser.add_argument("--quick", action="store_true", help="D/dx 6, short channel, short runs")
    parser.add_argument("--name", default="cylinder_sweep", help="results file name (no suffix)")
    parser.add_argument(
        "--replot",
        type=pathlib.Path,
        nargs="+",
        help="plot the rows of these CSVs together (later files replace earlier rows)",
    )
    parser.add_argument(
        "--from-runs",
        type=pathlib.Path,
        nargs="+",
        metavar="DIR",
        help="write NAME.csv and NAME.png from finished `jaxsph run cylinder` or `jaxsph sweep "
        "cylinder` folders",
    )
    args = parser.parse_args()
    RESULTS.mkdir(exist_ok=True)
    if args.replot:
        # a later file's row replaces an earlier one with the same Re, resolution, model and
        # channel
        rows = {}
        for path in args.replot:
            for row in map(_numeric, csv.DictReader(path.open())):
                rows[(row["re"], row["resolution"], row["no_slip"], *map(row.get, CHANNEL))] = row
        out = RESULTS / f"{args.name}.png"
        plot(list(rows.values()), out)
        print(f"wrote {out}")
        return
    if args.from_runs:
        rows = from_runs(args.from_runs)
        path = RESULTS / f"{args.name}.csv"
        write_csv(rows, path)
        plot([_numeric(r) for r in csv.DictReader(path.open())], path.with_suffix(".png"))
        print(f"wrote {path} and {path.with_suffix('.png')}")
        return
    extra = {"upstream": args.upstream, "downstream": args.downstream, "width": args.width}
    if args.quick:
        args.resolution = [6]
        extra = {"upstream": 3.0, "downstream": 6.0, "width": 6.0}
    extra.update(parse_assignments(args.set))  # typed and checked by the scene
    path = RESULTS / (f"{args.name}_quick.csv" if args.quick else f"{args.name}.csv")
    rows = []
    for resolution in args.resolution:
        for no_slip in args.no_slip:
            for re in args.re:
                row = run_one(re, resolution, no_slip, extra)
                rows.append(row)
                print(
                    {
                        k: row.get(k)
                        for k in (
                            "re",
                            "resolution",
                            "no_slip",
                            "regime",
                            "cd_mean",
                            "strouhal",
                            "wake_length_over_d",
                            "wall_time_s",
                        )
                    },
                    flush=True,
                )
                write_csv(rows, path)
    plot(rows, path.with_suffix(".png"))
    print(f"wrote {path} and {path.with_suffix('.png')}")


if __name__ == "__main__":
    np.seterr(all="ignore")
    main()
