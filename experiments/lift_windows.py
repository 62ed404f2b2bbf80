"""Lift and drag per time window of a finished cylinder run: is the shedding saturated, is a
weak wake oscillation growing or decaying? (issue #3)

Reads ``history.h5`` of a run folder (or of a sweep member, ``OUT/members/NNN``), filters the
forces as the run's metrics do (``cylinder.force_coefficients``, 1 D/U running mean) and
prints, per window counted back from the end, the mean and amplitude ((max - min) / 2) of Cl,
its rms, the Strouhal number of the window's lift (``diagnostics.strouhal_number``: does St
still drift while the amplitude grows?), the mean Cd, and the shedding mode's envelope A and
growth rate d ln A / dt (``diagnostics.lift_envelope`` around the St of the record's second
half, the saturated shedding of a run long enough to show its growth; a least-squares slope of
ln A over the window; unreliable in the first and last window, where the envelope's mirror
image joins).
``--landau A_LO A_HI`` also fits the Stuart-Landau amplitude equation,
d ln A / dt = sigma - l A^2, over the samples of the growth phase with A_LO < A < A_HI
(before A first exceeds A_HI) and prints sigma (the linear growth rate) and l.

    python experiments/lift_windows.py runs/cylinder --window 20
    python experiments/lift_windows.py runs/cylinder --window 10 --landau 0.03 0.15
"""

from __future__ import annotations

import argparse
import pathlib

import numpy as np

from jaxsph.diagnostics import lift_envelope, strouhal_number
from jaxsph.io import read_history
from jaxsph.scenes.cylinder import FORCE_SCALE, force_coefficients


def lift_and_envelope(history: dict, force_filter: float = 1.0):
    """Filtered Cl and Cd of a cylinder run's ``history`` (as its metrics filter them), the
    Strouhal number of the record's second half and the lift envelope A(t) at it."""
    t = history["time"]
    cd_p, cd_v, cl = force_coefficients(
        history, dt=float(t[1] - t[0]), force_filter=force_filter, scale=FORCE_SCALE
    )
    cl = np.asarray(cl)
    half = t > 0.5 * (t[0] + t[-1])
    st = float(strouhal_number(t[half], cl[half]))
    return cl, np.asarray(cd_p + cd_v), st, np.asarray(lift_envelope(t, cl, st))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", type=pathlib.Path, help="run folder (with history.h5)")
    parser.add_argument("--window", type=float, default=20.0, help="window length [D/U]")
    parser.add_argument("--force-filter", type=float, default=1.0, help="as the run's [D/U]")
    parser.add_argument("--landau", type=float, nargs=2, metavar=("A_LO", "A_HI"))
    args = parser.parse_args()
    history = read_history(args.run / "history.h5")
    t = history["time"]
    cl, cd, _, envelope = lift_and_envelope(history, args.force_filter)
    n = int(np.ceil((t[-1] - t[0]) / args.window - 1e-9))
    edges = np.maximum(t[-1] - args.window * np.arange(n, -1, -1), t[0] - (t[1] - t[0]))
    log_a = np.log(envelope)
    print(
        "| t | Cl mean | Cl amplitude | Cl rms | St | Cd mean | A | d ln A / dt |\n"
        "|---|---|---|---|---|---|---|---|"
    )
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        sel = (t > lo) & (t <= hi)
        c = cl[sel]
        st = float(strouhal_number(t[sel], c))
        rate = np.polyfit(t[sel], log_a[sel], 1)[0]
        print(
            f"| {lo:.0f}-{hi:.0f} | {c.mean():+.4f} | {(c.max() - c.min()) / 2:.4f} "
            f"| {c.std():.4f} | {st:.4f} | {cd[sel].mean():.3f} "
            f"| {envelope[sel].mean():.4f} | {rate:+.4f} |"
        )
    if args.landau:
        a_lo, a_hi = args.landau
        above = envelope > a_hi
        growth = np.arange(t.size) < (np.argmax(above) if above.any() else t.size)
        sel = growth & (envelope > a_lo)
        if sel.sum() < 3:
            raise SystemExit(f"--landau: fewer than 3 samples with {a_lo} < A before A > {a_hi}")
        slope, sigma = np.polyfit(envelope[sel] ** 2, np.gradient(log_a, t)[sel], 1)
        print(
            f"Stuart-Landau fit over t = {t[sel].min():.1f}-{t[sel].max():.1f} "
            f"({a_lo} < A < {a_hi}): sigma = {sigma:+.4f} U/D, l = {-slope:.3f}"
        )


if __name__ == "__main__":
    main()
