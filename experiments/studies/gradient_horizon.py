"""Horizon study: autodiff vs finite differences of d<Cd>/dRe and dSt/dRe as the
differentiated horizon grows, and windowed (truncated) gradients as the remedy.

1. Spin up the cylinder at Re 100 (D/dx 6, 3 D upstream, 8 D downstream, 6 D wide, blockage
   1/6) from rest to t = 60 D/U, where it sheds.
2. From that state, for horizons of H steps: d<Cd>_H/dRe by reverse mode (nested
   checkpointing) against a central finite difference with a relative step of 1e-4 (the
   local derivative of the same program) and with a step of 5 % (Re 95 / 105).
3. Remedy: split a 1000-step reference trajectory into windows of W = 10 steps and average
   d<Cd>_W/dRe over the windows, each started from the reference state with no gradient
   flowing into it (truncated backpropagation). Its bias is measured against the slope of a
   sweep of <Cd> over the 1000 steps at Re 90 ... 110 (linear fit).
4. dSt/dRe at Re 100: autodiff over the longest horizon, the sweep slope, and Williamson's
   relation St = -3.3265/Re + 0.1816 + 1.6e-4 Re (slope 4.93e-4 at Re 100).

Writes experiments/results/gradient_horizon{,_quick}.json and .png.

    python experiments/studies/gradient_horizon.py --quick  # horizons to 100 steps, reference 300
    python experiments/studies/gradient_horizon.py          # horizons to 300 steps, reference 1000
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import pathlib
import time

import jax
import jax.numpy as jnp
import numpy as np

import jaxsph
from jaxsph import diagnostics, scenes, sensitivity
from jaxsph.driver import history_dict
from jaxsph.integrate import rollout

jax.config.update("jax_enable_x64", True)  # float64, the default precision, needs it

RESULTS = pathlib.Path(__file__).parents[1] / "results"
BASE = {
    "shifting_model": "xu",  # the stored record's shift (docs/validation/gradients.md)
    "re": 100.0,
    "resolution": 6,
    "upstream": 3.0,
    "downstream": 8.0,
    "width": 6.0,
    "average_window": 1e6,  # the whole differentiated horizon
}
SWEEP_RE = (90.0, 95.0, 100.0, 105.0, 110.0)


def williamson_slope(re: float) -> float:
    return 3.3265 / re**2 + 1.6e-4


def horizon_scene(scene, state, n_steps):
    return dataclasses.replace(scene, state=state, n_steps=n_steps)


def derivative_fns(scene, of: str, n_steps: int):
    """jit-compiled (value_and_grad, value) of ``of`` over n_steps from a given state."""

    def f(theta, state):
        return sensitivity.output_fn(horizon_scene(scene, state, n_steps), of)(theta)

    return jax.jit(jax.value_and_grad(f)), jax.jit(f)


def central_difference(f, state, re: float, rel_step: float) -> float:
    e = rel_step * re
    plus = f({"re": jnp.asarray(re + e)}, state)
    minus = f({"re": jnp.asarray(re - e)}, state)
    return float(plus - minus) / (2 * e)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args()
    horizons = [10, 20, 30, 100] if args.quick else [10, 20, 30, 100, 300]
    window = 10  # the horizon over which autodiff still agrees with FD (see the table)
    longest = 300 if args.quick else 1000  # reference trajectory and sweep window
    spin_up = 60.0

    start = time.perf_counter()
    spin = jaxsph.run("cylinder", **BASE, t_end=spin_up)
    print("spin-up", spin.summary["metrics"]["regime"], f"{time.perf_counter() - start:.0f} s")
    state = spin.final
    scene = scenes.build("cylinder", {**BASE, "t_end": spin_up})
    theta = {"re": jnp.asarray(BASE["re"])}

    rows = []
    for n in horizons:
        t0 = time.perf_counter()
        grad_fn, value_fn = derivative_fns(scene, "cd_mean", n)
        value, grad = grad_fn(theta, state)
        jax.block_until_ready(grad)
        t_grad = time.perf_counter() - t0
        row = {
            "steps": n,
            "horizon_d_over_u": n * float(scene.params.dt),
            "cd_mean": float(value),
            "autodiff": float(grad["re"]),
            "fd_local": central_difference(value_fn, state, BASE["re"], 1e-4),
            "fd_5pct": central_difference(value_fn, state, BASE["re"], 0.05),
            "grad_wall_s_incl_compile": round(t_grad, 1),
        }
        row["rel_diff_local"] = abs(row["autodiff"] - row["fd_local"]) / abs(row["fd_local"])
        rows.append(row)
        print(row, flush=True)

    # windowed gradients along the reference trajectory
    grad_w, _ = derivative_fns(scene, "cd_mean", window)
    step_w = jax.jit(lambda s, p: rollout(scene.config, s, p, window)[0])
    s, windowed = state, []
    for _ in range(longest // window):
        windowed.append(float(grad_w(theta, s)[1]["re"]))
        s = step_w(s, scene.params)

    # sweep of <Cd> and St over the reference window, from the same spun-up state: one
    # compiled rollout called per Re (on a CPU a loop beats vmap: docs/performance.md, "Sweeps")
    run_long = jax.jit(lambda s, p: rollout(scene.config, s, p, longest))
    t0 = time.perf_counter()
    cd, st = [], []
    for re in SWEEP_RE:
        final, diags, _ = run_long(state, sensitivity.apply(scene, {"re": jnp.asarray(re)}))
        assert int(final.status) == 0, f"Re {re}: status {int(final.status)}"
        history = history_dict(diags)
        cd_p, cd_v, cl = scenes.cylinder.force_coefficients(
            history,
            dt=float(scene.params.dt),
            force_filter=BASE.get("force_filter", 1.0),
            scale=scenes.cylinder.FORCE_SCALE,
        )
        cd.append(float(jnp.mean(cd_p + cd_v)))
        st.append(float(diagnostics.strouhal_number(history["time"], cl)))
    sweep_s = time.perf_counter() - t0
    cd_slope = float(np.polyfit(SWEEP_RE, cd, 1)[0])
    st_slope = float(np.polyfit(SWEEP_RE, st, 1)[0])

    grad_st, _ = derivative_fns(scene, "strouhal", horizons[-1])
    st_value, st_grad = grad_st(theta, state)
    out = {
        "params": {**BASE, "spin_up": spin_up, "window_steps": window, "reference": longest},
        "dt": float(scene.params.dt),
        "horizons": rows,
        "windowed": {
            "steps": window,
            "windows": len(windowed),
            "mean": float(np.mean(windowed)),
            "std": float(np.std(windowed)),
            "values": windowed,
        },
        "sweep": {
            "re": SWEEP_RE,
            "cd_mean": cd,
            "strouhal": st,
            "cd_slope": cd_slope,
            "st_slope": st_slope,
            "wall_s": round(sweep_s, 1),
        },
        "strouhal": {
            "autodiff_steps": horizons[-1],
            "value": float(st_value),
            "autodiff_dst_dre": float(st_grad["re"]),
            "sweep_slope": st_slope,
            "williamson_slope": williamson_slope(BASE["re"]),
        },
        "wall_s": round(time.perf_counter() - start, 1),
    }
    print(json.dumps(out["windowed"] | {"values": None}), json.dumps(out["strouhal"]))
    print("sweep", out["sweep"])
    RESULTS.mkdir(exist_ok=True)
    name = "gradient_horizon_quick" if args.quick else "gradient_horizon"
    (RESULTS / f"{name}.json").write_text(json.dumps(out, indent=2))
    plot(out, RESULTS / f"{name}.png")


def plot(out: dict, path: pathlib.Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = out["horizons"]
    t = [r["horizon_d_over_u"] for r in rows]
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.semilogy(t, [abs(r["autodiff"]) for r in rows], "o-", label="|autodiff|")
    ax.semilogy(t, [abs(r["fd_local"]) for r in rows], "s--", label="|FD, step 1e-4|")
    ax.semilogy(t, [abs(r["fd_5pct"]) for r in rows], "^:", label="|FD, step 5 %|")
    ax.axhline(abs(out["sweep"]["cd_slope"]), color="k", lw=0.8, label="|sweep slope|")
    w = out["windowed"]
    ax.axhline(abs(w["mean"]), color="C3", lw=0.8, ls="--", label=f"|windowed ({w['steps']})|")
    ax.set_xlabel("differentiated horizon [D/U]")
    ax.set_ylabel("|d<Cd>/dRe|")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    main()
