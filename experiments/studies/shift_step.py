"""The cylinder's time-step dependence as a dependence on the size of one shift step.

Xu's shift moves a particle by ``C U_max dt sum_j (rbar/r_ij)^2 n_ij`` per step: at fixed C a
smaller dt also makes each shift step smaller. This study separates the two: D/dx 8 in the
default 4 D + 8 D x 10 D channel, Re 100 kicked (St and Cd over t = 25-45, one member
perturbed by 1e-3 dx) and Re 40 (L/D and Cd over t = 30-40), over a grid of shift coefficient
C and cfl, Re 60 and 150 kicked (t = 30-60) at two C, plus two variants at a fixed rate of
shifting per unit time, set in this script:

- ``every-other``: the shift of 2 dt applied on every other step only (the step size of
  cfl 2c at cfl c);
- ``substeps-2``: each step's shift taken as two shifts of dt/2, the second from the pair
  geometry after the first (the step size of cfl c/2 at cfl c);

and the Fickian shift (``shifting_model=fickian``, A = 10 C) at the same C and cfl.

Each row records St, Cd, L/D, the fraction of fluid particle-steps whose shift hit the cap
and the rms shift per step over dx, both over the averaging window (``shift_capped``,
``shift_rms`` of the time history), with the commit it ran on. Writes
docs/figures/shift_step.json (``--out``; ``--append`` adds rows to it); ``--table FILE``
prints the markdown table of a stored record.

    python experiments/studies/shift_step.py                 # every row (about 50 min, 2 cores)
    python experiments/studies/shift_step.py --rows 0 1      # some rows
    python experiments/studies/shift_step.py --table docs/figures/shift_step.json
"""

from __future__ import annotations

import argparse
import json
import pathlib
import time
import warnings

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from jaxsph import boundaries, driver, integrate, io, operators, scenes, shifting
from jaxsph.diagnostics import MeasurementWarning

jax.config.update("jax_enable_x64", True)

OUT = pathlib.Path(__file__).parents[2] / "docs" / "figures" / "shift_step.json"
CASES = {
    100: {"re": 100, "resolution": 8, "kick": 1.0, "t_end": 45.0, "average_window": 20.0},
    40: {"re": 40, "resolution": 8, "t_end": 40.0, "average_window": 10.0},
    60: {"re": 60, "resolution": 8, "kick": 1.0, "t_end": 60.0, "average_window": 30.0},
    150: {"re": 150, "resolution": 8, "kick": 1.0, "t_end": 60.0, "average_window": 30.0},
}
# (Re, shift coefficient, cfl, variant)
ROWS = (
    (100, 0.2, 0.25, None),
    (100, 0.2, 0.125, None),
    (100, 0.2, 0.0625, None),
    (100, 0.1, 0.25, None),
    (100, 0.1, 0.125, None),
    (100, 0.05, 0.25, None),
    (100, 0.05, 0.125, None),
    (100, 0.025, 0.25, None),
    (100, 0.2, 0.125, "every-other"),
    (100, 0.2, 0.25, "substeps-2"),
    (40, 0.2, 0.25, None),
    (40, 0.2, 0.125, None),
    (40, 0.05, 0.25, None),
    (40, 0.05, 0.125, None),
    (40, 0.1, 0.25, None),
    (40, 0.1, 0.125, None),
    (60, 0.2, 0.25, None),
    (60, 0.05, 0.25, None),
    (150, 0.2, 0.25, None),
    (150, 0.05, 0.25, None),
    (100, 0.2, 0.25, "fickian"),
    (100, 0.2, 0.125, "fickian"),
    (40, 0.2, 0.25, "fickian"),
    (40, 0.2, 0.125, "fickian"),
    (60, 0.2, 0.25, "fickian"),
    (150, 0.2, 0.25, "fickian"),
)
PERTURBATION, SEED = 1e-3, 1  # the Re 100 member: fluid displaced by 1e-3 dx


def every_other(original):
    """``integrate.shift_particles`` taking the shift of 2 dt on even steps, none on odd."""

    def shift(config, state, pairs, solids, params, *fields):
        doubled = eqx.tree_at(lambda p: p.dt, params, 2 * params.dt)
        x, u, p, stats = original(config, state, pairs, solids, doubled, *fields)
        even = state.step % 2 == 0
        velocity, pressure = fields[-2], fields[-1]
        return (
            jnp.where(even, x, state.position),
            jnp.where(even, u, velocity),
            jnp.where(even, p, pressure),
            tuple(jnp.where(even, s, 0.0) for s in stats),
        )

    return shift


def two_substeps(config, state, pairs, solids, params, volume, correction, lap_terms, u, p):
    """``integrate.shift_particles`` with the shift taken in two halves of dt, the second
    from the pair geometry (same neighbours) and surfaces after the first; one transfer of
    u and p for the sum."""
    fluid = state.is_fluid
    correction = operators.correction_matrix(pairs, volume) if correction is None else correction
    speed = jnp.sqrt(jnp.max(jnp.where(fluid, jnp.sum(u**2, -1), 0.0)))
    total, capped = jnp.zeros_like(state.position), jnp.zeros(fluid.shape, bool)
    step_pairs, step_solids = pairs, solids
    for half in range(2):
        dr, cut = shifting.shifting_displacement(
            step_pairs, fluid, speed, params.dt / 2, params.shift_coefficient, config.dx
        )
        for sdf, sdf_gradient in zip(step_solids.sdf, step_solids.sdf_gradient, strict=True):
            dr = shifting.stop_at_surfaces(dr, -sdf, -sdf_gradient)
        total, capped = total + dr, capped | cut
        if half == 0:
            step_pairs = operators.pair_geometry(config, state.position + total, pairs)
            step_solids = boundaries.solid_geometry(config.solids, state.position + total)
    shifted_u, shifted_p = shifting.taylor_correct(pairs, correction, volume, total, u, p)
    if config.shifting_order == 2:
        shifted_u = shifted_u + shifting.second_order_transfer(pairs, lap_terms, total)
    return (
        state.position + total,
        jnp.where(fluid[:, None], shifted_u, u),
        jnp.where(fluid, shifted_p, p),
        integrate.shift_statistics(fluid, capped, total, config.dx),
    )


def run_row(re: int, coefficient: float, cfl: float, variant: str | None) -> dict:
    values = {**CASES[re], "shift_coefficient": coefficient, "cfl": cfl, "snapshots": 0}
    # the study is of Xu's shift's step; the Fickian rows are its comparison
    values["shifting_model"] = "fickian" if variant == "fickian" else "xu"
    scene = scenes.build("cylinder", values)
    if "kick" in CASES[re]:
        scene = scenes.perturbed(scene, PERTURBATION, SEED)
    original = integrate.shift_particles
    # the driver keeps one compiled program per configuration, traced with the shift of the
    # first row that built it: a variant needs its own trace, and the next row the original's
    swapped = variant in ("every-other", "substeps-2")
    if swapped:
        driver._COMPILED.clear()
    integrate.shift_particles = {
        "every-other": every_other(original),
        "substeps-2": two_substeps,
    }.get(variant, original)
    start = time.perf_counter()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", MeasurementWarning)
            result = driver.simulate(scene, throw=False)
    finally:
        integrate.shift_particles = original
        if swapped:
            driver._COMPILED.clear()
    history, metrics = result.history, result.summary["metrics"]
    late = np.asarray(history["time"]) > values["t_end"] - values["average_window"]

    def window_mean(name):  # None for a run that stopped before the window
        return float(np.mean(np.asarray(history[name])[late])) if late.any() else None

    return {
        "re": re,
        "shift_coefficient": coefficient,
        "cfl": cfl,
        "variant": variant,
        "status": result.summary["status"][:80],
        "steps": result.summary["steps"],
        "strouhal": metrics.get("strouhal"),
        "cd_mean": metrics.get("cd_mean"),
        "wake_length_over_d": metrics.get("wake_length_over_d"),
        "shift_capped_window": window_mean("shift_capped"),
        "shift_rms_window": window_mean("shift_rms"),
        "wall_time_s": round(time.perf_counter() - start, 1),
        **io.code_version(),
    }


def fmt(value, digits):
    return "-" if value is None else f"{value:.{digits}f}"


def print_table(record: dict) -> None:
    print("| Re | C | cfl | variant | C x cfl | St | Cd | L/D | capped | rms shift / dx |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in record["rows"]:
        ok = r["status"] == "ok"
        capped = "-" if r["shift_capped_window"] is None else f"{r['shift_capped_window']:.1%}"
        print(
            f"| {r['re']} | {r['shift_coefficient']:g} | {r['cfl']:g} | {r['variant'] or ''} "
            f"| {r['shift_coefficient'] * r['cfl']:.4g} "
            f"| {fmt(r['strouhal'], 4) if ok else r['status'].split(':')[0]} "
            f"| {fmt(r['cd_mean'], 3)} "
            f"| {fmt(r['wake_length_over_d'], 3)} | {capped} | {fmt(r['shift_rms_window'], 4)} |"
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--rows", type=int, nargs="+", help="indices into ROWS (default: all)")
    parser.add_argument("--out", type=pathlib.Path, default=OUT)
    parser.add_argument("--append", action="store_true", help="add the rows to --out's")
    parser.add_argument("--table", type=pathlib.Path, help="print the table of a stored record")
    args = parser.parse_args()
    if args.table:
        print_table(json.loads(args.table.read_text()))
        return
    record = {"command": "python experiments/studies/shift_step.py", "rows": []}
    if args.append:
        record = json.loads(args.out.read_text())
    for index in args.rows if args.rows is not None else range(len(ROWS)):
        row = run_row(*ROWS[index])
        print(json.dumps(row), flush=True)
        record["rows"].append(row)
        io.write_json_atomic(args.out, record)
    print_table(record)


if __name__ == "__main__":
    main()
