"""Parameter sweeps as one compiled, vmapped program per static configuration.

``sweep(scene, vary, fixed)`` runs every member of the Cartesian product of the ``vary``
lists. Members whose static configuration (``Config``: resolution, models, capacity, ...)
agree form a group; each group is one ``jax.vmap`` of the chunked ``rollout`` over the stacked
initial states, ``Params`` and per-member step counts (members with fewer steps stop early
through ``stop_at``), compiled once. Parameters that only enter ``Params`` (re, alpha, the
shifting coefficient, the gradient blend, ...) therefore sweep in one program; a parameter that
changes the configuration (nx, a model choice) makes one group per value.

With several devices the batch axis is sharded over them (``jax.sharding``, one mesh axis
"batch"; the batch is padded to a multiple of the device count by repeating its last member,
whose copies are dropped). Under vmap a member that goes unhealthy freezes at its failing step
and reports its status; the others run on. Automatic capacities (``max_neighbors``,
``cell_capacity`` at 0) grow as in ``driver.simulate``: a chunk in which a running member
overflows one is rerun, for the whole group, with room for the fullest member.
"""

from __future__ import annotations

import dataclasses
import itertools
import time
import warnings

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from jaxsph import scenes
from jaxsph.driver import (
    announce_raise,
    chunk_plan,
    chunk_rollout,
    history_dict,
    plain_value,
    raised_capacities,
    status_message,
    with_capacity,
)
from jaxsph.progress import ProgressBar
from jaxsph.scenes import ParameterError, Scene
from jaxsph.state import Kind


@dataclasses.dataclass
class SweepResult:
    """One row per member (its varied values, metrics, status, steps), the resolved
    parameters all members share (``params``: defaults, preset and ``fixed``), timings, and
    each member's per-step history (``histories``, in the order of ``rows``; what
    ``history.h5`` of a ``jaxsph run`` holds), and the automatic capacities raised on the way
    (``capacity_raises``: as in a run's summary, with the ``member`` whose state needed it)."""

    rows: list[dict]
    varied: list[str]
    params: dict
    groups: int
    compile_time_s: float
    run_time_s: float
    devices: int
    histories: list[dict[str, np.ndarray]]
    capacity_raises: list[dict]


def members(scene: str, vary: dict[str, list], fixed: dict | None = None) -> list[Scene]:
    """Build (and validate) one scene per point of the product of the ``vary`` lists."""
    if not vary:
        raise ParameterError("a sweep needs at least one --vary PARAM=v1,v2,...")
    for name, values in vary.items():
        if len(values) == 0:
            raise ParameterError(f"--vary {name} needs at least one value")
    names = list(vary)
    overlap = set(names) & set(fixed or {})
    if overlap:
        raise ParameterError(f"parameter(s) {', '.join(sorted(overlap))} both varied and set")
    return [
        scenes.build(scene, {**(fixed or {}), **dict(zip(names, point, strict=True))})
        for point in itertools.product(*vary.values())
    ]


def _stack(trees):
    return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *trees)


def _member(tree, i: int):
    return jax.tree_util.tree_map(lambda x: x[i], tree)


def _shard(tree, n_devices: int):
    mesh = Mesh(np.array(jax.devices()[:n_devices]), ("batch",))
    sharding = NamedSharding(mesh, PartitionSpec("batch"))
    return jax.tree_util.tree_map(lambda x: jax.device_put(x, sharding), tree)


def run_group(
    group: list[Scene], *, devices: int = 1, progress: bool = False
) -> tuple[list, list[dict], float, float, list[dict]]:
    """Run scenes sharing one Config as one vmapped program.

    Returns (final states, histories, compile seconds, run seconds), one entry per member, and
    the capacity raises (``member``: the index in ``group`` of the state that needed it).
    """
    n_members = len(group)
    padded = group + [group[-1]] * (-n_members % devices)
    state = _stack([s.state for s in padded])
    params = _stack([s.params for s in padded])
    first = np.asarray([int(s.state.step) for s in padded])
    stop = jnp.asarray(first + np.asarray([s.n_steps for s in padded]), dtype=jnp.int32)
    n_max = max(s.n_steps for s in group)
    n_chunks, length, _ = chunk_plan(n_max, 0)
    if devices > 1:
        state, params, stop = _shard((state, params, stop), devices)

    def compile_chunk(config, state):
        def chunk(s, p, k):
            return chunk_rollout(config, s, p, length, k)

        return jax.jit(jax.vmap(chunk)).lower(state, params, stop).compile()

    t0 = time.perf_counter()
    compiled = compile_chunk(group[0].config, state)
    compile_s = time.perf_counter() - t0
    bar = ProgressBar(n_max, label=f"sweep of {n_members}", enabled=progress)
    records, raises = [], []
    start = time.perf_counter()
    for _ in range(n_chunks):
        begin = state
        state, diags, taken = compiled(begin, params, stop)
        while needed := _group_raises(group, begin, state):
            for name, (new, i) in needed.items():
                record = announce_raise(
                    group[0].config, name, new, _member(state, i), _member(begin, i)
                )
                raises.append({**record, "member": i})
                group = [with_capacity(s, name, new) for s in group]
            t0 = time.perf_counter()
            compiled = compile_chunk(group[0].config, begin)
            compile_s += time.perf_counter() - t0
            state, diags, taken = compiled(begin, params, stop)
        records.append((jax.tree_util.tree_map(np.asarray, diags), np.asarray(taken)))
        done = int(np.max(np.asarray(state.step) - first))
        bar.update(done, t=float(np.max(np.asarray(state.time))))
        running = (np.asarray(state.status) == 0) & (np.asarray(state.step) < np.asarray(stop))
        if not np.any(running):
            break
    bar.close()
    run_s = time.perf_counter() - start
    finals, histories = [], []
    for i in range(n_members):
        finals.append(_member(state, i))
        parts = [{k: v[t[i]] for k, v in history_dict(_member(d, i)).items()} for d, t in records]
        histories.append({k: np.concatenate([p[k] for p in parts]) for k in parts[0]})
    return finals, histories, compile_s, run_s, raises


def _group_raises(group: list[Scene], begin, state) -> dict[str, tuple[int, int]]:
    """{capacity: (new value, member that needs the most)} over the members that were
    running at the chunk's start and stopped on an automatic capacity
    (``driver.raised_capacities``); empty when no member needs one."""
    needed: dict[str, tuple[int, int]] = {}
    was, now = np.asarray(begin.status), np.asarray(state.status)
    for i, scene in enumerate(group):
        if was[i] or not now[i]:
            continue
        for name, new in raised_capacities(scene, _member(state, i)):
            if new > needed.get(name, (0, 0))[0]:
                needed[name] = (new, i)
    return needed


def sweep(
    scene: str,
    vary: dict[str, list],
    fixed: dict | None = None,
    *,
    devices: int | None = None,
    progress: bool = False,
) -> SweepResult:
    """Run the sweep; ``devices`` = number of devices to shard over (default: all)."""
    built = members(scene, vary, fixed)
    n_devices = len(jax.devices()) if devices is None else devices
    if not 1 <= n_devices <= len(jax.devices()):
        raise ParameterError(
            f"devices must be in [1, {len(jax.devices())}] (the devices JAX sees); got {devices}"
        )
    groups: dict = {}
    for index, member in enumerate(built):
        groups.setdefault(member.config, []).append(index)
    rows: list[dict] = [{} for _ in built]
    member_histories: list[dict] = [{} for _ in built]
    compile_s = run_s = 0.0
    capacity_raises = []
    for indices in groups.values():
        group = [built[i] for i in indices]
        finals, histories, c, r, raised = run_group(group, devices=n_devices, progress=progress)
        compile_s, run_s = compile_s + c, run_s + r
        capacity_raises += [{**record, "member": indices[record["member"]]} for record in raised]
        for i, member, final, history in zip(indices, group, finals, histories, strict=True):
            rows[i], member_histories[i] = _row(member, list(vary), final, history), history
    shared = {k: v for k, v in built[0].values.items() if k not in vary}
    return SweepResult(
        rows,
        list(vary),
        shared,
        len(groups),
        compile_s,
        run_s,
        n_devices,
        member_histories,
        capacity_raises,
    )


def _row(member: Scene, varied: list[str], final, history: dict) -> dict:
    status = int(final.status)
    row = {name: member.values[name] for name in varied}
    row["status"] = status_message(member, final, history)
    row["steps"] = int(final.step)
    row["t_end"] = float(final.time)
    if status == 0:
        # a member's warnings (e.g. an unresolved St) name the member
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            metrics = member.metrics(member.state, final, history)
        label = ", ".join(f"{name}={row[name]}" for name in varied)
        for w in caught:
            warnings.warn(f"sweep member {label}: {w.message}", w.category, stacklevel=2)
        row.update({k: plain_value(v) for k, v in metrics.items()})
    row["fluid_particles"] = int(np.sum(np.asarray(member.state.kind) == Kind.FLUID))
    return row
