"""Time per ISPH step split into neighbour search, PPE solve and the rest (issue #2).

Taylor-Green scenes at N = nx^2 particles; each figure is the median of repeated calls of a
jitted function after a warm-up call (compile time excluded). The full step is timed as a
10-step rollout (warm-started CG, as in a run). Writes ``experiments/results/bench_step.json``.

    python experiments/bench_step.py --nx 50 100 200 --precision float64 float32
"""

from __future__ import annotations

import argparse
import json
import pathlib
import statistics
import time

import jax
import jax.numpy as jnp

from jaxsph import operators, pressure, scenes
from jaxsph.integrate import kernel_gradient_for, particle_volume, rollout
from jaxsph.neighbors import find_neighbors

RESULTS = pathlib.Path(__file__).parent / "results"
ROLLOUT = 10


def median_time(fn, *args, repeats: int) -> float:
    jax.block_until_ready(fn(*args))  # compile + warm up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def bench(nx: int, precision: str, repeats: int) -> dict:
    scene = scenes.build("taylor-green", {"nx": nx, "precision": precision})
    config, params = scene.config, scene.params
    run = jax.jit(lambda s: rollout(config, s, params, ROLLOUT))
    state, _, _ = run(scene.state)  # a state with a warm pressure, as mid-run
    full = median_time(run, state, repeats=repeats) / ROLLOUT

    nbr = jax.jit(lambda x: find_neighbors(config, x, state.active))
    t_nbr = median_time(nbr, state.position, repeats=repeats)

    nbrs = nbr(state.position)
    pairs = operators.pair_geometry(config, state.position, nbrs)
    rho = operators.summation_density(config, pairs, state.mass, state.active)
    volume, _ = particle_volume(config, state, rho, params)
    _, grad_kernel = kernel_gradient_for(config, pairs, volume)
    coeff = operators.laplacian_coefficients(config, pairs, volume)
    source = (
        params.density
        / params.dt
        * operators.divergence(pairs, state.velocity, volume, grad_kernel)
    )
    fluid = state.is_fluid

    def solve(x0):
        return pressure.solve_pressure(
            pairs,
            coeff,
            volume,
            source,
            unknown=fluid,
            x0=x0,
            tol=config.cg_tol,
            maxiter=config.cg_maxiter,
        )

    solve = jax.jit(solve)
    t_ppe_warm = median_time(solve, state.pressure, repeats=repeats)
    t_ppe_cold = median_time(solve, jnp.zeros_like(state.pressure), repeats=repeats)
    n = config.capacity
    return {
        "nx": nx,
        "particles": n,
        "precision": precision,
        "cg_tol": config.cg_tol,
        "step_ms": 1e3 * full,
        "us_per_particle_step": 1e6 * full / n,
        "neighbors_ms": 1e3 * t_nbr,
        "ppe_warm_ms": 1e3 * t_ppe_warm,
        "ppe_cold_ms": 1e3 * t_ppe_cold,
        "rest_ms": 1e3 * (full - t_nbr - t_ppe_warm),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--nx", type=int, nargs="+", default=[50, 100, 200])
    parser.add_argument("--precision", nargs="+", default=["float64", "float32"])
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    rows = []
    print(
        "| N | precision | step ms | us/particle-step | neighbours ms | PPE ms (warm) | "
        "PPE ms (cold) | rest ms |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for nx in args.nx:
        for precision in args.precision:
            r = bench(nx, precision, args.repeats)
            rows.append(r)
            print(
                f"| {r['particles']} | {precision} | {r['step_ms']:.1f} | "
                f"{r['us_per_particle_step']:.2f} | {r['neighbors_ms']:.1f} | "
                f"{r['ppe_warm_ms']:.1f} | {r['ppe_cold_ms']:.1f} | {r['rest_ms']:.1f} |",
                flush=True,
            )
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "bench_step.json").write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
