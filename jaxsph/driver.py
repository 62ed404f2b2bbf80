"""The driver: run a scene in jitted chunks, report progress, check health, write output.

``simulate(scene)`` splits the run into chunks of equal length, each one call of a compiled
``lax.scan`` (no host callbacks inside). Between chunks Python updates the progress bar, checks
the status bits, appends to the time history and writes snapshots. The compiled chunk is
cached per (static configuration, chunk length, array types), so a second run with the same
static configuration compiles nothing. ``ChunkedRun`` is that loop: it runs the chunks of one
scene, or of a vmapped batch of scenes (``jaxsph.sweep``), grows the automatic capacities,
collects each member's history and shows the progress; ``simulate`` adds the snapshots,
checkpoints, resume and the summary.

A run that goes unhealthy stops at the end of the chunk in which it failed (the step itself
freezes the state at the failing step), writes what it has (summary with the diagnostic, the
history up to the failure, a snapshot of the failing state) and raises ``SimulationError``
with what happened, when and where (``health.failure_message``; ``throw=False`` returns the
result instead).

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

Ctrl-C (SIGINT) during the chunk loop stops the run at the end of the chunk in progress: the
driver writes a checkpoint of that chunk end (with or without ``checkpoint_every``), the
history and a summary whose status is "interrupted", then raises ``Interrupted`` (a
``KeyboardInterrupt``); a resume from that checkpoint ends bit-identical to an uninterrupted
run. A second Ctrl-C interrupts at once.

Capacities left automatic (``max_neighbors`` and ``cell_capacity`` 0) grow instead of stopping
the run: a chunk that overflows one is rerun from its first state with room for the failing
state's fullest neighbourhood or cell plus a margin (``health.raised_capacities``), announced
with a ``CapacityWarning`` and recorded in the summary and the checkpoints. So the automatic
sizes can be tight: every [N, K] pair array shrinks with K, and the step's cost with it.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import math
import os
import pathlib
import signal
import sys
import threading
import time
import warnings
from collections.abc import Iterator

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from jaxsph import io, shifting
from jaxsph.checkpoint import Checkpoint, CheckpointWarning, find_checkpoint, write_checkpoint
from jaxsph.diagnostics import MeasurementWarning
from jaxsph.health import raised_capacities, status_message
from jaxsph.integrate import rollout, vorticity
from jaxsph.neighbors import sort_by_cell
from jaxsph.progress import ProgressBar
from jaxsph.scenes import SCENES, Scene
from jaxsph.state import Config, Kind, State

DEFAULT_CHUNKS = 20
SNAPSHOT_FIELDS = ("position", "velocity", "pressure", "density", "kind", "id")
# each snapshot field's trailing shape, as the XDMF sidecar describes it (vorticity: computed)
SERIES_FIELDS = {
    "velocity": (2,),
    "pressure": (),
    "density": (),
    "vorticity": (),
    "kind": (),
    "id": (),
}


class CapacityWarning(UserWarning):
    """An automatic capacity (``max_neighbors``, ``cell_capacity``) was raised during a run."""


class SimulationError(RuntimeError):
    """A run stopped unhealthy; ``result`` holds what was computed up to the failure."""

    def __init__(self, message: str, result: RunResult):
        super().__init__(message)
        self.result = result


class Interrupted(KeyboardInterrupt):
    """Ctrl-C (SIGINT) stopped a run at the end of a chunk. ``result`` holds what was computed
    (its summary's status is "interrupted"); with an ``out_dir`` the output so far is written,
    with a checkpoint of that chunk end from which ``resume=True`` continues."""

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


def _compiled_chunk(
    config: Config, length: int, state, params, stop, *, batched: bool = False, devices: int = 1
):
    """AOT-compiled chunk ``(state, params, stop_at) -> (state, diags, taken)``, vmapped over
    the members when ``batched`` (over ``devices``: ``sweep.batch_map``, one vmap of its own
    members per device); cached per (configuration, chunk length, batched, devices, array
    types)."""
    global compile_count
    leaves = jax.tree_util.tree_leaves((state, params))
    key = (config, length, batched, devices, tuple((x.shape, x.dtype) for x in leaves))
    if key not in _COMPILED:

        def chunk(s, p, stop_at):
            return chunk_rollout(config, s, p, length, stop_at)

        if batched and devices > 1:  # each device maps its own members (shard_map)
            from jaxsph.sweep import batch_map

            fn = jax.jit(batch_map(chunk, devices))
        else:
            fn = jax.jit(jax.vmap(chunk) if batched else chunk)
        _COMPILED[key] = fn.lower(state, params, stop).compile()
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


class ChunkedRun:
    """The chunk loop of ``simulate`` and ``sweep``: compiled chunks of one scene, or of a
    vmapped batch of scenes that share one ``Config``, with the automatic capacities grown,
    each member's per-step history collected and a progress bar.

    A chunk in which a member that was running stopped on an automatic capacity is rerun from
    its first state with the capacity raised for all members (``health.raised_capacities``;
    the largest any member needs), announced with a ``CapacityWarning``.

    Args:
        members: the scenes. A batch may hold more rows than members (a sharded sweep pads
            it); those are run but not recorded.
        state: a state of the run's array types, to compile the chunk for.
        params: the parameters.
        stop: the step at which each member stops (``rollout``'s ``stop_at``).
        length: steps per chunk.
        batched: whether ``state``, ``params`` and ``stop`` are stacked over the members (the
            chunk is vmapped).
        devices: number of devices the batch is sharded over.
        progress: show a progress bar labelled ``label`` on stderr.
        history: each member's history before the first chunk (a resumed run's).
        raises: the capacity raises before the first chunk (a resumed run's).

    Attributes:
        members: the scenes, with the capacities raised so far.
        raises: the capacity raises (``announce_raise``'s records; in a batch with the
            ``member`` whose state needed it).
        compile_s: seconds spent compiling.
        run_s: seconds of the chunk loop, compiling excluded (set when ``chunks`` ends).
    """

    def __init__(
        self,
        members: list[Scene],
        state,
        params,
        stop,
        length: int,
        *,
        batched: bool = False,
        devices: int = 1,
        progress: bool = False,
        label: str = "",
        history: list[dict[str, np.ndarray]] | None = None,
        raises=(),
    ):
        self.members = list(members)
        self.params, self.stop, self.length = params, stop, length
        self.batched, self.devices = batched, devices
        self.progress, self.label = progress, label
        self.raises = list(raises)
        self.compile_s = self.run_s = 0.0
        self.stop_requested = False  # set to end the chunk loop after the chunk in progress
        self._records = [[] if history is None else [history[i]] for i in range(len(members))]
        self._compiled = self._compile(state)

    def member(self, tree, i: int):
        """Member ``i``'s part of ``tree`` (a single run's tree itself)."""
        return jax.tree_util.tree_map(lambda x: x[i], tree) if self.batched else tree

    def history(self, i: int = 0) -> dict[str, np.ndarray]:
        """Member ``i``'s per-step history so far."""
        return _concatenate(self._records[i])

    def running(self, state) -> bool:
        """Whether a member of ``state`` is healthy and short of its stop step."""
        status, step = np.asarray(state.status), np.asarray(state.step)
        return bool(np.any((status == 0) & (step < np.asarray(self.stop))))

    def chunks(self, state, first: int, end: int) -> Iterator[tuple[int, State]]:
        """Run chunks ``first`` to ``end - 1`` from ``state``, yielding (chunk, state) after
        each; end after the chunk that leaves no member running. Iterate to the end: that
        closes the progress bar and sets ``run_s``."""
        n_steps = max(m.n_steps for m in self.members)
        done = self._done(state)
        bar = ProgressBar(n_steps, label=self.label, enabled=self.progress, initial=done)
        start, compiled_before = time.perf_counter(), self.compile_s
        for chunk in range(first, end):
            state = self._run_chunk(state)
            info = {"t": float(np.max(np.asarray(state.time)))}
            if not self.batched:
                info["cg"] = float(self._records[0][-1]["cg_residual"].max(initial=0))
            bar.update(self._done(state), **info)
            yield chunk, state
            if not self.running(state) or self.stop_requested:
                break
        bar.close()
        self.run_s = time.perf_counter() - start - (self.compile_s - compiled_before)

    def _done(self, state) -> int:
        """Steps done by the member furthest on (of its own ``n_steps``)."""
        n = len(self.members)
        step = np.asarray(state.step).reshape(-1)[:n]
        left = np.asarray(self.stop).reshape(-1)[:n] - step
        return int(np.max(np.asarray([m.n_steps for m in self.members]) - left))

    def _compile(self, state):
        t0 = time.perf_counter()
        compiled = _compiled_chunk(
            self.members[0].config,
            self.length,
            state,
            self.params,
            self.stop,
            batched=self.batched,
            devices=self.devices,
        )
        self.compile_s += time.perf_counter() - t0
        return compiled

    def _run_chunk(self, begin):
        """One chunk from ``begin``, rerun while ``_needed`` asks for larger capacities; its
        history recorded."""
        state, diags, taken = self._compiled(begin, self.params, self.stop)
        while needed := self._needed(begin, state):
            for name, (new, i) in needed.items():
                config = self.members[0].config
                record = announce_raise(
                    config, name, new, self.member(state, i), self.member(begin, i)
                )
                self.raises.append({**record, "member": i} if self.batched else record)
                self.members = [with_capacity(m, name, new) for m in self.members]
            self._compiled = self._compile(begin)
            state, diags, taken = self._compiled(begin, self.params, self.stop)
        diags, taken = jax.tree_util.tree_map(np.asarray, (diags, taken))
        for i, records in enumerate(self._records):
            mask = self.member(taken, i)
            records.append({k: v[mask] for k, v in history_dict(self.member(diags, i)).items()})
        return state

    def _needed(self, begin, state) -> dict[str, tuple[int, int]]:
        """{capacity: (new value, member that needs the most)} over the members that were
        running at the chunk's start and stopped on an automatic capacity; empty when none
        needs one."""
        needed: dict[str, tuple[int, int]] = {}
        was, now = (np.asarray(s.status).reshape(-1) for s in (begin, state))
        for i, scene in enumerate(self.members):
            if was[i] or not now[i]:
                continue
            for name, new in raised_capacities(scene, self.member(state, i)):
                if new > needed.get(name, (0, 0))[0]:
                    needed[name] = (new, i)
        return needed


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
        Interrupted: on Ctrl-C (SIGINT), at the end of the chunk in progress, after writing
            the output so far (summary status "interrupted") and a checkpoint of that chunk
            end, whatever ``checkpoint_every``; ``resume=True`` continues from it.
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
    run = ChunkedRun(
        [scene],
        scene.state,
        scene.params,
        jnp.asarray(scene.n_steps, dtype=jnp.int32),
        length,
        progress=progress,
        label=scene.name,
        history=None if start is None else [start.history],
        raises=raises,
    )

    snapshots: list[tuple[pathlib.Path, float, int]] = []
    if start is None:
        state, first_chunk = scene.state, 0
        if out is not None and every:
            snapshots.append(_snapshot(out, 0, state, scene))
    else:
        state, first_chunk = start.state, start.chunk
        snapshots = [(out / path, t, n) for path, t, n in start.snapshots]

    def write_checkpoint_at(chunks_done: int, state: State) -> None:
        checkpoint = Checkpoint(
            scene=scene.name,
            params=scene.values,
            chunk=chunks_done,
            chunk_length=length,
            n_steps=scene.n_steps,
            dt=float(scene.params.dt),
            snapshot_every=every,
            state=state,
            history=run.history(),
            snapshots=tuple((p.relative_to(out).as_posix(), t, n) for p, t, n in snapshots),
            capacity_raises=tuple(run.raises),
        )
        write_checkpoint(out / "checkpoints", checkpoint)

    chunks = run.chunks(state, first_chunk, n_chunks)
    chunks_done, checkpointed = first_chunk, None
    with _stop_on_interrupt(run):
        for chunk, state in chunks:  # state: the last chunk's (the start's if none is left)
            status = int(state.status)
            last = chunk == n_chunks - 1
            if out is not None and every and (status or last or (chunk + 1) % every == 0):
                snapshots.append(_snapshot(out, len(snapshots), state, run.members[0]))
                _write_series(out, snapshots, run.history(), scene.config.precision)
            due = last or checkpoint_due(chunk, length, checkpoint_every)
            if checkpoint_every and not status and due:
                write_checkpoint_at(chunk + 1, state)
                checkpointed = chunk + 1
            chunks_done = chunk + 1
    status = int(state.status)
    # Ctrl-C: stopped at a chunk end short of the run's end (healthy, else it is a failure)
    interrupted = run.stop_requested and not status and int(state.step) < scene.n_steps
    if interrupted and out is not None:
        if checkpointed != chunks_done:
            write_checkpoint_at(chunks_done, state)
        _write_series(out, snapshots, run.history(), scene.config.precision)
    scene, history = run.members[0], run.history()
    compile_s, run_s = run.compile_s, run.run_s

    message = "interrupted" if interrupted else status_message(scene, state, history)
    metrics = scene.metrics(scene.state, state, history) if not (status or interrupted) else {}
    summary = {
        "scene": scene.name,
        "params": scene.values,
        "particles": int(np.sum(np.asarray(scene.state.kind) != Kind.INACTIVE)),
        "fluid_particles": int(np.sum(np.asarray(scene.state.kind) == Kind.FLUID)),
        "capacity": scene.config.capacity,
        "max_neighbors": scene.config.max_neighbors,
        "cell_capacity": scene.config.cell_capacity,
        "preconditioner": scene.config.preconditioner,
        "capacity_raises": run.raises,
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
        **shift_check(scene, history, warn=not status),
        "device": str(jax.devices()[0]),
        "jax_version": jax.__version__,
        **io.code_version(),
        "metrics": {k: plain_value(v) for k, v in metrics.items()},
    }
    if out is not None:
        if not every:
            _write_series(out, [], history, scene.config.precision)
        io.write_json_atomic(out / "summary.json", summary)
    result = RunResult(
        scene=scene,
        final=state,
        history=history,
        summary=summary,
        resumed_from_step=None if start is None else start.step,
    )
    if interrupted:
        raise Interrupted(
            f"interrupted at step {int(state.step)} (t = {float(state.time):.6g})", result
        )
    if status and throw:
        raise SimulationError(message, result)
    return result


def shift_check(scene: Scene, history: dict, *, warn: bool = True) -> dict:
    """How hard the particle shift worked over a run: ``shift_capped_fraction``, the fraction
    of fluid particle-steps whose shift was cut to ``shifting.MAX_SHIFT_OVER_DX`` dx, and
    ``shift_rms_over_dx``, the mean over the steps of the rms shift in units of dx (0 without
    shifting); ``shift_warning``, issued as a ``MeasurementWarning`` too, where the capped
    fraction exceeds ``shifting.CAPPED_WARN_FRACTION`` (with ``warn``: not for a run that
    stopped unhealthy, whose last step is not a shift).

    Xu's shift is an explicit step of size ``shift_coefficient x U_max dt``; above a size the
    step over-shoots and only the cap holds the particles: the shift then grows several times
    faster than dt and the results depend on the size of its step (at the cylinder's D/dx 8,
    Re 100 and cfl 0.25, 20 % of the shifts capped and St 3 % below its value at cfl 0.125:
    docs/validation/cylinder.md, "The term: the size of one shift step")."""
    capped = np.asarray(history["shift_capped"], float)
    rms = np.asarray(history["shift_rms"], float)
    out = {
        "shift_capped_fraction": float(capped.mean()) if capped.size else 0.0,
        "shift_rms_over_dx": float(rms.mean()) if rms.size else 0.0,
        "shift_warning": None,
    }
    if not warn or out["shift_capped_fraction"] <= shifting.CAPPED_WARN_FRACTION:
        return out
    worst = int(np.argmax(capped))
    values = scene.values
    out["shift_warning"] = (
        f"the particle shift hit its cap ({shifting.MAX_SHIFT_OVER_DX:g} dx) in "
        f"{out['shift_capped_fraction']:.1%} of the fluid particle-steps (at most "
        f"{capped[worst]:.1%}, at t = {float(history['time'][worst]):.6g}): the explicit shift "
        f"over-shoots at shift_coefficient {values.get('shift_coefficient')} and cfl "
        f"{values.get('cfl')}, and the results then depend on the size of its step; a lower "
        "shift_coefficient x cfl keeps it under the cap"
    )
    warnings.warn(
        f"{scene.name}: {out['shift_warning']}", MeasurementWarning, stacklevel=_outside_jaxsph()
    )
    return out


@contextlib.contextmanager
def _stop_on_interrupt(run: ChunkedRun) -> Iterator[None]:
    """While the chunk loop runs, the first Ctrl-C (SIGINT) asks ``run`` to stop at the end of
    the chunk in progress (one blocking XLA call, which a signal does not cut short anyway); a
    second one raises ``KeyboardInterrupt`` at once. Only in the main thread and where Python's
    default SIGINT handler is installed; elsewhere nothing changes."""
    if (
        threading.current_thread() is not threading.main_thread()
        or signal.getsignal(signal.SIGINT) is not signal.default_int_handler
    ):
        yield
        return

    def stop(signum, frame):
        run.stop_requested = True
        signal.signal(signal.SIGINT, signal.default_int_handler)

    signal.signal(signal.SIGINT, stop)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, signal.default_int_handler)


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
        stacklevel=_outside_jaxsph(),
    )
    return {"parameter": name, "from": old, "to": new, "step": step, "time": t}


def _outside_jaxsph() -> int:
    """The ``stacklevel`` at which a warning issued by the caller points at the first frame
    outside the jaxsph package (the user's call of ``simulate`` or ``sweep``)."""
    package = os.path.dirname(__file__) + os.sep
    frame, level = sys._getframe(1), 1
    while frame is not None and frame.f_code.co_filename.startswith(package):
        frame, level = frame.f_back, level + 1
    return level


def history_dict(diags) -> dict[str, np.ndarray]:
    """Per-step diagnostics as numpy series over the steps (``StepDiagnostics.series``)."""
    return jax.tree_util.tree_map(np.asarray, diags).series()


def _snapshot(out: pathlib.Path, index: int, state: State, scene: Scene):
    """Write the active particles of ``state`` (``SNAPSHOT_FIELDS`` and the SPH vorticity) as
    snapshot ``index``; return (path, time, particle count)."""
    fields = {name: np.asarray(getattr(state, name)) for name in SNAPSHOT_FIELDS}
    fields["vorticity"] = np.asarray(_vorticity(scene.config, state, scene.params))
    active = fields["kind"] != Kind.INACTIVE
    fields = {k: v[active] for k, v in fields.items()}
    path = io.write_snapshot(
        out / "snapshots", index, step=int(state.step), time=float(state.time), fields=fields
    )
    return path, float(state.time), int(active.sum())


@functools.partial(jax.jit, static_argnums=0)
def _vorticity(config: Config, state: State, params) -> jax.Array:
    return vorticity(config, state, params)


def _concatenate(records: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    return {k: np.concatenate([r[k] for r in records]) for k in records[0]}


def _write_series(out: pathlib.Path, snapshots, history, precision: str) -> None:
    io.write_history(out / "history.h5", history)
    if snapshots:
        write_snapshot_index(out, snapshots, precision)


def write_snapshot_index(out: pathlib.Path, snapshots, precision: str) -> None:
    """``out/snapshots.xmf``, the XDMF index of the snapshots ``[(path, time, count), ...]``."""
    paths, times, counts = zip(*snapshots, strict=True)
    io.write_xdmf(
        out / "snapshots.xmf",
        list(paths),
        list(times),
        n_points=list(counts),
        fields=SERIES_FIELDS,
        precision=8 if precision == "float64" else 4,
    )


def plain_value(value):
    """A number or nested list of numbers for JSON, from an array or scalar."""
    value = np.asarray(value)
    return value.item() if value.ndim == 0 else value.tolist()
