"""The Fickian shift (``shifting_model=fickian``) against Xu's on the Taylor-Green vortex.

Xu's shift weights each neighbour by (rbar/r)^2 and jumps when a neighbour enters the support;
the Fickian shift (``shifting.fickian_displacement``: Lind et al. 2012 with Skillen et al.'s
2013 D = A h U dt, A = 10 C) is as smooth as the kernel's gradient, so a run is a
differentiable function of its parameters wherever the 0.2 dx cap is not hit. On the default
vortex (Re 100 to t = 1) this measures the errors at nx 50 and 100 for C = 0.1, 0.2, 0.4
(A = 1, 2, 4) beside Xu's default, and at nx 50 the full-run gradient of the kinetic-energy
decay against central finite differences (``sensitivity.gradient``, ``cg_tol`` 1e-12,
``max_neighbors`` 64: at that tolerance the run's particles clump past the default 28).
Prints one JSON line per row with the commit.

    python experiments/studies/fickian_shift.py            # accuracy rows, then the FD check
    python experiments/studies/fickian_shift.py --fd-only
"""

from __future__ import annotations

import argparse
import json
import time
import warnings

import jax

from jaxsph import driver, io, scenes, sensitivity
from jaxsph.diagnostics import MeasurementWarning

jax.config.update("jax_enable_x64", True)


def accuracy_row(model: str, coefficient: float, nx: int) -> dict:
    scene = scenes.build(
        "taylor-green", {"nx": nx, "shift_coefficient": coefficient, "shifting_model": model}
    )
    start = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MeasurementWarning)
        result = driver.simulate(scene, throw=False)
    metrics = result.summary["metrics"]
    keys = ("u_max_rel_error", "u_max_at_particles_rel_error", "kinetic_energy_rel_error")
    return {
        "model": model,
        "shift_coefficient": coefficient,
        "nx": nx,
        "status": result.summary["status"][:60],
        **{k: round(100 * metrics[k], 3) for k in (*keys, "velocity_l2_rel_error")},
        "shift_capped_fraction": round(result.summary["shift_capped_fraction"], 4),
        "max_neighbors": result.summary["max_neighbors"],
        "wall_time_s": round(time.perf_counter() - start, 1),
    }


def fd_row(model: str, coefficient: float) -> dict:
    scene = scenes.build(
        "taylor-green",
        {
            "shift_coefficient": coefficient,
            "shifting_model": model,
            "cg_tol": 1e-12,
            "max_neighbors": 64,
        },
    )
    start = time.perf_counter()
    result = sensitivity.gradient(
        scene, "kinetic_energy_decay", ["re", "alpha", "shift_coefficient"], fd_check=True
    )
    return {
        "model": model,
        "shift_coefficient": coefficient,
        "status": result["status"],
        **{
            name: {k: entry[k] for k in ("autodiff", "fd", "rel_diff")}
            for name, entry in result["wrt"].items()
        },
        "wall_time_s": round(time.perf_counter() - start, 1),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--fd-only", action="store_true")
    args = parser.parse_args()
    commit = io.code_version()["commit"]
    if not args.fd_only:
        for model, coefficient in (
            ("xu", 0.2),
            ("fickian", 0.1),
            ("fickian", 0.2),
            ("fickian", 0.4),
        ):
            for nx in (50, 100):
                row = accuracy_row(model, coefficient, nx)
                print(json.dumps({**row, "commit": commit}), flush=True)
    for coefficient in (0.2, 0.3):
        print(json.dumps({**fd_row("fickian", coefficient), "commit": commit}), flush=True)


if __name__ == "__main__":
    main()
