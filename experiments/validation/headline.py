"""The cylinder's headline table (docs/validation/cylinder.md) rerun from stored run data.

``ROWS`` holds every headline run, one per (D/dx, Re), in the validation channel (10 D up,
12 D down, 20 D wide): Re 20 and 40 steady and unkicked, Re 60-150 shedding after a kick.
Each entry is the full parameter set that ``jaxsph run cylinder --set ...`` gets.

    python experiments/validation/headline.py run --resolution 10 [--re 20 40 ...] \
        [--no-slip pseudo] [--runs DIR] [--resume]
        # runs the rows one after another (run folders under DIR, default
        # experiments/results/headline_runs/, with checkpoints: --resume continues a row);
        # after each row stores its summary.json, the command line and the machine as
        # docs/figures/headline/dx{res}_re{re}.json (dx{res}_re{re}_pseudo.json with
        # --no-slip pseudo: the same row with pseudo no-slip walls; a record whose shift is
        # not the scene's default ends in _xu or _fickian) and rewrites the CSV and the figure
    python experiments/validation/headline.py table
        # from docs/figures/headline/*.json only: docs/figures/cylinder_validation.csv,
        # docs/figures/cylinder_validation.png and the markdown tables of cylinder.md
    python experiments/validation/headline.py run --resolution 10 --no-slip pseudo \
        --set shifting_model=xu
        # --set NAME=VALUE: a parameter for every row (the record of a non-default shift
        # ends in _xu or _fickian)
    python experiments/validation/headline.py run --quick --store /tmp/hl --re 20 100
    python experiments/validation/headline.py table --store /tmp/hl --csv /tmp/hl.csv \
        --figure /tmp/hl.png
        # the pipeline at D/dx 5 in a 3 D + 6 D x 6 D channel to t = 4 (minutes)

The CSV compares L/D with the band of ``jaxsph/data/wake_length.csv`` (the distance outside
it in %, 0 inside) where Williamson's fit does not apply, and St with Williamson's (1988) fit
of ``jaxsph/data/strouhal_williamson.csv`` (signed difference in %) over the fit's range.
A ``table`` with ``--store`` other than the default writes its CSV and figure into that
folder unless ``--csv`` and ``--figure`` say where.
"""

from __future__ import annotations

import argparse
import csv
import importlib.util
import json
import os
import pathlib
import platform
import sys

import jax

import jaxsph
from jaxsph import plotting
from jaxsph.cli import parse_assignments
from jaxsph.plotting import CHANNEL

HERE = pathlib.Path(__file__).resolve().parent
ROOT = HERE.parent.parent
STORE = ROOT / "docs" / "figures" / "headline"
CSV = ROOT / "docs" / "figures" / "cylinder_validation.csv"
FIGURE = ROOT / "docs" / "figures" / "cylinder_validation.png"
RUNS = ROOT / "experiments" / "results" / "headline_runs"
CHECKPOINT_EVERY = 250  # steps; a D/dx 20 row takes hours on a 2-core CPU


def _neighbour(name: str):
    """A script of this folder, imported by path (this file may itself be loaded by path)."""
    spec = importlib.util.spec_from_file_location(name, HERE / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


cylinder_sweep = _neighbour("cylinder_sweep")  # summary_row, write_csv, _numeric

# ---- the rows: every parameter set in one place ------------------------------------------

VALIDATION_CHANNEL = {"upstream": 10.0, "downstream": 12.0, "width": 20.0}  # blockage 0.05
STEADY_10 = {"t_end": 40.0, "average_window": 10.0}  # unkicked
KICKED_10 = {"kick": 1.0, "t_end": 60.0, "average_window": 30.0}
# every 20 D/U window from t = 20 on is within 0.7 % of the 30 D/U window in St (cylinder.md,
# "The kick")
KICKED_20 = {"kick": 1.0, "t_end": 45.0, "average_window": 20.0}


def _row(resolution: int, re: float, timing: dict) -> dict:
    return {"resolution": resolution, "re": re, **VALIDATION_CHANNEL, **timing}


ROWS: dict[tuple[int, float], dict] = {
    (10, 20.0): _row(10, 20.0, STEADY_10),
    (10, 40.0): _row(10, 40.0, STEADY_10),
    **{(10, re): _row(10, re, KICKED_10) for re in (60.0, 80.0, 100.0, 150.0)},
    (20, 20.0): _row(20, 20.0, {"t_end": 20.0, "average_window": 5.0}),
    (20, 40.0): _row(20, 40.0, {"t_end": 40.0, "average_window": 10.0}),
    # at Re 60 the kick overshoots the limit cycle: averaged after the envelope settled
    (20, 60.0): _row(20, 60.0, {**KICKED_20, "t_end": 70.0}),
    (20, 80.0): _row(20, 80.0, KICKED_20),
    (20, 100.0): _row(20, 100.0, {**KICKED_20, "t_end": 60.0, "average_window": 30.0}),
    (20, 150.0): _row(20, 150.0, KICKED_20),
}

# --quick: the pipeline in minutes (the row's Re and kick, these for the rest)
QUICK = {
    "resolution": 5,
    "upstream": 3.0,
    "downstream": 6.0,
    "width": 6.0,
    "t_end": 4.0,
    "average_window": 2.0,
}


def record_name(params: dict) -> str:
    """The stored record's (and the run folder's) name: ``dx10_re40``, ``dx10_re40_pseudo``,
    ``dx10_re40_xu`` (a shift other than the default), ``dx10_re40_cfl0.125`` (another
    ``--set`` value)."""
    name = f"dx{params['resolution']}_re{params['re']:g}"
    if params.get("no_slip", "proper") != "proper":
        name += f"_{params['no_slip']}"
    shift = params.get("shifting_model", default_shift())
    if shift != default_shift():
        name += f"_{shift}"
    known = {key for row in ROWS.values() for key in row} | {*QUICK, "no_slip", "shifting_model"}
    defaults = jaxsph.scenes.get("cylinder").defaults
    for key, value in params.items():  # any other --set value, so that no record overwrites
        if key not in known and key in defaults and value != defaults[key]:
            name += f"_{key}{value:g}" if isinstance(value, (int, float)) else f"_{key}{value}"
    return name


def command(params: dict, out_dir: pathlib.Path | str, checkpoint_every: int) -> str:
    """The ``jaxsph run cylinder`` command line that runs ``params`` into ``out_dir``."""
    sets = " ".join(
        f"--set {k}={v:g}" if isinstance(v, (int, float)) else f"--set {k}={v}"
        for k, v in params.items()
    )
    return f"jaxsph run cylinder {sets} --checkpoint-every {checkpoint_every} --out {out_dir}"


def machine() -> dict:
    """The machine a row runs on: processor, CPU count and JAX's device kind."""
    return {
        "processor": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "device_kind": jax.devices()[0].device_kind,
    }


def machine_text(info: dict) -> str:
    """``machine()`` in words, e.g. ``x86_64, 2 CPUs, jax device cpu``."""
    return f"{info['processor']}, {info['cpu_count']} CPUs, jax device {info['device_kind']}"


def run_row(
    params: dict,
    *,
    runs: pathlib.Path,
    store: pathlib.Path,
    resume: bool = False,
    checkpoint_every: int = CHECKPOINT_EVERY,
    name: str | None = None,
) -> dict:
    """Run one row into ``runs/NAME`` (resuming from its newest checkpoint with ``resume``)
    and store its summary.json with the command line and the machine as ``store/NAME.json``
    (with ``resumed_from_step`` when it went on from a checkpoint); NAME is ``name`` or
    ``record_name(params)``. Returns that record."""
    name = name or record_name(params)
    out = runs / name
    shown = os.path.relpath(out, ROOT) if out.resolve().is_relative_to(ROOT) else out
    result = jaxsph.run(
        "cylinder",
        out_dir=out,
        throw=False,
        checkpoint_every=checkpoint_every,
        resume=resume,
        **params,
    )
    summary = json.loads((out / "summary.json").read_text())
    record = {**summary, "command": command(params, shown, checkpoint_every), "machine": machine()}
    if result.resumed_from_step is not None:  # its wall_time_s is the resumed part's
        record["resumed_from_step"] = result.resumed_from_step
    store.mkdir(parents=True, exist_ok=True)
    (store / f"{name}.json").write_text(json.dumps(record, indent=1) + "\n")
    return record


# ---- the references -----------------------------------------------------------------------


def wake_band(re: float) -> tuple[float, float] | None:
    """The lowest and highest L/D of ``wake_length.csv`` at ``re`` (None: no entry)."""
    values = [
        float(r["L_over_D"])
        for r in plotting.reference_rows("wake_length.csv")
        if r["Re"] and r["L_over_D"] and float(r["Re"]) == re
    ]
    return (min(values), max(values)) if values else None


def williamson(re: float) -> float | None:
    """Williamson's (1988) St = A / Re + B + C Re at ``re`` (None: outside its range)."""
    rows = plotting.reference_rows("strouhal_williamson.csv")
    fit = next(r for r in rows if r["formula_id"] == "W1988")
    if not float(fit["valid_Re_min"]) <= re <= float(fit["valid_Re_max"]):
        return None
    a, b, c = (float(fit[k]) for k in "ABC")
    return a / re + b + c * re


def band_difference_pct(value: float, low: float, high: float) -> float:
    """How far ``value`` lies outside [low, high], in % of the nearer end (0 inside)."""
    if value > high:
        return 100.0 * (value - high) / high
    if value < low:
        return 100.0 * (value - low) / low
    return 0.0


# ---- the table ----------------------------------------------------------------------------

SHIFT_NAMES = {"xu": "Xu's", "fickian": "Fickian"}
# the summary metrics the CSV carries, rounded (``headline_row``)
METRICS = (
    "wake_length_over_d",
    "strouhal",
    "cd_mean",
    "cd_pressure_mean",
    "cd_viscous_mean",
    "cd_control_volume_mean",
    "cd_channel_balance",
    "cl_amplitude",
)
COLUMNS = [
    "re",
    "resolution",
    "no_slip",
    "shifting_model",
    *CHANNEL,
    "quantity",
    "value",
    "reference",
    "reference_difference_pct",
    *METRICS,
    "fluid_count_min_pct",
    "fluid_count_max_pct",
    "averaged_over",
    "regime",
    "status",
    "steps",
    "particles",
    "wall_time_s",
    "commit",
    "commit_dirty",
    "precision",
    "command",
    "machine",
]


def default_shift() -> str:
    """The cylinder scene's default ``shifting_model``: rows run with another name it."""
    return jaxsph.scenes.get("cylinder").defaults["shifting_model"]


def _num(value, digits: int = 6):
    """A float rounded to ``digits`` significant digits for the CSV (None stays empty)."""
    return None if value is None else float(f"{value:.{digits}g}")


def headline_row(record: dict) -> dict:
    """The CSV row of one stored record (a summary.json with command and machine)."""
    params, metrics = record["params"], record.get("metrics") or {}
    row = cylinder_sweep.summary_row(record, record["wall_time_s"])
    re = float(params["re"])
    st_reference = williamson(re)
    if st_reference is not None:
        quantity, value = "St", metrics.get("strouhal")
        reference = f"{st_reference:.5f}"
        difference = None if value is None else 100.0 * (value - st_reference) / st_reference
    else:
        quantity, value = "L/D", metrics.get("wake_length_over_d")
        band = wake_band(re)
        reference = "" if band is None else f"{band[0]:g}-{band[1]:g}"
        difference = None if value is None or band is None else band_difference_pct(value, *band)
    initial = metrics.get("fluid_particles_initial")

    def count_pct(key):
        if not initial or metrics.get(key) is None:
            return None
        return round(100.0 * (metrics[key] - initial) / initial, 3)

    t_end = float(record["t_end"])
    start = max(0.0, t_end - float(params["average_window"]))
    commit = record.get("commit")
    shift = params.get("shifting_model", default_shift())
    shown_command = record.get("command", "")
    if shown_command and "shifting_model=" not in shown_command and shift != default_shift():
        # run under another default: the command that reproduces the row now says which shift
        shown_command = shown_command.replace(
            " --checkpoint-every", f" --set shifting_model={shift} --checkpoint-every", 1
        )
    row.update(
        shifting_model=shift,
        quantity=quantity,
        value=_num(value),
        reference=reference,
        reference_difference_pct=None if difference is None else round(difference, 2),
        fluid_count_min_pct=count_pct("fluid_particles_min"),
        fluid_count_max_pct=count_pct("fluid_particles_max"),
        averaged_over=f"t = {start:g}-{t_end:.6g}",
        commit=commit[:7] if commit else "",
        commit_dirty=record.get("commit_dirty"),
        precision=params.get("precision"),
        command=shown_command,
        machine=machine_text(record["machine"]) if "machine" in record else "",
    )
    for key in ("re", *CHANNEL):  # 20, not 20.0
        value = float(row[key])
        row[key] = int(value) if value.is_integer() else value
    for key in METRICS:
        row[key] = _num(metrics.get(key))
    return {key: row.get(key) for key in COLUMNS}


def _markdown_row(row: dict) -> str:
    """One line of cylinder.md's table from a CSV row."""
    quantity, value, difference = row["quantity"], row["value"], row["reference_difference_pct"]
    if quantity == "St":
        shown = "-" if value is None else f"{value:.4f}"
        reference = f"{float(row['reference']):.4f}" if row["reference"] else "-"
    else:
        shown = "-" if value is None else f"{value:.3f}"
        reference = row["reference"] or "-"
    if difference is not None:
        reference += ": in" if quantity == "L/D" and difference == 0.0 else f": {difference:+.1f} %"
    cell = f"{quantity} {shown} ({reference})"
    if row["status"] != "ok":
        cell += f", status {row['status']}"

    def fmt(key, spec):
        return "-" if row[key] is None else format(row[key], spec)

    cd = f"{fmt('cd_mean', '.3f')} ({fmt('cd_pressure_mean', '.3f')} + "
    cd += f"{fmt('cd_viscous_mean', '.3f')})"
    others = f"{fmt('cd_control_volume_mean', '.3f')} / {fmt('cd_channel_balance', '.3f')}"
    fluid = f"{fmt('fluid_count_min_pct', '+.2f')} / {fmt('fluid_count_max_pct', '+.2f')} %"
    return (
        f"| {row['re']:g} | {cell} | {cd} | {others} | {fmt('cl_amplitude', '.3f')} | {fluid} | "
        f"{row['averaged_over']} |"
    )


def markdown(rows: list[dict]) -> str:
    """cylinder.md's tables, one per resolution (finest first) and no-slip model (proper
    first), each with the commits and machine its rows ran on."""
    out = []
    default = default_shift()
    variants = sorted(
        {(r["resolution"], r["no_slip"], r["shifting_model"]) for r in rows},
        key=lambda v: (-v[0], v[1], v[2] != default, v[2]),
    )
    for resolution, no_slip, shift in variants:
        sel = sorted(
            (
                r
                for r in rows
                if (r["resolution"], r["no_slip"], r["shifting_model"])
                == (resolution, no_slip, shift)
            ),
            key=lambda r: r["re"],
        )
        title = f"D/dx {resolution}" + ("" if no_slip == "proper" else f", {no_slip} no-slip")
        title += f", {SHIFT_NAMES.get(shift, shift)} shift"
        out += [
            f"Results at {title}:",
            "",
            "| Re | L/D (band) or St (Williamson) | Cd (pressure + viscous) "
            "| Cd control volume / channel balance | Cl amplitude | fluid count | averaged over |",
            "|---|---|---|---|---|---|---|",
            *map(_markdown_row, sel),
            "",
        ]
        commits: dict[str, list[str]] = {}
        for r in sel:
            label = (r["commit"] or "unknown") + ("-dirty" if r["commit_dirty"] else "")
            commits.setdefault(label, []).append(f"{r['re']:g}")
        where = sorted({f"{r['machine']}, {r['precision']}" for r in sel})
        by_commit = ", ".join(f"{c} (Re {', '.join(res)})" for c, res in commits.items())
        out += [f"Measured on: {'; '.join(where)}; commits {by_commit}.", ""]
    out += against_proper(rows)
    return "\n".join(out)


def against_proper(rows: list[dict]) -> list[str]:
    """cylinder.md's table of the pseudo no-slip rows against the proper rows of the same
    resolution and Re: relative differences in % (empty without such pairs)."""
    proper = {
        (r["resolution"], r["re"], r["shifting_model"]): r for r in rows if r["no_slip"] == "proper"
    }
    pairs = [
        (r, proper[r["resolution"], r["re"], r["shifting_model"]])
        for r in sorted(rows, key=lambda r: (-r["resolution"], r["re"]))
        if r["no_slip"] == "pseudo" and (r["resolution"], r["re"], r["shifting_model"]) in proper
    ]
    if not pairs:
        return []

    def change(a, b, key):
        return "-" if a[key] is None or not b[key] else f"{100.0 * (a[key] / b[key] - 1):+.1f} %"

    out = [
        "Pseudo no-slip against proper no-slip with the same shift, relative differences:",
        "",
        "| Re, D/dx, shift | L/D or St | Cd | pressure drag | viscous drag |",
        "|---|---|---|---|---|",
    ]
    for pseudo, ref in pairs:
        key = "strouhal" if pseudo["quantity"] == "St" else "wake_length_over_d"
        cells = [
            change(pseudo, ref, k) for k in (key, "cd_mean", "cd_pressure_mean", "cd_viscous_mean")
        ]
        out.append(
            f"| {pseudo['re']:g}, {pseudo['resolution']}, "
            f"{SHIFT_NAMES.get(pseudo['shifting_model'], pseudo['shifting_model'])} | "
            f"{pseudo['quantity']} {cells[0]} | " + " | ".join(cells[1:]) + " |"
        )
    return [*out, ""]


def table(store: pathlib.Path, csv_path: pathlib.Path, figure: pathlib.Path) -> list[dict]:
    """Write ``csv_path`` and ``figure`` from the records in ``store`` (one row per file) and
    print the markdown tables. Returns the rows."""
    files = sorted(store.glob("*.json"))
    if not files:
        raise SystemExit(f"{store}: no stored rows (*.json); run `headline.py run` first")
    rows = [headline_row(json.loads(path.read_text())) for path in files]
    rows.sort(key=lambda r: (r["resolution"], r["no_slip"], r["re"]))
    csv_path.parent.mkdir(parents=True, exist_ok=True)
    cylinder_sweep.write_csv(rows, csv_path, COLUMNS)
    with csv_path.open() as f:
        plotted = [cylinder_sweep._numeric(r) for r in csv.DictReader(f)]
    for r in plotted:  # each row's point is the quantity it is compared by
        r["strouhal" if r["quantity"] == "L/D" else "wake_length_over_d"] = None
    figure.parent.mkdir(parents=True, exist_ok=True)
    plotting.cylinder_validation(plotted, figure)
    print(markdown(rows))
    print(f"wrote {csv_path} and {figure}")
    return rows


# ---- command line -------------------------------------------------------------------------


def selected(parser: argparse.ArgumentParser, args) -> list[dict]:
    """The parameter sets that ``run`` asks for, checked before anything compiles."""
    resolutions = sorted({res for res, _ in ROWS})
    if args.resolution not in resolutions:
        parser.error(f"--resolution must be one of {resolutions}; got {args.resolution}")
    available = sorted(re for res, re in ROWS if res == args.resolution)
    wanted = available if args.re is None else args.re
    unknown = [re for re in wanted if (args.resolution, re) not in ROWS]
    if unknown:
        parser.error(
            f"--re must be among {', '.join(f'{re:g}' for re in available)} at "
            f"--resolution {args.resolution}; got {', '.join(f'{re:g}' for re in unknown)}"
        )
    rows = [ROWS[args.resolution, re] for re in wanted]
    if args.no_slip != "proper":
        rows = [{**params, "no_slip": args.no_slip} for params in rows]
    if args.set:
        spec = jaxsph.scenes.get("cylinder")
        try:  # refused before anything compiles; the values typed as the scene types them
            extra = parse_assignments(args.set)
            typed = [spec.resolve({**params, **extra}) for params in rows]
        except jaxsph.ParameterError as err:
            parser.error(f"--set: {err}")
        rows = [{**p, **{k: t[k] for k in extra}} for p, t in zip(rows, typed, strict=True)]
    return [{**params, **QUICK} for params in rows] if args.quick else rows


def main(argv: list[str] | None = None) -> None:
    """``run`` and ``table`` (see the module docstring)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    commands = parser.add_subparsers(dest="command", required=True)
    run = commands.add_parser("run", help="run headline rows and store their summaries")
    run.add_argument("--resolution", type=int, default=10, help="D/dx (10 or 20)")
    run.add_argument("--re", type=float, nargs="+", help="the rows' Re (default: all)")
    run.add_argument(
        "--no-slip",
        choices=("proper", "pseudo"),
        default="proper",
        help="the walls' no-slip model (pseudo: the seed's comparison rows)",
    )
    run.add_argument("--runs", type=pathlib.Path, default=RUNS, help="run folders go here")
    run.add_argument("--resume", action="store_true", help="continue each row's checkpoint")
    run.add_argument("--checkpoint-every", type=int, default=CHECKPOINT_EVERY, metavar="STEPS")
    run.add_argument("--quick", action="store_true", help="D/dx 5, 3 D + 6 D x 6 D, t_end 4")
    run.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="a scene parameter for every row (a non-default shift names the record: _xu)",
    )
    show = commands.add_parser("table", help="CSV, figure and markdown from stored rows")
    for sub in (run, show):
        sub.add_argument("--store", type=pathlib.Path, default=STORE, help="stored rows")
        sub.add_argument("--csv", type=pathlib.Path, help="the CSV to write")
        sub.add_argument("--figure", type=pathlib.Path, help="the figure to write")
    args = parser.parse_args(argv)
    own_store = args.store.resolve() != STORE.resolve()
    if args.command == "run" and args.quick and not own_store:
        parser.error("--quick writes into a folder of its own: give --store DIR")
    if args.command == "run" and args.checkpoint_every < 0:
        parser.error(f"--checkpoint-every must be >= 0; got {args.checkpoint_every}")
    csv_path = args.csv or (args.store / CSV.name if own_store else CSV)
    figure = args.figure or (args.store / FIGURE.name if own_store else FIGURE)
    if args.command == "table":
        table(args.store, csv_path, figure)
        return
    rows = selected(run, args)
    runs = args.runs / "quick" if args.quick else args.runs
    for params in rows:
        record = run_row(
            params,
            runs=runs,
            store=args.store,
            resume=args.resume,
            checkpoint_every=args.checkpoint_every,
        )
        print(
            f"{record_name(params)}: status {record['status']}, "
            f"{record['steps']} steps in {record['wall_time_s']:.0f} s",
            flush=True,
        )
        table(args.store, csv_path, figure)


if __name__ == "__main__":
    jax.config.update("jax_enable_x64", True)
    main(sys.argv[1:])
