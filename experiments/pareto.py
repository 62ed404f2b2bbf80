"""The speed-accuracy trade for the Taylor-Green vortex (issue #5): error at t = 1 (Re 100)
against wall time after compilation, over resolution, precision, CG tolerance, time-step
factor, shifting and kernel; the Pareto front; the presets' points.

For each nx, one factor at a time around the default numerics (float64, cg_tol 1e-8, cfl
0.25, shifting C = 0.2, Wendland C2, h/dx 1.3), plus the three presets. Each run's wall time is
``run_time_s`` of summary.json (compile excluded; one run each, so expect ~10 % noise on this
2-core machine). Writes experiments/results/pareto.csv and pareto.png.

    python experiments/pareto.py                 # nx 25, 50, 100 (~10 min)
    python experiments/pareto.py --nx 25 50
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
    "quintic": {"kernel": "quintic_spline"},
    "cubic": {"kernel": "cubic_spline"},
    "float32, cfl 0.5": {"precision": "float32", "cfl": 0.5},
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
    parser.add_argument("--nx", type=int, nargs="+", default=[25, 50, 100])
    args = parser.parse_args()
    plan = [(f"preset {name}", {"preset": name}) for name in PRESETS] + list(VARIANTS.items())
    rows = []
    RESULTS.mkdir(exist_ok=True)
    for nx in args.nx:
        for label, variant in plan:
            result = jaxsph.run("taylor-green", throw=False, nx=nx, snapshots=0, **variant)
            s = result.summary
            row = {
                "nx": nx,
                "variant": label,
                "status": s["status"],
                "steps": s["steps"],
                "run_time_s": round(s["run_time_s"], 3),
                "compile_time_s": round(s["compile_time_s"], 2),
                **s["metrics"],
            }
            rows.append(row)
            print(row, flush=True)
    with (RESULTS / "pareto.csv").open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(dict.fromkeys(k for r in rows for k in r)))
        writer.writeheader()
        writer.writerows(rows)
    front = pareto_front(rows, "velocity_l2_rel_error")
    print("Pareto front (velocity L2 error):")
    for r in front:
        print(
            f"  nx {r['nx']:4d} {r['variant']:22s} {r['run_time_s']:8.2f} s "
            f"{100 * r['velocity_l2_rel_error']:.3f} %"
        )
    plot(rows, front, RESULTS / "pareto.png")


def plot(rows, front, path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 5))
    for nx, marker in zip(sorted({r["nx"] for r in rows}), "os^D", strict=False):
        pts = [r for r in rows if r["nx"] == nx and r["status"] == "ok"]
        ax.loglog(
            [r["run_time_s"] for r in pts],
            [r["velocity_l2_rel_error"] for r in pts],
            marker,
            alpha=0.6,
            label=f"nx = {nx}",
        )
        for r in pts:
            if r["variant"].startswith("preset"):
                ax.annotate(
                    r["variant"][7:], (r["run_time_s"], r["velocity_l2_rel_error"]), fontsize=7
                )
    ax.loglog(
        [r["run_time_s"] for r in front],
        [r["velocity_l2_rel_error"] for r in front],
        "k-",
        lw=0.8,
        label="Pareto front",
    )
    ax.set_xlabel("wall time after compilation [s] (2-core CPU)")
    ax.set_ylabel("velocity L2 relative error at t = 1")
    ax.set_title("Taylor-Green, Re 100")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    main()
