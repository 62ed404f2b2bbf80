"""The driver: run a scene in jitted chunks, report progress, check health, write output.

``simulate(scene)`` splits the run into chunks of equal length, each one call of a compiled
``lax.scan`` (no host callbacks inside). Between chunks Python updates the progress bar, checks
the status bits, appends to the time history and writes snapshots. The compiled chunk is
cached per (static configuration, chunk length, array types), so a second run with the same
static configuration compiles nothing.

A run that goes unhealthy stops at the end of the chunk in which it failed (the step itself
freezes the state at the failing step), writes what it has (summary with the diagnostic, the
history up to the failure, a snapshot of the failing state) and raises ``SimulationError``
with what happened, when and where (``throw=False`` returns the result instead).

With ``checkpoint_every=N`` the driver also writes a full checkpoint (``jaxsph.checkpoint``) to
``out_dir/checkpoints`` at the end of the first chunk that ends at or past each multiple of N
steps (chunks are the unit of work, so N is rounded up to a chunk end) and at the end of the
run. ``resume=True`` continues from the newest intact checkpoint with the time step, chunk
length and snapshot cadence it records, so the resumed run takes the same compiled chunks from
the same states as an uninterrupted one and ends bit-identical to it, history and snapshots
included.
A resume with a later ``t_end`` extends the run (an earlier one, still past the checkpoint,
cuts it short): it goes on in the checkpoint's chunks and snapshot cadence, so up to the old
end it is the original run, bit for bit, and the summary's metrics cover the whole new run.

Capacities left automatic (``max_neighbors`` and ``cell_capacity`` 0) grow instead of stopping
the run: a chunk that overflows one is rerun from its first state with room for the failing
state's fullest neighbourhood or cell plus a margin (``raised_capacities``), announced with a
``CapacityWarning`` and recorded in the summary and the checkpoints. So the automatic sizes
can be tight: every [N, K] pair array shrinks with K, and the step's cost with it.
"""

from __future__ import annotations

import dataclasses
import math
import pathlib
import time
import warnings

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from jaxsph import io
from jaxsph.checkpoint import Checkpoint, CheckpointWarning, find_checkpoint, write_checkpoint
from jaxsph.integrate import StepDiagnostics, escaped, rollout
from jaxsph.neighbors import cell_coordinates, find_neighbors, sort_by_cell
from jaxsph.progress import ProgressBar
from jaxsph.scenes import SCENES, Scene
from jaxsph.state import Config, Kind, State, Status, describe_status

DEFAULT_CHUNKS = 20
SNAPSHOT_FIELDS = ("position", "velocity", "pressure", "density", "kind")


class CapacityWarning(UserWarning):
    """An automatic capacity (``max_neighbors``, ``cell_capacity``) was raised during a run."""


class SimulationError(RuntimeError):
    """A run stopped unhealthy; ``result`` holds what was computed up to the failure."""

    def __init__(self, message: str, result: RunResult):
        super().__init__(message)
        self.result = result


@dataclasses.dataclass
class RunResult:
    """Outcome of ``simulate``: final state, per-step history, and the summary dict.

    ``resumed_from_step`` is the step of the checkpoint a resumed run continued from (None: the
    run started from step 0).
    """

    scene: Scene
    final: State
    history: dict[str, np.ndarray]
    summary: dict
    resumed_from_step: int | None = None


_COMPILED: dict = {}
compile_count = 0  # number of chunk compilations in this process (tests check reuse)


def chunk_rollout(config: Config, state: State, params, length: int, stop_at):
    """One chunk of a run: relabel the slots in cell order (``neighbors.sort_by_cell``), then
    ``rollout`` up to ``length`` steps, stopping at step ``stop_at``."""
    return rollout(config, sort_by_cell(config, state), params, length, stop_at=stop_at)


def _compiled_chunk(scene: Scene, length: int, state: State):
    """AOT-compiled chunk ``(state, params, stop_at) -> (state, diags, taken)``, cached."""
    global compile_count
    leaves = jax.tree_util.tree_leaves((state, scene.params))
    key = (scene.config, length, tuple((x.shape, x.dtype) for x in leaves))
    if key not in _COMPILED:
        fn = jax.jit(lambda s, p, stop: chunk_rollout(scene.config, s, p, length, stop))
        stop = jnp.asarray(0, dtype=jnp.int32)
        _COMPILED[key] = fn.lower(state, scene.params, stop).compile()
        compile_count += 1
    return _COMPILED[key]


def chunk_plan(n_steps: int, snapshots: int) -> tuple[int, int, int]:
    """(number of chunks, chunk length, snapshot every k chunks)."""
    n_chunks = (
        DEFAULT_CHUNKS if snapshots == 0 else snapshots * math.ceil(DEFAULT_CHUNKS / snapshots)
    )
    n_chunks = max(1, min(n_chunks, n_steps))
    length = math.ceil(n_steps / n_chunks)
    n_chunks = math.ceil(n_steps / length)
    every = max(1, n_chunks // snapshots) if snapshots else 0
    return n_chunks, length, every


def checkpoint_due(chunk: int, length: int, every: int) -> bool:
    """Whether chunk ``chunk`` (steps ``chunk * length`` to ``(chunk + 1) * length``) ends at or
    past a multiple of ``every`` steps that the previous chunk end had not reached."""
    return every > 0 and (chunk * length) // every < ((chunk + 1) * length) // every


def simulate(
    scene: Scene,
    *,
    out_dir: str | pathlib.Path | None = None,
    progress: bool = False,
    throw: bool = True,
    checkpoint_every: int = 0,
    resume: bool = False,
) -> RunResult:
    """Run ``scene`` to its end time.

    Args:
        scene: a built scene (``jaxsph.scenes.build``).
        out_dir: where to write summary.json, history.h5 and snapshots (None: write nothing).
        progress: show a progress bar with ETA on stderr.
        throw: raise ``SimulationError`` when the run stops unhealthy.
        checkpoint_every: write a checkpoint to ``out_dir/checkpoints`` at the first chunk end
            at or past every multiple of this many steps, and at the end of the run (0: off).
            The newest two are kept. An unhealthy state is never checkpointed.
        resume: continue from the newest intact checkpoint in ``out_dir/checkpoints`` (a
            corrupt one is skipped with a ``CheckpointWarning``; with none, start from step 0);
            a ``t_end`` other than the checkpoint's extends or shortens its run.

    Returns:
        ``RunResult`` with the final state, the history and the summary.

    Raises:
        ValueError: if ``checkpoint_every < 0``, or checkpoints are asked for without
            ``out_dir``.
        ParameterError: if the checkpoint to resume from belongs to another scene, other
            parameters or another chunk plan.
    """
    if checkpoint_every < 0:
        raise ValueError(f"checkpoint_every must be an integer >= 0; got {checkpoint_every!r}")
    if out_dir is None and (checkpoint_every or resume):
        raise ValueError("checkpoint_every and resume need an out_dir")
    out = None if out_dir is None else pathlib.Path(out_dir)
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    snapshot_count = scene.values.get("snapshots", 0)
    n_chunks, length, every = chunk_plan(scene.n_steps, snapshot_count)
    start = None
    if resume:
        start = find_checkpoint(
            out / "checkpoints",
            scene=scene.name,
            params=scene.values,
            # {} for a scene built by hand, not registered
            defaults=SCENES[scene.name].defaults if scene.name in SCENES else {},
        )
    if start is not None:
        scene, length, every = _continued(scene, start, snapshot_count)
        n_chunks = start.chunk + math.ceil((scene.n_steps - start.step) / length)
    raises = [] if start is None else list(start.capacity_raises)
    for raised in raises:
        scene = with_capacity(scene, raised["parameter"], raised["to"])
    t0 = time.perf_counter()
    compiled = _compiled_chunk(scene, length, scene.state)
    compile_s = time.perf_counter() - t0

    snapshots: list[tuple[pathlib.Path, float, int]] = []
    records: list[dict[str, np.ndarray]] = []
    if start is None:
        state, first_chunk = scene.state, 0
        if out is not None and every:
            snapshots.append(_snapshot(out, 0, state))
    else:
        state, first_chunk = start.state, start.chunk
        snapshots = [(out / path, t, n) for path, t, n in start.snapshots]
        records.append(start.history)
    bar = ProgressBar(scene.n_steps, label=scene.name, enabled=progress, initial=int(state.step))
    stop = jnp.asarray(scene.n_steps, dtype=jnp.int32)
    run_start = time.perf_counter()
    for chunk in range(first_chunk, n_chunks):
        first = state
        state, diags, taken = compiled(first, scene.params, stop)
        while needed := raised_capacities(scene, state):
            for name, new in needed:
                raises.append(announce_raise(scene.config, name, new, state, first))
                scene = with_capacity(scene, name, new)
            t0 = time.perf_counter()
            compiled = _compiled_chunk(scene, length, first)
            compile_s += time.perf_counter() - t0
            state, diags, taken = compiled(first, scene.params, stop)
        taken = np.asarray(taken)
        records.append({k: v[taken] for k, v in history_dict(diags).items()})
        status = int(state.status)
        bar.update(
            int(state.step),
            t=float(state.time),
            cg=float(records[-1]["cg_residual"].max(initial=0)),
        )
        last = chunk == n_chunks - 1
        if out is not None and every and (status or last or (chunk + 1) % every == 0):
            snapshots.append(_snapshot(out, len(snapshots), state))
            _write_series(out, snapshots, records, scene.config.precision)
        if status:
            break
        if checkpoint_every and (last or checkpoint_due(chunk, length, checkpoint_every)):
            checkpoint = Checkpoint(
                scene=scene.name,
                params=scene.values,
                chunk=chunk + 1,
                chunk_length=length,
                n_steps=scene.n_steps,
                dt=float(scene.params.dt),
                snapshot_every=every,
                state=state,
                history=_concatenate(records),
                snapshots=tuple((p.relative_to(out).as_posix(), t, n) for p, t, n in snapshots),
                capacity_raises=tuple(raises),
            )
            write_checkpoint(out / "checkpoints", checkpoint)
    bar.close()
    run_s = time.perf_counter() - run_start
    history = _concatenate(records)

    status = int(state.status)
    message = status_message(scene, state, history)
    metrics = scene.metrics(scene.state, state, history) if status == 0 else {}
    summary = {
        "scene": scene.name,
        "params": scene.values,
        "particles": int(np.sum(np.asarray(scene.state.kind) != Kind.INACTIVE)),
        "fluid_particles": int(np.sum(np.asarray(scene.state.kind) == Kind.FLUID)),
        "capacity": scene.config.capacity,
        "max_neighbors": scene.config.max_neighbors,
        "cell_capacity": scene.config.cell_capacity,
        "preconditioner": scene.config.preconditioner,
        "capacity_raises": raises,
        "steps": int(state.step),
        "dt": float(scene.params.dt),
        "dt_limits": scene.dt_limits,
        "t_end": float(state.time),
        "wall_time_s": run_s + compile_s,
        "compile_time_s": compile_s,
        "run_time_s": run_s,
        "status": message,
        "cg_residual_max": float(history["cg_residual"].max(initial=0)),
        "density_error_max": float(history["density_error"].max(initial=0)),
        "device": str(jax.devices()[0]),
        "jax_version": jax.__version__,
        "metrics": {k: plain_value(v) for k, v in metrics.items()},
    }
    if out is not None:
        if not every:
            _write_series(out, [], records, scene.config.precision)
        io.write_json_atomic(out / "summary.json", summary)
    result = RunResult(
        scene=scene,
        final=state,
        history=history,
        summary=summary,
        resumed_from_step=None if start is None else start.step,
    )
    if status and throw:
        raise SimulationError(message, result)
    return result


def _continued(scene: Scene, start: Checkpoint, snapshot_count: int):
    """(scene, chunk length, snapshot cadence) of the run that ``start`` continues: its time
    step, chunks and cadence; its step count, or with another ``t_end`` the steps of its time
    step that reach it (announced with a ``CheckpointWarning``)."""
    dt = start.dt if start.dt is not None else start.params["t_end"] / start.n_steps
    every = start.snapshot_every
    if every is None:
        every = chunk_plan(start.n_steps, snapshot_count)[2]
    n_steps = start.n_steps
    t_end = scene.values["t_end"]
    if t_end != start.params["t_end"]:
        n_steps = max(start.step + 1, math.ceil(t_end / dt - 1e-9))
        warnings.warn(
            f"t_end {start.params['t_end']} -> {t_end}: the run goes on from step {start.step} "
            f"to step {n_steps} (t = {n_steps * dt:.6g}) with its time step {dt:.6g} and "
            f"chunks of {start.chunk_length} steps",
            CheckpointWarning,
            stacklevel=3,
        )
    params = eqx.tree_at(lambda p: p.dt, scene.params, jnp.asarray(dt, scene.params.dt.dtype))
    return dataclasses.replace(scene, params=params, n_steps=n_steps), start.chunk_length, every


def with_capacity(scene: Scene, name: str, value: int) -> Scene:
    """``scene`` with the static capacity ``name`` (max_neighbors, cell_capacity) set to
    ``value``; its parameters keep recording the user's choice (0: automatic)."""
    return dataclasses.replace(scene, config=dataclasses.replace(scene.config, **{name: value}))


def announce_raise(config: Config, name: str, new: int, state: State, first: State) -> dict:
    """Warn (``CapacityWarning``) that capacity ``name`` of ``config`` goes up to ``new``
    because ``state`` overflowed it, the chunk being rerun from ``first``; return the record
    the summary keeps (parameter, from, to, step, time)."""
    step, t = int(state.step), float(state.time)
    old = getattr(config, name)
    warnings.warn(
        f"raised {name} from {old} to {new} at step {step} (t = {t:.6g}) and reran the chunk "
        f"from step {int(first.step)}; --set {name}={new} starts there",
        CapacityWarning,
        stacklevel=3,
    )
    return {"parameter": name, "from": old, "to": new, "step": step, "time": t}


def raised_capacities(scene: Scene, state: State) -> list[tuple[str, int]]:
    """(name, new value) of each automatic capacity that ``state``, stopped on a neighbour or
    cell overflow, needs raised: ``max_neighbors`` to 1.15x the state's largest neighbour
    count, ``cell_capacity`` to 1.25x its fullest cell (multiples of 4 and of 1, at most 512).
    Other failures of the same step are ignored: with incomplete neighbour lists they may be
    its consequences (a CG solve that fails on them), and the rerun shows the real ones.

    The counts come from ``find_neighbors`` with doubled capacities (doubled again while those
    overflow too). Empty when the run must stop instead: no overflow, or an overflowing
    capacity that the user set (nonzero parameter) or that is already 512.
    """
    status = int(state.status)
    config, limit = scene.config, 512
    bits = {"max_neighbors": Status.NEIGHBOR_OVERFLOW, "cell_capacity": Status.CELL_OVERFLOW}
    wanted = [name for name, bit in bits.items() if status & bit]
    user_set = [name for name in wanted if scene.values.get(name)]
    if not wanted or user_set or any(getattr(config, name) >= limit for name in wanted):
        return []
    roomy = config
    while True:
        roomy = dataclasses.replace(
            roomy,
            max_neighbors=min(limit, 2 * roomy.max_neighbors),
            cell_capacity=min(limit, 2 * roomy.cell_capacity),
        )
        neighbors = find_neighbors(roomy, state.position, state.active)
        if not int(neighbors.status) or roomy.max_neighbors == roomy.cell_capacity == limit:
            break
    active = np.asarray(state.active)
    largest = int(np.asarray(neighbors.mask).sum(axis=1).max())
    fullest = int(np.bincount(np.asarray(neighbors.cell)[active]).max())
    target = {
        "max_neighbors": 4 * math.ceil(1.15 * largest / 4),
        "cell_capacity": math.ceil(1.25 * fullest),
    }
    least = {"max_neighbors": config.max_neighbors + 4, "cell_capacity": config.cell_capacity + 1}
    return [(name, min(limit, max(target[name], least[name]))) for name in wanted]


def status_message(scene: Scene, state: State, history: dict[str, np.ndarray]) -> str:
    """ "ok" for a healthy final state, else ``failure_message`` for it."""
    if int(state.status) == 0:
        return "ok"
    return failure_message(scene.config, state, history, rest_density=float(scene.params.density))


def failure_message(
    config: Config, state: State, history: dict[str, np.ndarray], *, rest_density: float = 1.0
) -> str:
    """What went wrong, at which step and time, and where (particle index and position)."""
    bad = np.nonzero(history["status"] != 0)[0]
    first = int(bad[0]) if bad.size else len(history["status"]) - 1
    step = first + 1
    t = float(history["time"][first])
    status = int(state.status)
    parts = [f"run stopped at step {step} (t = {t:.6g}): " + "; ".join(describe_status(status))]
    where = _offending_particle(config, state, status, rest_density)
    if where:
        parts.append(where)
    return ". ".join(parts)


def _offending_particle(config: Config, state: State, status: int, rest_density: float) -> str:
    fluid = np.asarray(state.kind) == Kind.FLUID
    x = np.asarray(state.position)
    u = np.asarray(state.velocity)
    bad = np.zeros_like(fluid)
    tests = ()  # integrate.escaped's, for an escaped particle
    if status & Status.NONFINITE:
        bad = fluid & ~(np.isfinite(x).all(1) & np.isfinite(u).all(1))
    elif status & Status.OUT_OF_DOMAIN:
        tests = tuple(map(np.asarray, escaped(config, jnp.asarray(x), jnp.asarray(fluid))))
        bad = tests[0].any(1) | tests[1].any(1)
    elif status & Status.DENSITY_ERROR:
        error = np.abs(np.asarray(state.density) / rest_density - 1.0)
        bad = fluid & (error > config.max_density_error)
    elif status & Status.CELL_OVERFLOW:
        return _fullest_cell(config, state)
    if not bad.any():
        return ""
    i = int(np.argmax(bad))
    return (
        f"offending particle: index {i} (1 of {int(bad.sum())}) at position "
        f"{np.round(x[i], 6).tolist()} with velocity {np.round(u[i], 6).tolist()}"
        + (f", {_where_escaped(config, *tests, i)}" if tests else "")
    )


def _where_escaped(config: Config, beyond, inside, depth, i: int) -> str:
    """Where escaped particle i is (``integrate.escaped``'s tests): beyond which side of the
    box, or how deep inside which solid."""
    if beyond[i].any():
        a = int(np.argmax(beyond[i]))
        return f"beyond the box's {'xy'[a]} range [{config.lower[a]:.6g}, {config.upper[a]:.6g}]"
    k = int(np.argmax(inside[i]))
    return f"{depth[i, k]:.3g} dx inside solid {k} ({config.solids[k]})"


def _fullest_cell(config: Config, state: State) -> str:
    """Where the cell list overflowed: the fullest cell, its centre and what it holds."""
    active = np.asarray(state.active)
    cells = np.asarray(cell_coordinates(config, jnp.asarray(state.position)))[active]
    ny = config.cells_per_axis[1]
    ids = cells[:, 0] * ny + cells[:, 1]
    counts = np.bincount(ids)
    fullest = int(np.argmax(counts))
    side = np.asarray(config.box_length) / np.asarray(config.cells_per_axis)
    centre = np.asarray(config.lower) + (np.asarray(divmod(fullest, ny)) + 0.5) * side
    kinds = np.asarray(state.kind)[active][ids == fullest]
    held = ", ".join(
        f"{int(np.sum(kinds == k))} {k.name.lower()}" for k in Kind if np.any(kinds == k)
    )
    return (
        f"fullest cell: {int(counts[fullest])} particles (cell_capacity "
        f"{config.cell_capacity}) centred at {np.round(centre, 4).tolist()} ({held})"
    )


def history_dict(diags) -> dict[str, np.ndarray]:
    """Per-step diagnostics as series over the steps: forces split into ``name_x`` and
    ``name_y``, the probe profiles (``StepDiagnostics.PROFILES``) kept as [steps, bins]."""
    out = {}
    for f in dataclasses.fields(diags):
        value = np.asarray(getattr(diags, f.name))
        if value.ndim == 2 and f.name not in StepDiagnostics.PROFILES:
            out[f"{f.name}_x"], out[f"{f.name}_y"] = value[:, 0], value[:, 1]
        else:
            out[f.name] = value
    return out


def _snapshot(out: pathlib.Path, index: int, state: State):
    fields = {name: np.asarray(getattr(state, name)) for name in SNAPSHOT_FIELDS}
    active = fields["kind"] != Kind.INACTIVE
    fields = {k: v[active] for k, v in fields.items()}
    path = io.write_snapshot(
        out / "snapshots", index, step=int(state.step), time=float(state.time), fields=fields
    )
    return path, float(state.time), int(active.sum())


def _concatenate(records: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    return {k: np.concatenate([r[k] for r in records]) for k in records[0]}


def _write_series(out: pathlib.Path, snapshots, records, precision: str) -> None:
    io.write_history(out / "history.h5", _concatenate(records))
    if snapshots:
        paths, times, counts = zip(*snapshots, strict=True)
        io.write_xdmf(
            out / "snapshots.xmf",
            list(paths),
            list(times),
            n_points=list(counts),
            fields={"velocity": (2,), "pressure": (), "density": (), "kind": ()},
            precision=8 if precision == "float64" else 4,
        )


def plain_value(value):
    value = np.asarray(value)
    return value.item() if value.ndim == 0 else value.tolist()
