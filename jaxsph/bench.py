"""Benchmark harness: time per ISPH step, split by phase, per particle count and precision.

``bench_case(scene, n, precision)`` builds the scene at about ``n`` particles (taylor-green:
nx = sqrt(n); cylinder: the resolution that gives about n), runs 10 warm-up steps so the
state is mid-run (warm-started CG, shifted lattice), then times jitted functions, each the
median of ``repeats`` calls after a warm-up call (compile time excluded, reported apart):

* ``step_ms``: the whole step, as a 10-step rollout / 10 (what a run costs);
* ``neighbors_ms``: cell list + neighbour array;
* ``operators_ms``: pair geometry, summation density, correction matrix, Laplacian
  coefficients and divergence (the kernel sums the step evaluates once);
* ``ppe_ms`` (warm start from the previous pressure) and ``ppe_cold_ms`` (from zero), with
  the true relative residual reached and the iteration budget: the step's solve (its
  preconditioner, the outflow's Dirichlet rows), with the divergence of u as the source;
* ``shifting_ms`` (when the scene shifts): pair geometry, density, correction matrix, shift
  and Taylor correction;
* ``rest_ms``: step minus the timed phases (predictor, corrector, boundaries, diagnostics).

Also XLA's memory estimate of the compiled rollout and its compile time. Benchmarks are never
timed tests; the CLI is ``jaxsph bench``.
"""

from __future__ import annotations

import math
import statistics
import time

import jax
import jax.numpy as jnp

from jaxsph import operators, pressure, scenes
from jaxsph.integrate import (
    kernel_gradient_for,
    particle_volume,
    pressure_rows,
    rollout,
    shift_particles,
    uses_correction,
)
from jaxsph.neighbors import find_neighbors
from jaxsph.state import Kind

WARM_STEPS = 10
SCENES = ("taylor-green", "cylinder")


def median_time(fn, *args, repeats: int) -> float:
    """Median wall time of ``fn(*args)`` over ``repeats`` calls, after one warm-up call."""
    jax.block_until_ready(fn(*args))
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def build(scene: str, n: int, precision: str, overrides: dict | None = None):
    """The scene at about ``n`` particles."""
    values = {"precision": precision, **(overrides or {})}
    if scene == "taylor-green":
        values["nx"] = max(8, round(math.sqrt(n)))
    elif scene == "cylinder":
        # fluid area (upstream + downstream) x width in D^2 times resolution^2
        spec = scenes.get("cylinder").resolve(values)
        area = (spec["upstream"] + spec["downstream"]) * spec["width"]
        values["resolution"] = max(4, round(math.sqrt(n / area)))
    else:
        raise scenes.ParameterError(f"bench scene must be one of {', '.join(SCENES)}")
    return scenes.build(scene, values)


def bench_case(
    scene: str, n: int, precision: str, *, repeats: int = 5, overrides: dict | None = None
) -> dict:
    """One row of the benchmark table (see the module docstring)."""
    built = build(scene, n, precision, overrides)
    config, params = built.config, built.params
    run = jax.jit(lambda s: rollout(config, s, params, WARM_STEPS))
    t0 = time.perf_counter()
    compiled = run.lower(built.state).compile()
    compile_s = time.perf_counter() - t0
    memory = compiled.memory_analysis()
    state, _, _ = compiled(built.state)
    step_s = median_time(compiled, state, repeats=repeats) / WARM_STEPS

    # every phase is a jitted function of its inputs (closed-over arrays would be compiled in
    # as constants, which XLA folds and fuses differently from the step)
    nbr = jax.jit(lambda x, active: find_neighbors(config, x, active))
    t_nbr = median_time(nbr, state.position, state.active, repeats=repeats)
    neighbors = nbr(state.position, state.active)

    def kernel_sums(state, neighbors):
        pairs = operators.pair_geometry(config, state.position, neighbors)
        rho = operators.summation_density(config, pairs, state.mass, state.active)
        volume, _ = particle_volume(config, state, rho, params)
        _, grad_kernel = kernel_gradient_for(config, pairs, volume)
        coeff = operators.laplacian_coefficients(config, pairs, volume)
        div = operators.divergence(pairs, state.velocity, volume, grad_kernel)
        return pairs, volume, coeff, div

    kernel_sums = jax.jit(kernel_sums)
    t_ops = median_time(kernel_sums, state, neighbors, repeats=repeats)
    pairs, volume, coeff, div = kernel_sums(state, neighbors)
    source = params.density / params.dt * div

    def solve(x0, pairs, coeff, volume, source, state, neighbors):
        return pressure.solve_pressure(
            pairs,
            coeff,
            volume,
            source,
            unknown=state.is_fluid,
            x0=x0,
            tol=config.cg_tol,
            maxiter=config.cg_maxiter,
            **pressure_rows(config, state, neighbors),
        )

    solve = jax.jit(solve)
    system = (pairs, coeff, volume, source, state, neighbors)
    t_warm = median_time(solve, state.pressure, *system, repeats=repeats)
    t_cold = median_time(solve, jnp.zeros_like(state.pressure), *system, repeats=repeats)
    residual = float(solve(state.pressure, *system)[1])
    timed = t_nbr + t_ops + t_warm
    t_shift = None
    if config.shifting:
        shift = jax.jit(
            lambda s, nbrs: shift_particles(
                config, s, operators.pair_geometry(config, s.position, nbrs), params
            )
        )
        t_shift = median_time(shift, state, neighbors, repeats=repeats)
        timed += t_shift
    particles = int(jnp.sum(state.kind != Kind.INACTIVE))
    return {
        "scene": scene,
        "particles": particles,
        "precision": precision,
        "gradient_model": config.gradient_model,
        "corrected": uses_correction(config),
        "cg_tol": config.cg_tol,
        "cg_maxiter": config.cg_maxiter,
        "cg_residual": residual,
        "step_ms": 1e3 * step_s,
        "us_per_particle_step": 1e6 * step_s / particles,
        "neighbors_ms": 1e3 * t_nbr,
        "operators_ms": 1e3 * t_ops,
        "ppe_ms": 1e3 * t_warm,
        "ppe_cold_ms": 1e3 * t_cold,
        "shifting_ms": None if t_shift is None else 1e3 * t_shift,
        "rest_ms": 1e3 * (step_s - timed),
        "memory_mib": (memory.temp_size_in_bytes + memory.argument_size_in_bytes) / 2**20,
        "compile_s": compile_s,
        "device": str(jax.devices()[0]),
    }


COLUMNS = (
    ("particles", "N", "{:d}"),
    ("precision", "precision", "{}"),
    ("step_ms", "step ms", "{:.1f}"),
    ("us_per_particle_step", "us/particle-step", "{:.2f}"),
    ("neighbors_ms", "neighbours ms", "{:.1f}"),
    ("operators_ms", "operators ms", "{:.1f}"),
    ("ppe_ms", "PPE ms", "{:.1f}"),
    ("ppe_cold_ms", "PPE cold ms", "{:.1f}"),
    ("shifting_ms", "shifting ms", "{:.1f}"),
    ("rest_ms", "rest ms", "{:.1f}"),
    ("cg_residual", "CG residual", "{:.1e}"),
    ("memory_mib", "memory MiB", "{:.0f}"),
    ("compile_s", "compile s", "{:.1f}"),
)


def markdown_table(rows: list[dict]) -> str:
    head = "| " + " | ".join(title for _, title, _ in COLUMNS) + " |"
    rule = "|" + "---|" * len(COLUMNS)
    lines = [head, rule]
    for r in rows:
        cells = ["-" if r[key] is None else fmt.format(r[key]) for key, _, fmt in COLUMNS]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)
