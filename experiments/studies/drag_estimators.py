"""The cylinder's drag three ways, over a resolution refinement.

For each Re and D/dx this runs the cylinder and records the three estimators of one force:
``cd_mean`` (momentum exchange of the fluid with the body's particles, the pressure taken
relative to the body's mean), ``cd_control_volume_mean`` (the momentum the step gives the
fluid in a ring around the body, ``diagnostics.control_volume_force``) and
``cd_channel_balance`` (the x-momentum the channel loses between two sections), with L/D or St.
``--ring INNER OUTER`` (in body radii, repeatable) reruns the finest case with other rings of
the control volume: in the continuum the force does not depend on it. Stores the rows with
the command, commit and machine in ``--store`` (default experiments/results/NAME.json);
``--table FILE...`` prints the markdown table of docs/validation/reliability.md from stored
records.

    python experiments/studies/drag_estimators.py --re 20 40 --resolution 5 10 15 20 \
        --set t_end=30 --set average_window=5
    python experiments/studies/drag_estimators.py --re 20 --resolution 5 --ring 1.5 2.5 \
        --ring 3 5 --set t_end=20 --set average_window=5
    python experiments/studies/drag_estimators.py --table docs/figures/drag_estimators/*.json \
        docs/figures/headline/dx*_re*[0-9].json     # with the headline runs' summaries
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import pathlib
import platform
import sys
import time
import warnings

import jax

from jaxsph import diagnostics, driver, io, scenes
from jaxsph.cli import parse_assignments
from jaxsph.diagnostics import MeasurementWarning

jax.config.update("jax_enable_x64", True)  # float64, the default precision, needs it

RESULTS = pathlib.Path(__file__).parents[1] / "results"
KEYS = (
    "cd_mean",
    "cd_control_volume_mean",
    "cd_channel_balance",
    "cd_pressure_mean",
    "cd_viscous_mean",
    "wake_length_over_d",
    "strouhal",
    "fluid_count_drift",
)


def run(values: dict, ring: tuple[float, float] | None = None) -> dict:
    start = time.perf_counter()
    scene = scenes.build("cylinder", values)
    if ring is not None:
        radius = scene.geometry["radius"]
        volume = dataclasses.replace(
            scene.config.force_volume, inner=ring[0] * radius, outer=ring[1] * radius
        )
        scene = dataclasses.replace(
            scene, config=dataclasses.replace(scene.config, force_volume=volume)
        )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MeasurementWarning)
        result = driver.simulate(scene, throw=False)
    metrics = result.summary["metrics"]
    return {
        "re": values["re"],
        "resolution": values["resolution"],
        "budget_relaxation": scene.values["budget_relaxation"],
        "shifting_model": scene.values["shifting_model"],
        "ring": [v / scene.geometry["radius"] for v in _ring(scene)],
        "status": result.summary["status"][:60],
        "particles": result.summary["particles"],
        "wall_time_s": round(time.perf_counter() - start, 1),
        **{k: metrics.get(k) for k in KEYS},
    }


def _ring(scene) -> tuple[float, float]:
    volume: diagnostics.ControlVolume = scene.config.force_volume
    return volume.inner, volume.outer


def _against(value: float | None, reference: float | None) -> str:
    """``value`` with its difference to ``reference`` in %."""
    if value is None:
        return "-"
    if not reference:
        return f"{value:.3f}"
    return f"{value:.3f} ({100.0 * (value / reference - 1.0):+.1f} %)"


def _summary_row(summary: dict) -> dict:
    """A table row from a run's summary.json (a headline record)."""
    defaults = scenes.get("cylinder").defaults
    return {
        "re": summary["params"]["re"],
        "resolution": summary["params"]["resolution"],
        "budget_relaxation": summary["params"].get(
            "budget_relaxation", defaults["budget_relaxation"]
        ),
        "status": summary["status"],
        **{k: summary["metrics"].get(k) for k in KEYS},
    }


def table(paths: list[pathlib.Path]) -> str:
    """The rows of the stored records (this study's, or runs' summary.json files such as the
    headline records), each with the two checks against ``cd_mean``."""
    lines = [
        "| Re | D/dx | budget source | `cd_mean` | `cd_control_volume_mean` "
        "| `cd_channel_balance` | L/D or St |",
        "|---|---|---|---|---|---|---|",
    ]
    commits, rows = set(), []
    for path in paths:
        record = json.loads(path.read_text())
        commits.add(record["commit"][:7])
        if "rows" in record:
            # the ring study's rows (same Re and D/dx, other rings) are not the table's
            rows += [r for r in record["rows"] if r["ring"] == record["rows"][0]["ring"]]
        else:
            rows.append(_summary_row(record))
    for row in sorted(rows, key=lambda r: (r["resolution"], r["re"], -r["budget_relaxation"])):
        cd = row["cd_mean"]
        shape = (
            f"St {row['strouhal']:.4f}"
            if row.get("strouhal") is not None
            else f"L/D {row['wake_length_over_d']:.3f}"
            if row.get("wake_length_over_d") is not None
            else "-"
        )
        if not row["status"].startswith("ok"):
            shape += f", status {row['status']}"
        lines.append(
            f"| {row['re']:g} | {row['resolution']} | {row['budget_relaxation']:g} | "
            f"{cd:.3f} | {_against(row['cd_control_volume_mean'], cd)} | "
            f"{_against(row['cd_channel_balance'], cd)} | {shape} |"
        )
    lines += ["", f"Commits {', '.join(sorted(commits))}."]
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--re", type=float, nargs="+", default=[20.0, 40.0])
    parser.add_argument("--resolution", type=int, nargs="+", default=[5, 10])
    parser.add_argument("--ring", type=float, nargs=2, action="append", metavar=("IN", "OUT"))
    parser.add_argument("--set", action="append", default=[], metavar="NAME=VALUE")
    parser.add_argument("--name", default="drag_estimators")
    parser.add_argument("--store", type=pathlib.Path, help="the record (default: results/NAME)")
    parser.add_argument("--table", type=pathlib.Path, nargs="+", metavar="FILE")
    args = parser.parse_args()
    if args.table:
        print(table(args.table))
        return
    overrides = parse_assignments(args.set)
    rows = []
    for re in args.re:
        for resolution in args.resolution:
            rows.append(run({**overrides, "re": re, "resolution": resolution}))
            print(json.dumps(rows[-1]), flush=True)
        for ring in args.ring or []:
            values = {**overrides, "re": re, "resolution": max(args.resolution)}
            rows.append(run(values, tuple(ring)))
            print(json.dumps(rows[-1]), flush=True)
    store = args.store or RESULTS / f"{args.name}.json"
    store.parent.mkdir(parents=True, exist_ok=True)
    record = {
        "commit": (io.code_version()["commit"] or "")[:7],
        "command": "python experiments/studies/drag_estimators.py " + " ".join(sys.argv[1:]),
        "machine": f"{platform.machine()}, {os.cpu_count()} CPUs, jax device "
        f"{jax.devices()[0].device_kind}",
        "overrides": overrides,
        "rows": rows,
    }
    store.write_text(json.dumps(record, indent=1))
    print(f"wrote {store}")


if __name__ == "__main__":
    main()
