"""When do two Taylor-Green runs whose Re differ by round-off part? And how does autodiff
through a whole run depend on the start?

Two runs of the default vortex (nx 50, Re 100, to t = 1) with the Fickian shift, one at Re
100 and one at Re 100 + 1e-13, are stepped side by side; the first step at which their
positions differ by more than 1e-9 is reported for cfl 0.25, 0.125, 0.0625 and without
shifting (a divergence at a fixed time, not a fixed step, is a rate in physical time).
Then the full-run derivatives of the kinetic-energy decay by autodiff from the lattice start
and from two starts displaced by 1e-3 dx. Prints one JSON line per row with the commit
(docs/validation/gradients.md, "Gradient checks").

    python experiments/studies/roundoff_divergence.py      # about 5 min on 2 cores
"""

from __future__ import annotations

import json

import equinox as eqx
import jax
import jax.numpy as jnp

from jaxsph import integrate, io, scenes, sensitivity

jax.config.update("jax_enable_x64", True)  # float64, the default precision, needs it

VARIANT = {"shifting_model": "fickian", "cg_tol": 1e-12, "max_neighbors": 64}
APART = 1e-9  # positions this far apart: the runs have parted


def parting_step(values: dict) -> dict:
    scene = scenes.build("taylor-green", values)
    step = jax.jit(integrate.make_step(scene.config))
    nudged = eqx.tree_at(lambda p: p.viscosity, scene.params, 1.0 / (values["re"] + 1e-13))
    a = b = scene.state
    for i in range(1, scene.n_steps + 1):
        a, _ = step(a, scene.params)
        b, _ = step(b, nudged)
        gap = float(jnp.max(jnp.abs(a.position - b.position)))
        if int(a.status) or int(b.status):
            return {"parted_at_step": None, "stopped_at_step": i, "gap": gap}
        if gap > APART:
            return {"parted_at_step": i, "t": round(i * float(scene.params.dt), 4), "gap": gap}
    return {"parted_at_step": None, "gap": gap}


def main() -> None:
    provenance = io.code_version()  # version, commit, commit_dirty
    base = {"re": 100.0, **VARIANT}
    for extra in ({"cfl": 0.25}, {"cfl": 0.125}, {"cfl": 0.0625}, {"shifting": False}):
        row = {"variant": extra, **parting_step({**base, **extra}), **provenance}
        print(json.dumps(row), flush=True)
    for start in ({}, {"perturbation": 1e-3, "seed": 1}, {"perturbation": 1e-3, "seed": 2}):
        scene = scenes.build("taylor-green", {**base, **start})
        result = sensitivity.gradient(scene, "kinetic_energy_decay", ["re", "shift_coefficient"])
        row = {
            "start": start or "lattice",
            "value": result["value"],
            **{f"d/d{k}": v["autodiff"] for k, v in result["wrt"].items()},
            **provenance,
        }
        print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
