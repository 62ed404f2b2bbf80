"""The speed-accuracy trade: error against wall time after compilation, over
resolution, precision, CG tolerance, time-step factor, shifting and kernel; the Pareto front;
the presets' points. Three studies (``--scene``):

* ``taylor-green``: velocity error at t = 1 (Re 100).
* ``cylinder``: |L/D - 2.24| / 2.24 at Re 40 (2.24: the middle of the 2.13-2.35 reference
  band of ``wake_length.csv``), the 4 D + 8 D x 8 D channel (blockage 0.125), t = 40, so the
  error includes the confinement's bias, which no numerical setting removes.
* ``cylinder-strouhal``: |St - St_W| / St_W at Re 100 against Williamson's (1988) fit
  (0.1643, ``strouhal_williamson.csv``), in the 10 D + 12 D x 20 D channel of the validation
  runs (blockage 0.05, which holds St about 3 % up, docs/validation/cylinder.md), shedding
  triggered by the rotation pulse (kick 1) and St over t = 25-45 (docs/validation/cylinder.md,
  "The kick": within 0.5 % of a 30 D/U window).

For each resolution, one factor at a time around the default numerics (float64, cg_tol 1e-8,
cfl 0.25, shifting C = 0.2 with the scene's transfer order (1 for TGV, 2 for the cylinder),
Wendland C2, h/dx 1.3), plus the three presets and the other shifting order. Each run's wall
time is ``run_time_s`` of summary.json (compile excluded; one run each: on a shared 2-core
virtual machine the host's steal time can change the same run's time by 2x and more, so rank
the cheap levers by interleaved timings, docs/performance.md, "The cheap levers, per step").
The errors are deterministic.
Writes experiments/results/<name>.csv and <name>.png.

    python experiments/benchmarks/pareto.py                 # nx 25, 50, 100 (~10 min)
    python experiments/benchmarks/pareto.py --nx 25 50
    python experiments/benchmarks/pareto.py --scene cylinder --nx 5 6   # D/dx (5-8 min)
    python experiments/benchmarks/pareto.py --scene cylinder-strouhal --nx 5 6 8   # D/dx (~1 h)
    python experiments/benchmarks/pareto.py --scene cylinder-strouhal --nx 8 --variants cubic \
        --into docs/figures/pareto_cylinder_strouhal.csv     # rerun rows of a stored study
    python experiments/benchmarks/pareto.py --scene cylinder-strouhal \
        --table docs/figures/pareto_cylinder_strouhal.csv     # its table (the cylinder studies)
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import pathlib

import jax

import jaxsph
from jaxsph import health
from jaxsph.scenes import PRESETS

jax.config.update("jax_enable_x64", True)  # float64, the default precision, needs it

RESULTS = pathlib.Path(__file__).parents[1] / "results"
VARIANTS = {
    "default": {},
    "float32": {"precision": "float32"},
    "cg_tol 1e-4": {"cg_tol": 1e-4},
    "cg_tol 1e-6": {"cg_tol": 1e-6},
    "cfl 0.5": {"cfl": 0.5},
    "cfl 0.125": {"cfl": 0.125},
    "no shifting": {"shifting": False},
    "shifting order 1": {"shifting_order": 1},
    "shifting order 2": {"shifting_order": 2},
    "quintic": {"kernel": "quintic_spline"},
    "cubic": {"kernel": "cubic_spline"},
    "float32, cfl 0.5": {"precision": "float32", "cfl": 0.5},
    # the shared fast preset, where a scene has its own (scenes.SCENES[...].presets)
    "shared fast": PRESETS["fast"],
}
CYLINDER_VARIANTS = (  # the cylinder's fast preset is float32 alone
    "shared fast",
    "cg_tol 1e-4",
    "cg_tol 1e-6",
    "cfl 0.5",
    "cfl 0.125",
    "shifting order 1",
)


@dataclasses.dataclass(frozen=True)
class Study:
    """One trade study: scene, resolution parameter, fixed parameters, error measure."""

    scene: str
    size: str  # the resolution parameter
    fixed: dict
    variants: tuple[str, ...]  # keys of VARIANTS (each scene's default order is not one)
    resolutions: tuple[int, ...]
    error: str  # the error column
    title: str
    # (metric, reference): error = |metric - reference| / reference; None: the scene's own
    reference: tuple[str, float] | None = None


STUDIES = {
    "taylor-green": Study(
        scene="taylor-green",
        size="nx",
        fixed={},
        variants=tuple(k for k in VARIANTS if k not in ("shifting order 1", "shared fast")),
        resolutions=(25, 50, 100),
        error="velocity_l2_rel_error",
        title="Taylor-Green, Re 100",
    ),
    # the 4 D + 8 D x 8 D channel (blockage 0.125): docs/performance.md, "The speed-accuracy trade"
    "cylinder": Study(
        scene="cylinder",
        size="resolution",
        fixed={"re": 40.0, "width": 8.0, "t_end": 40.0, "average_window": 10.0},
        variants=CYLINDER_VARIANTS,
        resolutions=(5, 6),
        error="wake_length_rel_error",
        title="cylinder, Re 40, blockage 0.125",
        reference=("wake_length_over_d", 2.24),  # middle of the 2.13-2.35 band
    ),
    # the validation channel of docs/validation/cylinder.md, kicked, St over t = 25-45
    "cylinder-strouhal": Study(
        scene="cylinder",
        size="resolution",
        fixed={
            "re": 100.0,
            "upstream": 10.0,
            "downstream": 12.0,
            "width": 20.0,
            "kick": 1.0,
            "t_end": 45.0,
            "average_window": 20.0,
        },
        variants=(*CYLINDER_VARIANTS, "no shifting", "cubic", "quintic"),
        resolutions=(5, 6, 8),
        error="strouhal_rel_error",
        title="cylinder, Re 100, blockage 0.05: St against Williamson",
        reference=("strouhal", -3.3265 / 100 + 0.1816 + 1.6e-4 * 100),  # Williamson 1988
    ),
}


def pareto_front(rows: list[dict], error: str) -> list[dict]:
    """Rows not dominated in (wall time, error), fastest first."""
    ok = sorted((r for r in rows if r["status"] == "ok"), key=lambda r: r["run_time_s"])
    front, best = [], float("inf")
    for r in ok:
        if r[error] < best:
            front.append(r)
            best = r[error]
    return front


def run_row(study: Study, nx: int, label: str, variant: dict) -> dict:
    """One run of the study: its status, steps, times and metrics, with the error."""
    params = {**study.fixed, study.size: nx, "snapshots": 0, **variant}
    s = jaxsph.run(study.scene, throw=False, **params).summary
    row = {
        "nx": nx,
        "variant": label,
        "status": s["status"],
        "steps": s["steps"],
        "run_time_s": round(s["run_time_s"], 3),
        "compile_time_s": round(s["compile_time_s"], 2),
        **s.get("metrics", {}),
    }
    if study.reference is not None:
        metric, reference = study.reference
        if row.get(metric) is not None:
            row[study.error] = abs(row[metric] - reference) / reference
        elif row["status"] == "ok":
            row["status"] = f"ok, no {metric}"
    return row


def read_rows(path: pathlib.Path) -> list[dict]:
    """The rows of a stored CSV, numbers as floats (nx as int), empty cells dropped."""

    def value(text: str):
        try:
            return float(text)
        except ValueError:
            return text

    with path.open() as f:
        stored = list(csv.DictReader(f))
    rows = []
    for r in stored:
        row = {k: value(v) for k, v in r.items() if v != ""}
        rows.append(row | {"nx": int(row["nx"]), "variant": r["variant"], "status": r["status"]})
    return rows


def write_rows(path: pathlib.Path, rows: list[dict]) -> None:
    keys = list(dict.fromkeys(k for r in rows for k in r))
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=keys)
        writer.writeheader()
        writer.writerows(rows)


# a stopped run's diagnoses, in the table's words (the status names them in full)
STOPS = (
    ("Poisson solve did not reach", "CG short of its tolerance"),
    ("inside solid 0 (Disk", "a particle inside the body"),
    ("left the fluid region", "a particle left the fluid"),
)
LABELS = {
    "preset fast": "preset fast (the cylinder's: float32)",
    "preset balanced": "preset balanced (defaults)",
    "shared fast": "shared fast (float32, cfl 0.5, shifting order 1)",
    "cubic": "cubic spline",
    "quintic": "quintic spline",
}


def cell(row: dict | None, metric: str, reference: float) -> str:
    """``run s; metric (signed error), Cd``, or where the run stopped and why."""
    if row is None:
        return "not run"
    status = row["status"]
    stop = health.stopped_at(status)
    if stop:
        said = [words for key, words in STOPS if key in status]
        if "a particle inside the body" in said:  # the more precise of the two
            said = [words for words in said if words != "a particle left the fluid"]
        return f"stopped at t = {stop[1]:.3g}: " + ", ".join(said or [status])
    value = row[metric]
    return (
        f"{row['run_time_s']:.0f}; {value:.4f} ({100 * (value / reference - 1):+.1f} %), "
        f"{row['cd_mean']:.2f}"
    )


def markdown(study: Study, rows: list[dict]) -> str:
    """The cylinder studies' table: one line per variant, one column per resolution."""
    metric, reference = study.reference
    resolutions = sorted({r["nx"] for r in rows})
    labels = list(dict.fromkeys(r["variant"] for r in rows))
    by_key = {(r["nx"], r["variant"]): r for r in rows}
    name = metric.replace("_over_d", "/D").replace("strouhal", "St").replace("wake_length", "L")
    header = [f"D/dx {n}: run s; {name} (error), Cd" for n in resolutions]
    lines = ["| variant | " + " | ".join(header) + " |", "|---|" + "---|" * len(resolutions)]
    for label in labels:
        cells = [cell(by_key.get((n, label)), metric, reference) for n in resolutions]
        lines.append(f"| {LABELS.get(label, label)} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scene", choices=tuple(STUDIES), default="taylor-green")
    parser.add_argument("--nx", type=int, nargs="+", help="resolutions (nx or D/dx)")
    parser.add_argument("--variants", nargs="+", metavar="LABEL", help="only these rows")
    parser.add_argument(
        "--into",
        type=pathlib.Path,
        metavar="CSV",
        help="merge the rows into this stored CSV (replacing rows of the same nx and variant) "
        "and draw the figure beside it",
    )
    parser.add_argument(
        "--table", type=pathlib.Path, metavar="CSV", help="print the markdown table of a CSV"
    )
    args = parser.parse_args()
    study = STUDIES[args.scene]
    if args.table:
        print(markdown(study, read_rows(args.table)))
        return
    error = study.error
    variants = [(k, VARIANTS[k]) for k in study.variants]
    plan = [(f"preset {name}", {"preset": name}) for name in PRESETS] + variants
    if args.variants:
        unknown = set(args.variants) - {label for label, _ in plan}
        if unknown:
            parser.error(
                f"--variants: unknown {sorted(unknown)}; choose from {[k for k, _ in plan]}"
            )
        plan = [(label, v) for label, v in plan if label in args.variants]
    RESULTS.mkdir(exist_ok=True)
    name = "pareto" if args.scene == "taylor-green" else f"pareto_{args.scene.replace('-', '_')}"
    path = args.into or RESULTS / f"{name}.csv"
    rows = read_rows(path) if args.into else []
    for nx in args.nx or study.resolutions:
        for label, variant in plan:
            row = run_row(study, nx, label, variant)
            print(row, flush=True)
            rows = [r for r in rows if (r["nx"], r["variant"]) != (nx, label)] + [row]
            write_rows(path, rows)
    front = pareto_front(rows, error)
    print(f"Pareto front ({error}):")
    for r in front:
        line = f"  {study.size} {r['nx']:4d} {r['variant']:22s} {r['run_time_s']:8.2f} s"
        print(f"{line} {100 * r[error]:.3f} %")
    plot(rows, front, path.with_suffix(".png"), error=error, size=study.size, title=study.title)


def plot(rows, front, path, *, error, size, title) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 5))
    for nx, marker in zip(sorted({r["nx"] for r in rows}), "os^D", strict=False):
        pts = [r for r in rows if r["nx"] == nx and r["status"] == "ok"]
        ax.loglog(
            [r["run_time_s"] for r in pts],
            [r[error] for r in pts],
            marker,
            alpha=0.6,
            label=f"{size} = {nx}",
        )
        for r in pts:
            if r["variant"].startswith("preset"):
                ax.annotate(r["variant"][7:], (r["run_time_s"], r[error]), fontsize=7)
    ax.loglog(
        [r["run_time_s"] for r in front],
        [r[error] for r in front],
        "k-",
        lw=0.8,
        label="Pareto front",
    )
    ax.set_xlabel("wall time after compilation [s] (2-core CPU)")
    ax.set_ylabel(error.replace("_", " "))
    ax.set_title(title)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    main()
