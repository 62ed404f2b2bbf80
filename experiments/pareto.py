"""The speed-accuracy trade (issue #5): error against wall time after compilation, over
resolution, precision, CG tolerance, time-step factor, shifting and kernel; the Pareto front;
the presets' points. Taylor-Green: velocity error at t = 1 (Re 100). Cylinder (``--scene
cylinder``): |L/D - 2.24| / 2.24 at Re 40 (2.24: the middle of the 2.13-2.35 reference band of
``wake_length.csv``), the 4 D + 8 D x 8 D channel (blockage 0.125), t = 40, so the error
includes the confinement's bias, which no numerical setting removes.

For each nx, one factor at a time around the default numerics (float64, cg_tol 1e-8, cfl
0.25, shifting C = 0.2 with the scene's transfer order (1 for TGV, 2 for the cylinder), Wendland
C2, h/dx 1.3), plus the three presets and the other shifting order. Each run's wall time is
``run_time_s`` of summary.json (compile excluded; one run each, so expect ~10 % noise on this
2-core machine). Writes experiments/results/pareto.csv and pareto.png.

    python experiments/pareto.py                 # nx 25, 50, 100 (~10 min)
    python experiments/pareto.py --nx 25 50
    python experiments/pareto.py --scene cylinder --nx 5 6   # D/dx (~15 min)
"""

from __future__ import annotations

import argparse
import csv
import pathlib

import jaxsph
from jaxsph.scenes import PRESETS

RESULTS = pathlib.Path(__file__).parent / "results"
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
}
# the 4 D + 8 D x 8 D channel (blockage 0.125) of docs/speed.md, "The trade for the cylinder"
CYLINDER = {"re": 40.0, "width": 8.0, "t_end": 40.0, "average_window": 10.0}
SCENE_VARIANTS = {  # each scene's default shifting order is not a variant of its own
    "taylor-green": tuple(k for k in VARIANTS if k != "shifting order 1"),
    "cylinder": (
        "float32",
        "cg_tol 1e-4",
        "cg_tol 1e-6",
        "cfl 0.5",
        "cfl 0.125",
        "shifting order 1",
    ),
}
WAKE_LENGTH_RE40 = 2.24  # middle of the 2.13-2.35 band (wake_length.csv)
SCENE_SETUP = {
    # scene: (resolution parameter, fixed parameters, error column, plot title)
    "taylor-green": ("nx", {}, "velocity_l2_rel_error", "Taylor-Green, Re 100"),
    "cylinder": (
        "resolution",
        CYLINDER,
        "wake_length_rel_error",
        "cylinder, Re 40, blockage 0.125",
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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scene", choices=tuple(SCENE_SETUP), default="taylor-green")
    parser.add_argument("--nx", type=int, nargs="+", help="resolutions (nx or D/dx)")
    args = parser.parse_args()
    size, fixed, error, title = SCENE_SETUP[args.scene]
    resolutions = args.nx or ([25, 50, 100] if args.scene == "taylor-green" else [5, 6])
    variants = [(k, VARIANTS[k]) for k in SCENE_VARIANTS[args.scene]]
    plan = [(f"preset {name}", {"preset": name}) for name in PRESETS] + variants
    rows = []
    RESULTS.mkdir(exist_ok=True)
    name = "pareto" if args.scene == "taylor-green" else f"pareto_{args.scene}"
    for nx in resolutions:
        for label, variant in plan:
            params = {**fixed, size: nx, "snapshots": 0, **variant}
            result = jaxsph.run(args.scene, throw=False, **params)
            s = result.summary
            row = {
                "nx": nx,
                "variant": label,
                "status": s["status"],
                "steps": s["steps"],
                "run_time_s": round(s["run_time_s"], 3),
                "compile_time_s": round(s["compile_time_s"], 2),
                **s.get("metrics", {}),
            }
            if args.scene == "cylinder" and row.get("wake_length_over_d") is not None:
                row[error] = abs(row["wake_length_over_d"] - WAKE_LENGTH_RE40) / WAKE_LENGTH_RE40
            elif args.scene == "cylinder":
                row["status"] = row["status"] if row["status"] != "ok" else "ok, no steady wake"
            rows.append(row)
            print(row, flush=True)
            with (RESULTS / f"{name}.csv").open("w", newline="") as f:
                keys = list(dict.fromkeys(k for r in rows for k in r))
                writer = csv.DictWriter(f, fieldnames=keys)
                writer.writeheader()
                writer.writerows(rows)
    front = pareto_front(rows, error)
    print(f"Pareto front ({error}):")
    for r in front:
        line = f"  {size} {r['nx']:4d} {r['variant']:22s} {r['run_time_s']:8.2f} s"
        print(f"{line} {100 * r[error]:.3f} %")
    plot(rows, front, RESULTS / f"{name}.png", error=error, size=size, title=title)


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
