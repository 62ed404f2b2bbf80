"""A kernel-gradient (Fickian) shift in place of Xu's, on the Taylor-Green vortex.

Xu's shift weights each neighbour by (rbar/r)^2 and jumps when a neighbour enters the support;
the Fickian shift of Lind et al. (2012), with the dt-scaled diffusion coefficient of Skillen
et al. (2013),

    dr_i = -A h U_max dt grad C_i,    grad C_i = dx^2 sum_j grad W_ij,

is as smooth as the kernel's gradient (C1 for Wendland C2), so a run is a differentiable
function of its parameters wherever the 0.2 dx cap is not hit. This study swaps it in for
``shifting.shifting_displacement`` (A = 10 x ``shift_coefficient``, so the default 0.2 is
Skillen's A = 2) and measures, on the default vortex (Re 100 to t = 1): the errors at nx 50
and 100 for A = 1, 2, 4 beside Xu's default, and at nx 50 the full-run gradient of the
kinetic-energy decay against central finite differences (``sensitivity.gradient``,
``cg_tol`` 1e-12, ``max_neighbors`` 64: the run clumps past the default 28). Prints one JSON
line per row with the commit.

    python experiments/studies/fickian_shift.py            # accuracy rows, then the FD check
    python experiments/studies/fickian_shift.py --fd-only
"""

from __future__ import annotations

import argparse
import json
import time
import warnings

import jax
import jax.numpy as jnp

from jaxsph import driver, io, scenes, sensitivity, shifting
from jaxsph.diagnostics import MeasurementWarning

jax.config.update("jax_enable_x64", True)

XU = shifting.shifting_displacement
H_OVER_DX = 1.3  # the vortex's default h / dx
A_PER_COEFFICIENT = 10.0


def fickian_displacement(pairs, fluid, speed_scale, dt, coefficient, dx, *, taper_radius=None):
    """The Fickian shift with ``shifting_displacement``'s signature and cap."""
    del taper_radius  # smooth already
    grad_c = dx * dx * jnp.sum(pairs.dw_over_r[..., None] * pairs.r_ij, axis=1)
    shift = -A_PER_COEFFICIENT * coefficient * H_OVER_DX * dx * speed_scale * dt * grad_c
    cap = shifting.MAX_SHIFT_OVER_DX * dx
    norm2 = jnp.sum(shift**2, axis=-1)
    big = norm2 > cap**2
    safe_norm = jnp.sqrt(jnp.where(big, norm2, 1.0))
    shift = jnp.where(big[:, None], shift * (cap / safe_norm)[:, None], shift)
    return jnp.where(fluid[:, None], shift, 0.0), big & fluid


def use(model: str) -> None:
    """Swap the shift in (the driver's compiled programs are traced with the old one)."""
    shifting.shifting_displacement = fickian_displacement if model == "fickian" else XU
    driver._COMPILED.clear()


def accuracy_row(model: str, coefficient: float, nx: int) -> dict:
    use(model)
    scene = scenes.build("taylor-green", {"nx": nx, "shift_coefficient": coefficient})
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
    use(model)
    scene = scenes.build(
        "taylor-green",
        {"shift_coefficient": coefficient, "cg_tol": 1e-12, "max_neighbors": 64},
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
    use("xu")


if __name__ == "__main__":
    main()
