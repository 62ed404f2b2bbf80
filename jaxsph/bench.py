"""Benchmark harness: time per ISPH step, split by phase, per particle count and precision.

``bench_case(scene, n, precision)`` builds the scene at about ``n`` particles (taylor-green:
nx = sqrt(n); cylinder: the resolution that gives about n) and runs ``warm_steps`` (default
100) steps first, so that the state is mid-run: a warm-started CG on a disordered lattice.
(Jacobi-CG's iterations grow with the disorder, so a bench of the first steps understates
what a run costs; docs/performance.md, "The pressure solve: Jacobi or multigrid".) Then:

* ``step_ms``: the whole step, a 10-step rollout / 10, median of ``repeats`` calls (what a run
  costs at that state; compile time excluded, reported apart);
* ``steal_percent``: the share of the machine's CPU time that a virtual machine's host took
  ("steal" in Linux's ``/proc/stat``; None elsewhere) while ``step_ms`` was timed. On a
  shared virtual machine the step's medians move with it (docs/performance.md, "How it is
  measured"): a bench with steal above a few per cent measured the host, not the code;
* the split of that fused step by phase, from a ``jax.profiler`` trace (``phase_times``):
  ``neighbors_ms`` (cell list, neighbour array), ``shifting_ms`` (when the scene shifts),
  ``ppe_ms`` (the step's CG solve, its preconditioner included), ``boundaries_ms`` (buffers,
  free-slip walls, wall pressure), ``diagnostics_ms`` (forces, channel balance, wake probe,
  health checks) and ``operators_ms`` (the rest: kernel sums, predictor, corrector, drifts);
  ``rest_ms`` is the step minus their sum (dispatch and waits; negative where the two threads'
  thunks overlap);
* ``ppe_cold_ms``: the step's PPE alone from a zero start (divergence of u as the source);
* ``cg_residual``: the largest true relative residual of the timed steps;
* ``kernel_times``: single kernel sums, each jitted on its own on the same state, against
  fixed C figures measured once on a 2-core machine of this kind (``C_REFERENCE_MS``: fixed
  numbers, so the ratios vary with the machine's speed; ``experiments/benchmarks/c_ratios.py``
  times a C reference beside them instead).

Also XLA's memory estimate of the compiled rollout and its compile time. Benchmarks are never
timed tests; the CLI is ``jaxsph bench``.
"""

from __future__ import annotations

import dataclasses
import gzip
import json
import math
import pathlib
import re
import statistics
import tempfile
import time

import jax
import jax.numpy as jnp

from jaxsph import operators, pressure, scenes
from jaxsph.integrate import (
    correction_for,
    particle_volume,
    pressure_rows,
    rollout,
    uses_correction,
)
from jaxsph.neighbors import find_neighbors
from jaxsph.state import Kind

TIMED_STEPS = 10  # steps of the compiled rollout that is timed
WARM_STEPS = 100
SCENES = ("taylor-green", "cylinder")
# the jax.named_scope of the step's phases (neighbors.find_neighbors, integrate.shift_particles,
# pressure.solve_pressure, the boundary and diagnostic functions); the rest is "operators"
PHASES = ("neighbours", "shifting", "ppe", "boundaries", "diagnostics")
# fixed C figures measured once on a 2-core machine of this kind: hand-written serial C
# cell-list code, float64, N = 40,000, about 21 neighbours, 1 core (the neighbour list
# measured 2.6-3.6 ms: the midpoint)
C_REFERENCE_MS = {
    "neighbor_list_ms": 3.1,
    "density_sum_ms": 1.6,
    "laplacian_ms": 2.1,
    "laplacian_matvec_ms": 0.35,
}
C_REFERENCE_N = 40_000


def median_time(fn, *args, repeats: int) -> float:
    """Median wall time of ``fn(*args)`` over ``repeats`` calls, after one warm-up call."""
    jax.block_until_ready(fn(*args))
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def instruction_phases(hlo_text: str) -> dict[str, tuple[str, str]]:
    """HLO instruction name -> (opcode, phase) of a compiled module's text.

    The phase is the innermost of ``PHASES`` in the instruction's ``op_name`` (the
    ``jax.named_scope`` of the step's functions), "operators" where it names none. XLA drops
    the metadata of some instructions (e.g. the single-op fusions of CG's vector updates);
    those take the phase of their computation when all its other instructions share one.
    """
    phase_of = {}
    for block in re.split(r"\n(?=\S)", hlo_text):  # a computation starts at column 0
        rows, seen = [], set()
        rows_text = re.finditer(
            r"^\s*(?:ROOT )?%?([\w.\-]+) = (?:\([^)]*\)|\S+) ([\w\-]+)\(.*$", block, re.M
        )
        for m in rows_text:
            op_name = re.search(r'op_name="([^"]*)"', m.group(0))
            phase = None
            if op_name:
                named = [part for part in op_name.group(1).split("/") if part in PHASES]
                phase = named[-1] if named else "operators"
                seen.add(phase)
            rows.append((m.group(1), m.group(2), phase))
        common = seen.pop() if len(seen) == 1 else "operators"
        for name, opcode, phase in rows:
            phase_of[name] = (opcode, phase or common)
    return phase_of


def phase_times(compiled, state, *, repeats: int) -> dict[str, float]:
    """Seconds per step in each phase of the fused rollout ``compiled(state)`` (``TIMED_STEPS``
    steps): a ``jax.profiler`` trace of ``repeats`` calls, each XLA thunk's duration credited
    to its instruction's phase (``instruction_phases``). Control-flow thunks (while,
    conditional, call) contain others and are skipped. Thunks on the two threads can overlap,
    so the phases may add up to more than the step."""
    phase_of = instruction_phases(compiled.as_text())
    totals = dict.fromkeys((*PHASES, "operators"), 0.0)
    with tempfile.TemporaryDirectory() as folder:
        with jax.profiler.trace(folder, create_perfetto_trace=True):
            for _ in range(repeats):
                jax.block_until_ready(compiled(state))
        (path,) = pathlib.Path(folder).rglob("perfetto_trace.json.gz")
        with gzip.open(path) as f:
            events = json.load(f)["traceEvents"]
    for event in events:
        opcode, phase = phase_of.get(event.get("name"), (None, None))
        if event.get("ph") == "X" and phase and opcode not in ("while", "conditional", "call"):
            totals[phase] += event["dur"] * 1e-6 / (repeats * TIMED_STEPS)
    return totals


def plain_kernels(config):
    """The density sum rho_i = m_i W(0) + sum_j m_j W_ij and the plain Morris Laplacian
    sum_j V_j F_ij (f_i - f_j) (no renormalisation, as in the C code), each from positions and
    neighbours: ``density(x, nbrs, mass, active)``, ``laplacian(x, nbrs, volume, f)``."""
    plain = dataclasses.replace(config, laplacian_renormalised=False)

    def density(x, nbrs, mass, active):
        return operators.summation_density(
            config, operators.pair_geometry(config, x, nbrs), mass, active
        )

    def laplacian(x, nbrs, volume, f):
        pairs = operators.pair_geometry(plain, x, nbrs)
        coeff = operators.laplacian_coefficients(plain, pairs, volume)
        return operators.row_sum(coeff * (f[:, None] - pairs.gather(f)))

    return density, laplacian


def kernel_times(
    config, state, neighbors, pairs, volume, coeff, *, repeats: int
) -> dict[str, float]:
    """Milliseconds of single kernel sums on ``state`` (with its neighbours, pair geometry,
    volumes and Laplacian coefficients), each jitted on its own inputs:

    * ``neighbor_list_ms``: ``find_neighbors`` (cell list, candidates, compaction);
    * ``density_sum_ms``: pair distances and kernel values, then rho_i = sum_j m_j W_ij;
    * ``laplacian_ms``: pair geometry, then the plain Morris Laplacian sum_j c_ij (f_i - f_j)
      of the pressure (no renormalisation, as in the C code);
    * ``laplacian_matvec_ms``: one PPE matvec with its precomputed pair coefficients.
    """
    density, laplacian = plain_kernels(config)
    x, active = state.position, state.active
    _, diagonal, _, coupling, _ = pressure.poisson_operator(
        pairs, coeff, volume, state.is_fluid, None
    )
    cases = {
        "neighbor_list_ms": (lambda x, a: find_neighbors(config, x, a), x, active),
        "density_sum_ms": (density, x, neighbors, state.mass, active),
        "laplacian_ms": (laplacian, x, neighbors, volume, state.pressure),
        "laplacian_matvec_ms": (
            pressure.laplacian_matvec,
            diagonal,
            coupling,
            neighbors.index,
            state.pressure,
        ),
    }
    return {
        key: 1e3 * median_time(jax.jit(fn), *args, repeats=repeats)
        for key, (fn, *args) in cases.items()
    }


def kernel_inputs(config, state, params):
    """(neighbours, pair geometry, volumes, Laplacian coefficients) of ``state``: the inputs
    of ``kernel_times`` and of the cold PPE solve."""
    neighbors = find_neighbors(config, state.position, state.active)
    pairs = operators.pair_geometry(config, state.position, neighbors)
    rho = operators.summation_density(config, pairs, state.mass, state.active)
    volume, _ = particle_volume(config, state, rho, params)
    coeff = operators.laplacian_coefficients(config, pairs, volume)
    return neighbors, pairs, volume, coeff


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


def cpu_ticks() -> tuple[int, int] | None:
    """(steal, total) CPU ticks of the whole machine since boot (Linux ``/proc/stat``: user,
    nice, system, idle, iowait, irq, softirq, steal), or None where that is not available."""
    try:
        fields = pathlib.Path("/proc/stat").read_text().split("\n", 1)[0].split()
    except OSError:
        return None
    if len(fields) < 9 or fields[0] != "cpu":
        return None
    ticks = [int(f) for f in fields[1:9]]
    return ticks[7], sum(ticks)


def steal_percent(before: tuple[int, int] | None, after: tuple[int, int] | None) -> float | None:
    """Per cent of the CPU time between two ``cpu_ticks`` readings that the host stole."""
    if before is None or after is None or after[1] <= before[1]:
        return None
    return 100.0 * (after[0] - before[0]) / (after[1] - before[1])


def bench_case(
    scene: str,
    n: int,
    precision: str,
    *,
    repeats: int = 5,
    warm_steps: int = WARM_STEPS,
    overrides: dict | None = None,
) -> dict:
    """One row of the benchmark table (see the module docstring); ``warm_steps`` is rounded
    up to a multiple of ``TIMED_STEPS``."""
    built = build(scene, n, precision, overrides)
    config, params = built.config, built.params
    run = jax.jit(lambda s: rollout(config, s, params, TIMED_STEPS))
    t0 = time.perf_counter()
    compiled = run.lower(built.state).compile()
    compile_s = time.perf_counter() - t0
    memory = compiled.memory_analysis()
    state = built.state
    for _ in range(-(-warm_steps // TIMED_STEPS)):
        state, _, _ = compiled(state)
    ticks = cpu_ticks()
    step_s = median_time(compiled, state, repeats=repeats) / TIMED_STEPS
    steal = steal_percent(ticks, cpu_ticks())

    phases = phase_times(compiled, state, repeats=repeats)
    _, history, _ = compiled(state)
    residual = float(jnp.max(history.cg_residual))

    # the PPE alone from a cold start (jitted on its inputs: closed-over arrays would be
    # compiled in as constants, which XLA folds and fuses differently from the step)
    neighbors, pairs, volume, coeff = kernel_inputs(config, state, params)
    correction = correction_for(config, pairs, volume)
    source = (
        params.density / params.dt * operators.divergence(pairs, state.velocity, volume, correction)
    )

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

    system = (pairs, coeff, volume, source, state, neighbors)
    t_cold = median_time(jax.jit(solve), jnp.zeros_like(state.pressure), *system, repeats=repeats)
    particles = int(jnp.sum(state.kind != Kind.INACTIVE))
    kernels = kernel_times(config, state, neighbors, pairs, volume, coeff, repeats=max(repeats, 20))
    return {
        "scene": scene,
        "particles": particles,
        "precision": precision,
        "warm_steps": int(state.step),
        "preconditioner": config.preconditioner,
        "gradient_model": config.gradient_model,
        "corrected": uses_correction(config),
        "cg_tol": config.cg_tol,
        "cg_maxiter": config.cg_maxiter,
        "cg_residual": residual,
        "step_ms": 1e3 * step_s,
        "us_per_particle_step": 1e6 * step_s / particles,
        "steal_percent": steal,
        "neighbors_ms": 1e3 * phases["neighbours"],
        "operators_ms": 1e3 * phases["operators"],
        "ppe_ms": 1e3 * phases["ppe"],
        "ppe_cold_ms": 1e3 * t_cold,
        "shifting_ms": 1e3 * phases["shifting"] if config.shifting else None,
        "boundaries_ms": 1e3 * phases["boundaries"],
        "diagnostics_ms": 1e3 * phases["diagnostics"],
        "rest_ms": 1e3 * (step_s - sum(phases.values())),
        "memory_mib": (memory.temp_size_in_bytes + memory.argument_size_in_bytes) / 2**20,
        "compile_s": compile_s,
        **kernels,
        "device": str(jax.devices()[0]),
    }


COLUMNS = (
    ("particles", "N", "{:d}"),
    ("precision", "precision", "{}"),
    ("step_ms", "step ms", "{:.1f}"),
    ("us_per_particle_step", "us/particle-step", "{:.2f}"),
    ("steal_percent", "steal %", "{:.1f}"),
    ("neighbors_ms", "neighbours ms", "{:.1f}"),
    ("operators_ms", "operators ms", "{:.1f}"),
    ("ppe_ms", "PPE ms", "{:.1f}"),
    ("ppe_cold_ms", "PPE cold ms", "{:.1f}"),
    ("shifting_ms", "shifting ms", "{:.1f}"),
    ("boundaries_ms", "boundaries ms", "{:.1f}"),
    ("diagnostics_ms", "diagnostics ms", "{:.1f}"),
    ("rest_ms", "rest ms", "{:.1f}"),
    ("cg_residual", "CG residual", "{:.1e}"),
    ("memory_mib", "memory MiB", "{:.0f}"),
    ("compile_s", "compile s", "{:.1f}"),
)


KERNEL_COLUMNS = (
    ("particles", "N", "{:d}"),
    ("precision", "precision", "{}"),
    *(
        (key, key.removesuffix("_ms").replace("_", " ") + " ms (x C)", None)
        for key in C_REFERENCE_MS
    ),
)


def markdown_table(rows: list[dict], columns=COLUMNS) -> str:
    """A Markdown table of ``rows``: one column per ``(key, title, format)`` of ``columns``
    (``cell`` formats each entry)."""
    head = "| " + " | ".join(title for _, title, _ in columns) + " |"
    rule = "|" + "---|" * len(columns)
    lines = [head, rule]
    for r in rows:
        cells = [cell(r, key, fmt) for key, _, fmt in columns]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def cell(row: dict, key: str, fmt: str | None) -> str:
    """A table cell; kernel times (``fmt`` None) with their ratio to the C figure scaled
    linearly from its N = 40,000 to the row's N."""
    value = row[key]
    if value is None:
        return "-"
    if fmt is not None:
        return fmt.format(value)
    c_ms = C_REFERENCE_MS[key] * row["particles"] / C_REFERENCE_N
    return f"{value:.2f} ({value / c_ms:.1f}x)"


def markdown_report(rows: list[dict]) -> str:
    """bench.md: the step table, then the kernel-sum table."""
    return markdown_table(rows) + "\n\n" + markdown_table(rows, KERNEL_COLUMNS) + "\n"
