"""Order of accuracy in time: St, Cd and L/D of the cylinder, the Taylor-Green decay, at fixed
resolution over halved time steps.

For each case the scene runs at ``cfl`` 0.5, 0.25, 0.125, 0.0625 (everything else fixed) and
each metric f gets the observed order p = log2((f(4 dt) - f(2 dt)) / (f(2 dt) - f(dt))) from
the last three steps, the Richardson extrapolation f(0) = f(dt) + (f(dt) - f(2 dt)) / (2^p - 1)
from the same three, and the error of each run against that extrapolation. Writes
docs/figures/temporal_order/NAME.json (``--name``, default ``defaults``), whose tables the docs
carry (``--table``). A record without the resolved parameters of its runs predates
``residual_cfl`` and ran the classic projection: its rows are labelled ``residual_cfl=0``.
Cylinder rows name the shift they ran with (Xu's where the record does not say).

    python experiments/studies/temporal_order.py                      # every case
    python experiments/studies/temporal_order.py --case cylinder-re100 --set viscous_order=2 \
        --name viscous_order_2
    python experiments/studies/temporal_order.py --table docs/figures/temporal_order/*.json
"""

from __future__ import annotations

import argparse
import json
import math
import pathlib
import time
import warnings

import jax

from jaxsph import driver, io, scenes
from jaxsph.cli import parse_assignments
from jaxsph.diagnostics import MeasurementWarning

jax.config.update("jax_enable_x64", True)  # float64, the default precision, needs it

RESULTS = pathlib.Path(__file__).parents[2] / "docs" / "figures" / "temporal_order"
CFLS = (0.5, 0.25, 0.125, 0.0625)
# D/dx 8 in the default 4 D + 8 D x 10 D channel; Re 100 kicked and averaged over t = 25-45
# (about 3.5 periods), Re 40 over the settled wake t = 30-40
CASES = {
    "cylinder-re100": (
        "cylinder",
        {"re": 100, "resolution": 8, "kick": 1.0, "t_end": 45.0, "average_window": 20.0},
        ("strouhal", "cd_mean", "cd_control_volume_mean", "cl_amplitude"),
    ),
    "cylinder-re40": (
        "cylinder",
        {"re": 40, "resolution": 8, "t_end": 40.0, "average_window": 10.0},
        ("wake_length_over_d", "cd_mean", "cd_control_volume_mean"),
    ),
    "taylor-green-nx50": (
        "taylor-green",
        {"nx": 50},
        ("u_max_rel_error", "kinetic_energy_rel_error", "velocity_l2_rel_error"),
    ),
}


def run_case(scene: str, values: dict, names: tuple[str, ...]) -> tuple[list[dict], dict]:
    """The rows at each cfl, and the resolved parameters of the run at cfl 0.25."""
    rows, resolved = [], {}
    for cfl in CFLS:
        start = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", MeasurementWarning)
            result = driver.simulate(scenes.build(scene, {**values, "cfl": cfl}), throw=False)
        metrics = result.summary["metrics"]
        row = {
            "cfl": cfl,
            "steps": result.summary["steps"],
            "status": result.summary["status"][:60],
            "wall_time_s": round(time.perf_counter() - start, 1),
            **{name: metrics.get(name) for name in names},
        }
        print(json.dumps(row), flush=True)
        rows.append(row)
        if cfl == 0.25:
            resolved = result.summary["params"]
    return rows, resolved


def observed_order(values: list[float | None]) -> dict:
    """Order and Richardson extrapolation from the three finest of values at dt halving."""
    if len(values) < 3 or any(v is None for v in values[-3:]):
        return {"order": None, "extrapolated": None}
    coarse, mid, fine = values[-3:]
    if fine == mid or coarse == mid or (coarse - mid) / (mid - fine) <= 0:
        return {"order": None, "extrapolated": None}
    order = math.log2((coarse - mid) / (mid - fine))
    extrapolated = fine + (fine - mid) / (2**order - 1) if order > 0.2 else None
    return {"order": round(order, 3), "extrapolated": extrapolated}


def summarise(rows: list[dict], names: tuple[str, ...]) -> dict:
    out = {}
    for name in names:
        values = [row[name] for row in rows]
        fit = observed_order(values)
        ref = fit["extrapolated"]
        fit["error_percent"] = [
            None if ref is None or v is None else round(100 * (v / ref - 1), 3) for v in values
        ]
        out[name] = fit
    return out


def print_markdown(paths: list[pathlib.Path]) -> None:
    """One markdown table per case and metric, a row per stored record (its overrides); the
    spread is (max - min) / min over the default cfl 0.25 and the smaller steps, the order and
    the dt -> 0 limit are ``observed_order``'s from the three finest (meaningless where the
    values do not change monotonically)."""
    records = [json.loads(path.read_text()) for path in paths]
    for case in CASES:
        for name in CASES[case][2]:
            rows = [r for r in records if name in r["cases"].get(case, {}).get("orders", {})]
            if not rows:
                continue
            print(f"\n{case}, {name}:\n")
            heads = " | ".join(f"cfl {c:g}" for c in CFLS)
            print(
                f"| variant | {heads} | spread, cfl <= 0.25 | order | dt -> 0 "
                "| error at cfl 0.25 | commit |"
            )
            print("|---" * (len(CFLS) + 6) + "|")
            for record in rows:
                entry = record["cases"][case]
                fit = entry["orders"][name]
                values = [row[name] for row in entry["rows"]]
                shown = " | ".join("-" if v is None else f"{v:.4g}" for v in values)
                shown_overrides = dict(record["overrides"])
                if "params" not in entry:  # recorded before the feedback: the classic projection
                    shown_overrides = {"residual_cfl": 0, **shown_overrides}
                if CASES[case][0] == "cylinder" and "shifting_model" not in shown_overrides:
                    # the cylinder's default shift changed: name the one each record ran with
                    ran = entry.get("params", {}).get("shifting_model", "xu")
                    shown_overrides = {**shown_overrides, "shifting_model": ran}
                label = ", ".join(f"{k}={v}" for k, v in shown_overrides.items()) or "defaults"
                order = "-" if fit["order"] is None else f"{fit['order']:.2g}"
                limit = "-" if fit["extrapolated"] is None else f"{fit['extrapolated']:.4g}"
                error = fit["error_percent"][CFLS.index(0.25)]
                error = "-" if error is None else f"{error:+.1f} %"
                commit = (record["commit"] or "?")[:7]
                known = [
                    v for c, v in zip(CFLS, values, strict=True) if v is not None and c <= 0.25
                ]
                spread = f"{100 * (max(known) - min(known)) / abs(min(known)):.1f} %"
                print(f"| {label} | {shown} | {spread} | {order} | {limit} | {error} | {commit} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--case", nargs="+", choices=sorted(CASES), default=sorted(CASES))
    parser.add_argument("--set", action="append", default=[], metavar="NAME=VALUE")
    parser.add_argument("--name", default="defaults")
    parser.add_argument(
        "--table", type=pathlib.Path, nargs="+", help="markdown tables of stored records"
    )
    args = parser.parse_args()
    if args.table:
        print_markdown(args.table)
        return
    overrides = parse_assignments(args.set)
    record = {**io.code_version(), "overrides": overrides, "cfl": list(CFLS), "cases": {}}
    RESULTS.mkdir(parents=True, exist_ok=True)
    path = RESULTS / f"{args.name}.json"
    for case in args.case:
        scene, values, names = CASES[case]
        values = {**values, **overrides}
        rows, resolved = run_case(scene, values, names)
        record["cases"][case] = {
            "values": values,
            "params": resolved,
            "rows": rows,
            "orders": summarise(rows, names),
        }
        path.write_text(json.dumps(record, indent=1))  # each finished case is kept
    print_markdown([path])


if __name__ == "__main__":
    main()
