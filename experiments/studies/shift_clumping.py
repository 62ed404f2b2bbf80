"""The Fickian shift's anti-clumping term (``shifting_clumping`` R, Lind et al. 2012) on the
cylinder at Re 100: which coarse runs it keeps running and what it moves.

Each case is a row of the Strouhal trade (``experiments/benchmarks/pareto.py --scene
cylinder-strouhal``: the 10 D + 12 D x 20 D channel, kicked, St over t = 25-45) rerun with
``--set shifting_clumping=R``; the table sets each beside the trade's stored row without the
term (docs/figures/pareto_cylinder_strouhal.csv) and the St and Cd of Williamson's fit and of
the row. Writes docs/figures/shift_clumping.json (``--out``).

    python experiments/studies/shift_clumping.py run [--clumping 0.05]     # ~20 min on 2 cores
    python experiments/studies/shift_clumping.py table
"""

from __future__ import annotations

import argparse
import csv
import json
import pathlib
import sys

import jax

import jaxsph
from jaxsph import health, io

jax.config.update("jax_enable_x64", True)  # float64, the default precision, needs it

ROOT = pathlib.Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "experiments" / "benchmarks"))
import pareto  # noqa: E402  (its Strouhal study's channel and variants)

STUDY = pareto.STUDIES["cylinder-strouhal"]
STORE = ROOT / "docs" / "figures" / "shift_clumping.json"
TRADE = ROOT / "docs" / "figures" / "pareto_cylinder_strouhal.csv"
# (D/dx, the trade's variant): the Wendland C2 default and the runs that stop without the term
CASES = (
    (5, "preset balanced"),
    (6, "preset balanced"),
    (8, "preset balanced"),
    (5, "cubic"),
    (5, "quintic"),
    (6, "quintic"),
    (5, "shared fast"),
)


def variant_params(label: str) -> dict:
    """The trade's parameters of ``label`` (a preset or a variant)."""
    if label.startswith("preset "):
        return {"preset": label.removeprefix("preset ")}
    return dict(pareto.VARIANTS[label])


def run(clumping: float, out: pathlib.Path) -> None:
    rows = []
    for resolution, label in CASES:
        params = {
            **STUDY.fixed,
            "resolution": resolution,
            "snapshots": 0,
            **variant_params(label),
            "shifting_clumping": clumping,
        }
        s = jaxsph.run(STUDY.scene, throw=False, **params).summary
        metrics = s.get("metrics", {})
        rows.append(
            {
                "resolution": resolution,
                "variant": label,
                "shifting_clumping": clumping,
                "status": s["status"],
                "strouhal": metrics.get("strouhal"),
                "cd_mean": metrics.get("cd_mean"),
                "shift_capped_fraction": s.get("shift_capped_fraction"),
                "run_time_s": round(s["run_time_s"], 1),
            }
        )
        print(json.dumps(rows[-1]), flush=True)
    commit = (io.code_version()["commit"] or "")[:7]
    command = "python experiments/studies/shift_clumping.py " + " ".join(sys.argv[1:])
    out.write_text(json.dumps({"commit": commit, "command": command, "rows": rows}, indent=1))
    print(f"wrote {out}")


def _outcome(status: str, value: str | float | None, digits: int, stop: bool = True) -> str:
    """The value, or where the run stopped (``stop``; else a dash)."""
    if not status.startswith("ok"):
        return f"stops at t = {health.stopped_at(status)[1]:.3g}" if stop else "-"
    return f"{float(value):.{digits}f}"


def table(store: pathlib.Path) -> str:
    """Each case with and without the term: St, Cd, the capped fraction."""
    stored = json.loads(store.read_text())
    with TRADE.open() as f:
        trade = {(int(r["nx"]), r["variant"]): r for r in csv.DictReader(f)}
    williamson = STUDY.reference[1]
    r = f"R {stored['rows'][0]['shifting_clumping']:g}"
    lines = [
        f"| D/dx | variant | St, R 0 | St, {r} | Cd, R 0 | Cd, {r} | capped, {r} |",
        "|---|---|---|---|---|---|---|",
    ]
    for row in stored["rows"]:
        base = trade[row["resolution"], row["variant"]]
        ok = row["status"].startswith("ok")
        lines.append(
            "| "
            + " | ".join(
                [
                    str(row["resolution"]),
                    row["variant"],
                    _outcome(base["status"], base["strouhal"], 4),
                    _outcome(row["status"], row["strouhal"], 4),
                    _outcome(base["status"], base["cd_mean"], 3, stop=False),
                    _outcome(row["status"], row["cd_mean"], 3, stop=False),
                    f"{100 * row['shift_capped_fraction']:.0f} %" if ok else "",
                ]
            )
            + " |"
        )
    lines.append("")
    lines.append(
        f"Williamson's St at Re 100: {williamson:.4f}. Measured on: 2-core x86 CPU VM, float64, "
        f"commit {stored['commit']}, beside other jobs."
    )
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    commands = parser.add_subparsers(dest="command", required=True)
    go = commands.add_parser("run", help="run the cases with the term")
    go.add_argument("--clumping", type=float, default=0.05, help="R")
    go.add_argument("--out", type=pathlib.Path, default=STORE)
    show = commands.add_parser("table", help="the markdown table from the stored runs")
    show.add_argument("--store", type=pathlib.Path, default=STORE)
    args = parser.parse_args()
    if args.command == "run":
        run(args.clumping, args.out)
    else:
        print(table(args.store))


if __name__ == "__main__":
    main()
