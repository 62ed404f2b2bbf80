"""Sensitivity of the results to the numerical-model choices: the pressure
gradient blend (0 = sum model, 1 = corrected difference), the density-relaxation coefficient
alpha and the shifting coefficient, at a steady (Re 20) and a shedding (Re 100) cylinder.

For each Re (D/dx 6, 3 D upstream, 8 D downstream, 6 D wide, blockage 1/6), at the default
numerics (blend 1, alpha 0, shifting C 0.2; ``gradient_model=blend`` so the blend is a
parameter):

1. spin up from rest (t = 30 D/U at Re 20, 60 at Re 100);
2. local sensitivities: d<Cd>/d(theta) over 10 steps from the spun-up state by reverse mode,
   checked against central differences of the same program (step 1e-4), the horizon over which
   autodiff is exact (``experiments/studies/gradient_horizon.py``);
3. long-time sensitivities: differences of <Cd> and of L/D (Re 20) or St (Re 100) over
   ``--long`` D/U from the same spun-up state, one compiled rollout per Re: one-sided into
   the allowed range for the blend (1 - 0.05) and alpha (0 + 0.05), central for C (+- 0.05).
   (A base of blend 0.95 with alpha 0.05 lost a particle through the side wall at t = 23.9 at
   Re 20; each of the two alone ran.)

Writes experiments/results/model_sensitivity.json and prints a Markdown table.

    python experiments/studies/model_sensitivity.py            # ~15 min on 2 cores
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import pathlib
import time

import jax

import jaxsph
from jaxsph import scenes, sensitivity
from jaxsph.driver import history_dict
from jaxsph.integrate import rollout
from jaxsph.state import describe_status

jax.config.update("jax_enable_x64", True)  # float64, the default precision, needs it

RESULTS = pathlib.Path(__file__).parents[1] / "results"
BASE = {
    "shifting_model": "xu",  # the stored record's shift (docs/validation/gradients.md)
    "resolution": 6,
    "upstream": 3.0,
    "downstream": 8.0,
    "width": 6.0,
    "gradient_model": "blend",
    "gradient_blend": 1.0,
    "alpha": 0.0,
    "shift_coefficient": 0.2,
}
PARAMS = ("gradient_blend", "alpha", "shift_coefficient")
# long-time difference: theta + lo and theta + hi (0: the base run), inside the allowed range
OFFSETS = {"gradient_blend": (-0.05, 0.0), "alpha": (0.0, 0.05), "shift_coefficient": (-0.05, 0.05)}
FD_STEP = 1e-4  # local central-difference step
LOCAL_STEPS = 10
SPIN_UP = {20.0: 30.0, 100.0: 60.0}


def long_time_metrics(scene, start, final, diags) -> dict:
    """The scene's own <Cd> over the rollout, and St (shedding) or L/D (steady)."""
    metrics = scene.metrics(start, final, history_dict(diags))
    key = "strouhal" if scene.values["re"] >= 45 else "wake_length_over_d"
    values = {k: None if metrics[k] is None else float(metrics[k]) for k in ("cd_mean", key)}
    return {**values, "status": int(final.status)}


def study(re: float, long_time: float) -> dict:
    start = time.perf_counter()
    values = {**BASE, "re": re, "t_end": SPIN_UP[re], "average_window": 1e6}
    spin = jaxsph.run("cylinder", **values)
    state = spin.final
    scene = scenes.build("cylinder", values)
    theta = sensitivity.base_values(scene, PARAMS)
    result = {"re": re, "spin_up_regime": spin.summary["metrics"]["regime"], "local": {}}

    # 1. local: reverse mode over LOCAL_STEPS against central differences of the same program
    short = dataclasses.replace(scene, state=state, n_steps=LOCAL_STEPS)
    f = jax.jit(sensitivity.output_fn(short, "cd_mean"))
    grad = jax.jit(jax.grad(sensitivity.output_fn(short, "cd_mean")))(theta)
    for name in PARAMS:
        plus = f({**theta, name: theta[name] + FD_STEP})
        minus = f({**theta, name: theta[name] - FD_STEP})
        fd = float(plus - minus) / (2 * FD_STEP)
        ad = float(grad[name])
        result["local"][name] = {"autodiff": ad, "fd": fd, "rel_diff": abs(ad - fd) / abs(fd)}

    # 2. long time: central differences of the long-time statistics, one compiled rollout
    n_long = round(long_time / float(scene.params.dt))
    run_long = jax.jit(lambda s, p: rollout(scene.config, s, p, n_long))
    base = long_time_metrics(scene, state, *run_long(state, scene.params)[:2])
    result["long_time_base"] = base
    result["long"] = {}
    for name in PARAMS:
        ends = []
        for offset in OFFSETS[name]:
            params = sensitivity.apply(scene, {**theta, name: theta[name] + offset})
            ends.append(
                base
                if offset == 0
                else long_time_metrics(scene, state, *run_long(state, params)[:2])
            )
        lo, hi = OFFSETS[name]
        result["long"][name] = {
            key: (ends[1][key] - ends[0][key]) / (hi - lo)
            if all(e["status"] == 0 and e[key] is not None for e in ends)
            else None
            for key in base
            if key != "status"
        }
        result["long"][name]["stops"] = [describe_status(e["status"]) for e in ends]
    result["long_time_d_over_u"] = n_long * float(scene.params.dt)
    result["wall_s"] = round(time.perf_counter() - start, 1)
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--re", type=float, nargs="+", default=[20.0, 100.0])
    parser.add_argument("--long", type=float, default=20.0, help="long-time window [D/U]")
    args = parser.parse_args()
    results = []
    for re in args.re:
        results.append(study(re, args.long))
        print(json.dumps(results[-1]), flush=True)
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "model_sensitivity.json").write_text(json.dumps(results, indent=1))
    print(
        "\n| Re | parameter | d<Cd>/d, 10 steps: autodiff (FD rel. diff.) | long time: d<Cd>/d "
        "| long time: d(L/D or St)/d |"
    )
    print("|---|---|---|---|---|")
    for r in results:
        for name in PARAMS:
            loc, lng = r["local"][name], r["long"][name]
            other = lng.get("strouhal", lng.get("wake_length_over_d"))
            fmt = lambda v: "failed" if v is None or math.isnan(v) else f"{v:.3g}"  # noqa: E731
            print(
                f"| {r['re']:g} | {name} | {loc['autodiff']:.3g} ({loc['rel_diff']:.1e}) "
                f"| {fmt(lng['cd_mean'])} | {fmt(other)} |"
            )


if __name__ == "__main__":
    main()
