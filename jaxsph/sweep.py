"""Parameter sweeps as one compiled, vmapped program per static configuration.

``sweep(scene, vary, fixed)`` runs every member of the Cartesian product of the ``vary``
lists. Members whose static configuration (``Config``: resolution, models, capacity, ...)
agree form a group; each group is one ``jax.vmap`` of the chunked ``rollout`` over the stacked
initial states, ``Params`` and per-member step counts (members with fewer steps stop early
through ``stop_at``), compiled once and run in the chunk loop of ``driver.simulate``
(``driver.ChunkedRun``; the compiled chunk is cached in the same way). Parameters that only
enter ``Params`` (re, alpha, the shifting coefficient, the gradient blend, ...) therefore sweep
in one program; a parameter that changes the configuration (nx, a model choice) makes one group
per value.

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
import warnings

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from jaxsph import scenes
from jaxsph.driver import ChunkedRun, chunk_plan, plain_value
from jaxsph.health import status_message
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


def _shard(tree, n_devices: int):
    mesh = Mesh(np.array(jax.devices()[:n_devices]), ("batch",))
    sharding = NamedSharding(mesh, PartitionSpec("batch"))
    return jax.tree_util.tree_map(lambda x: jax.device_put(x, sharding), tree)


def run_group(
    group: list[Scene], *, devices: int = 1, progress: bool = False
) -> tuple[list, list[dict], float, float, list[dict]]:
    """Run scenes sharing one Config as one vmapped program (``driver.ChunkedRun``).

    Returns (final states, histories, compile seconds, run seconds), one entry per member, and
    the capacity raises (``member``: the index in ``group`` of the state that needed it).
    """
    n_members = len(group)
    padded = group + [group[-1]] * (-n_members % devices)
    state = _stack([s.state for s in padded])
    params = _stack([s.params for s in padded])
    first = np.asarray([int(s.state.step) for s in padded])
    stop = jnp.asarray(first + np.asarray([s.n_steps for s in padded]), dtype=jnp.int32)
    n_chunks, length, _ = chunk_plan(max(s.n_steps for s in group), 0)
    if devices > 1:
        state, params, stop = _shard((state, params, stop), devices)
    run = ChunkedRun(
        group,
        state,
        params,
        stop,
        length,
        batched=True,
        devices=devices,
        progress=progress,
        label=f"sweep of {n_members}",
    )
    final = state
    for _, last in run.chunks(state, 0, n_chunks):
        final = last  # a sweep writes nothing between chunks
    finals = [run.member(final, i) for i in range(n_members)]
    histories = [run.history(i) for i in range(n_members)]
    return finals, histories, run.compile_s, run.run_s, run.raises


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
