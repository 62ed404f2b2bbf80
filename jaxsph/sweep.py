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

With several devices the batch axis is split over them with ``shard_map`` (``batch_map``: one
mesh axis "batch", each device a ``vmap`` of its own block of members), so each device's
members stop their CG iterations and their chunk on their own and nothing is communicated
inside a step. The batch is padded to a multiple of the device count by repeating its last
member, whose copies are dropped. ``sharded_vmap`` offers the same for any function, e.g. a
vmapped gradient. Under vmap a member that goes unhealthy freezes at its failing step and
reports its status; the others run on. Automatic capacities (``max_neighbors``,
``cell_capacity`` at 0) grow as in ``driver.simulate``: a chunk in which a running member
overflows one is rerun, for the whole group, with room for the fullest member.

With ``out_dir`` and ``checkpoint_every=N`` each group writes a sweep checkpoint (the stacked
states of its members, their histories so far and what identifies the sweep; format
``jaxsph-sweep-checkpoint-1``) to ``out_dir/checkpoints/group_<g>`` at the first chunk end at
or past every multiple of N steps and at the group's end; ``resume=True`` continues each group
from its newest intact one, so a sweep killed part-way ends bit-identical to an uninterrupted
one.

With ``out_dir`` every member also writes snapshots as ``jaxsph run`` does (the same fields,
with ids and vorticity, by ``driver._snapshot``) to ``out_dir/members/<i:03d>/snapshots``, with
an XDMF series ``snapshots.xmf`` beside them: its initial state, then every
``max(1, chunks // snapshots)`` of its chunks and at the chunk in which it ends or fails
(``snapshots``: its scene parameter, 0: none). The group keeps its chunk plan (``chunk_plan``
of its longest member with no snapshot count; writing snapshots changes no trajectory), which
is a run's plan where ``snapshots`` divides 20 (0, 1, 2, 4, 5, 10, 20), so a member of the
group's step count then writes at the chunk ends at which ``jaxsph run`` of it would. The sweep
checkpoints record each member's snapshots, so a resumed sweep keeps those written before its
checkpoint and ends with the same snapshot files as an uninterrupted one.

Across processes (after ``jax.distributed.initialize``) member ``i`` runs on process
``i % P``, on that process's local devices with no communication inside a chunk; at the end the
rows and histories are gathered to every process (``process_allgather``), and the caller
writes them from process 0. The states are not gathered: each process writes the snapshots of
its own members (distinct folders of the shared ``out_dir``).
"""

from __future__ import annotations

import contextlib
import dataclasses
import inspect
import io as stdio
import itertools
import json
import math
import os
import re
import sys
import warnings
from pathlib import Path

import h5py
import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from jaxsph import scenes
from jaxsph.checkpoint import (
    CheckpointError,
    CheckpointWarning,
    _digest,
    prune,
    with_zero_residual,
    write_verified,
)
from jaxsph.driver import (
    ChunkedRun,
    _snapshot,
    checkpoint_due,
    chunk_plan,
    plain_value,
    with_capacity,
    write_snapshot_index,
)
from jaxsph.health import status_message
from jaxsph.io import _jsonable
from jaxsph.scenes import ParameterError, Scene
from jaxsph.state import Kind, State

try:  # jax >= 0.6
    from jax import shard_map as _shard_map
except ImportError:  # jax 0.4.35 - 0.5
    from jax.experimental.shard_map import shard_map as _shard_map
# no replication checks (the batch is split, nothing is replicated); renamed in jax 0.6
_CHECK = "check_vma" if "check_vma" in inspect.signature(_shard_map).parameters else "check_rep"
_NO_CHECK = {_CHECK: False}

FORMAT = "jaxsph-sweep-checkpoint-1"
_NAME = re.compile(r"sweep_(\d+)\.h5")


@dataclasses.dataclass
class SweepResult:
    """One row per member (its varied values, metrics, status, steps), the resolved
    parameters all members share (``params``: defaults, preset and ``fixed``), timings, and
    each member's per-step history (``histories``, in the order of ``rows``; what
    ``history.h5`` of a ``jaxsph run`` holds), and the automatic capacities raised on the way
    (``capacity_raises``: as in a run's summary, with the ``member`` whose state needed it).
    ``devices`` counts the devices of all ``processes``; ``resumed`` lists the members that
    continued from a checkpoint (``{"members": [...], "chunk": chunks done}`` per group)."""

    rows: list[dict]
    varied: list[str]
    params: dict
    groups: int
    compile_time_s: float
    run_time_s: float
    devices: int
    histories: list[dict[str, np.ndarray]]
    capacity_raises: list[dict]
    processes: int = 1
    resumed: list[dict] = dataclasses.field(default_factory=list)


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


def batch_mesh(devices: int) -> Mesh:
    """A one-axis mesh, axis ``"batch"``, over the first ``devices`` local devices."""
    return Mesh(np.array(jax.local_devices()[:devices]), ("batch",))


def shard_batch(tree, devices: int):
    """``tree``'s arrays placed on ``batch_mesh(devices)``, split along their leading axis
    (``NamedSharding`` with ``PartitionSpec("batch")``)."""
    sharding = NamedSharding(batch_mesh(devices), PartitionSpec("batch"))
    return jax.tree_util.tree_map(lambda x: jax.device_put(x, sharding), tree)


def batch_map(f, devices: int):
    """``jax.vmap(f)`` over the leading axis of every argument and result, split over
    ``devices`` local devices by ``shard_map``: each device maps its own block of rows, so a
    loop inside ``f`` (a CG solve, a chunk's steps) ends when that device's rows are done, and
    nothing is communicated between devices. The batch must be a multiple of ``devices``; with
    one device this is ``jax.vmap(f)``. Jit the result; its inputs and outputs are sharded as
    ``shard_batch`` places them."""
    if devices == 1:
        return jax.vmap(f)
    spec = PartitionSpec("batch")
    mesh = batch_mesh(devices)
    return _shard_map(jax.vmap(f), mesh=mesh, in_specs=spec, out_specs=spec, **_NO_CHECK)


def sharded_vmap(f, devices: int | None = None):
    """``jax.jit(jax.vmap(f))`` with the batch split over ``devices`` local devices (default:
    all) by ``batch_map``, e.g. a gradient sweep, ``sharded_vmap(jax.value_and_grad(g))(xs)``.

    Every argument is batched along its leading axis. A batch that is not a multiple of the
    device count is padded with copies of its last row, dropped from the results again.
    """
    n_devices = _check_devices(devices)
    mapped = jax.jit(batch_map(f, n_devices))

    def run(*args):
        size = jax.tree_util.tree_leaves(args)[0].shape[0]
        pad = -size % n_devices
        if pad:
            args = jax.tree_util.tree_map(
                lambda x: jnp.concatenate([x, jnp.repeat(x[-1:], pad, axis=0)]), args
            )
        if n_devices > 1:
            args = shard_batch(args, n_devices)
        out = mapped(*args)
        return jax.tree_util.tree_map(lambda x: x[:size], out) if pad else out

    return run


def _check_devices(devices: int | None) -> int:
    available = len(jax.local_devices())
    n_devices = available if devices is None else devices
    if not 1 <= n_devices <= available:
        raise ParameterError(
            f"devices must be in [1, {available}] (the devices JAX sees); got {devices}"
        )
    return n_devices


def run_group(
    group: list[Scene],
    *,
    devices: int = 1,
    progress: bool = False,
    checkpoint_dir: str | os.PathLike | None = None,
    checkpoint_every: int = 0,
    resume: bool = False,
    indices: list[int] | None = None,
    snapshot_dirs: list[str | os.PathLike] | None = None,
) -> tuple[list, list[dict], float, float, list[dict]]:
    """Run scenes sharing one Config as one vmapped program (``driver.ChunkedRun``).

    With ``checkpoint_dir`` and ``checkpoint_every`` > 0, a sweep checkpoint of the group is
    written there at the first chunk end at or past every multiple of ``checkpoint_every``
    steps and at the group's end (the newest two are kept); with ``resume`` the group continues
    from the newest intact one there (none: from step 0). ``indices``: the members' numbers in
    the sweep, recorded in and checked against the checkpoints (default 0, 1, ...).
    ``snapshot_dirs``: one folder per member to write its snapshots to (``snapshots/`` and
    ``snapshots.xmf`` there; module doc), None: none.

    Returns (final states, histories, compile seconds, run seconds), one entry per member, and
    the capacity raises (``member``: the index in ``group`` of the state that needed it).
    """
    return _run_group(
        group,
        devices=devices,
        progress=progress,
        checkpoint_dir=checkpoint_dir,
        checkpoint_every=checkpoint_every,
        resume=resume,
        indices=indices,
        snapshot_dirs=snapshot_dirs,
    )[:5]


def _run_group(
    group,
    *,
    devices,
    progress,
    checkpoint_dir,
    checkpoint_every,
    resume,
    indices,
    snapshot_dirs=None,
) -> tuple[list, list[dict], float, float, list[dict], int | None]:
    """``run_group``'s results and the chunk its checkpoint had done (None: from step 0)."""
    if checkpoint_dir is None and (checkpoint_every or resume):
        raise ValueError("checkpoint_every and resume need a checkpoint_dir")
    n_members = len(group)
    indices = list(range(n_members)) if indices is None else list(indices)
    n_chunks, length, _ = chunk_plan(max(s.n_steps for s in group), 0)
    identity = {"scene": group[0].name, "indices": indices, "members": [s.values for s in group]}
    start = None
    if resume:
        start = _find_checkpoint(Path(checkpoint_dir), identity, length)
    raises = [] if start is None else list(start["capacity_raises"])
    for raised in raises:
        group = [with_capacity(m, raised["parameter"], raised["to"]) for m in group]
    states = [s.state for s in group] if start is None else start["states"]
    if start is not None and not _running(states, group, start["chunk"], n_chunks):
        return states, start["histories"], 0.0, 0.0, raises, start["chunk"]
    dirs = None if snapshot_dirs is None else [Path(d) for d in snapshot_dirs]
    # a member's snapshot cadence in chunks (0: none), as simulate's for its chunks
    cadence = [
        max(1, math.ceil(m.n_steps / length) // m.values["snapshots"])
        if dirs is not None and m.values.get("snapshots", 0)
        else 0
        for m in group
    ]
    if start is None:
        written = [
            [_snapshot(dirs[i], 0, m.state, m)] if cadence[i] else [] for i, m in enumerate(group)
        ]
    else:
        written = [
            _snapshots_so_far(dirs[i], start, i) if cadence[i] else [] for i in range(n_members)
        ]
    padded = group + [group[-1]] * (-n_members % devices)
    states = states + [states[-1]] * (len(padded) - n_members)
    state = _stack(states)
    params = _stack([s.params for s in padded])
    first = np.asarray([int(s.state.step) for s in padded])
    stop = jnp.asarray(first + np.asarray([s.n_steps for s in padded]), dtype=jnp.int32)
    if devices > 1:
        state, params, stop = shard_batch((state, params, stop), devices)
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
        history=None if start is None else start["histories"],
        raises=raises,
    )
    final = state
    limit = np.asarray(stop).reshape(-1)[:n_members]
    live = _live(state, limit)
    for chunk, last in run.chunks(state, 0 if start is None else start["chunk"], n_chunks):
        final = last
        now = _live(last, limit)
        for i in range(n_members):  # ended or failed in this chunk, or at its cadence
            if cadence[i] and live[i] and (not now[i] or (chunk + 1) % cadence[i] == 0):
                member = run.members[i]
                written[i].append(_snapshot(dirs[i], len(written[i]), run.member(last, i), member))
                write_snapshot_index(dirs[i], written[i], member.config.precision)
        live = now
        end = chunk == n_chunks - 1 or not run.running(last)
        if checkpoint_every and (end or checkpoint_due(chunk, length, checkpoint_every)):
            meta = {**identity, "chunk": chunk + 1, "chunk_length": length, "devices": devices}
            meta["capacity_raises"] = run.raises
            meta["snapshots"] = [[[t, n] for _, t, n in taken] for taken in written]
            histories = [run.history(i) for i in range(n_members)]
            _write_checkpoint(Path(checkpoint_dir), meta, final, histories)
    finals = [run.member(final, i) for i in range(n_members)]
    histories = [run.history(i) for i in range(n_members)]
    chunk = None if start is None else start["chunk"]
    return finals, histories, run.compile_s, run.run_s, run.raises, chunk


def _live(state, limit: np.ndarray) -> np.ndarray:
    """Per member of the stacked ``state``: healthy and short of its stop step ``limit``."""
    n = len(limit)
    status = np.asarray(state.status).reshape(-1)[:n]
    return (status == 0) & (np.asarray(state.step).reshape(-1)[:n] < limit)


def _snapshots_so_far(directory: Path, checkpoint: dict, i: int) -> list[tuple[Path, float, int]]:
    """(path, time, particles) of the snapshots member ``i`` of ``checkpoint`` had written to
    ``directory/snapshots``: as the checkpoint records them, or for a checkpoint that does not
    (written before it did), the files there up to the checkpoint's step."""
    folder = directory / "snapshots"
    if "snapshots" in checkpoint:
        return [
            (folder / f"snap_{k:06d}.h5", float(t), int(n))
            for k, (t, n) in enumerate(checkpoint["snapshots"][i])
        ]
    taken, step = [], int(checkpoint["states"][i].step)
    for path in sorted(folder.glob("snap_*.h5")):
        with h5py.File(path, "r") as f:
            if int(f.attrs["step"]) > step or path.name != f"snap_{len(taken):06d}.h5":
                break
            taken.append((path, float(f.attrs["time"]), len(f["kind"])))
    return taken


def _running(states: list[State], group: list[Scene], chunk: int, n_chunks: int) -> bool:
    """Whether chunks are left and a member of ``states`` is healthy short of its end."""
    return chunk < n_chunks and any(
        int(s.status) == 0 and int(s.step) < int(m.state.step) + m.n_steps
        for s, m in zip(states, group, strict=True)
    )


def sweep(
    scene: str,
    vary: dict[str, list],
    fixed: dict | None = None,
    *,
    devices: int | None = None,
    progress: bool = False,
    out_dir: str | os.PathLike | None = None,
    checkpoint_every: int = 0,
    resume: bool = False,
) -> SweepResult:
    """Run the sweep; ``devices`` = number of local devices to shard over (default: all).

    ``checkpoint_every`` (steps, 0: off) writes sweep checkpoints to
    ``out_dir/checkpoints/group_<g>`` (``process_<p>/group_<g>`` when several processes run
    the sweep); ``resume`` continues every group from its newest intact checkpoint there (a
    group with none starts from step 0). With ``out_dir`` each member writes its snapshots to
    ``out_dir/members/<i:03d>`` (``snapshots/``, ``snapshots.xmf``; module doc), each process
    those of its own members. Writes nothing else: ``jaxsph sweep`` writes the results.

    Under ``jax.distributed`` with P processes, member ``i`` runs on process ``i % P``; every
    process returns the whole result.

    Raises:
        ParameterError: for bad input, a resume with no sweep checkpoint in
            ``out_dir/checkpoints``, or a checkpoint of another sweep (scene, members, their
            parameters or their order) or another process count.
    """
    if not (isinstance(checkpoint_every, int) and checkpoint_every >= 0):
        raise ParameterError(
            f"checkpoint_every must be an integer >= 0 (0: off); got {checkpoint_every!r}"
        )
    if out_dir is None and (checkpoint_every or resume):
        raise ParameterError("checkpoint_every and resume need an out_dir")
    built = members(scene, vary, fixed)
    n_devices = _check_devices(devices)
    rank, size = jax.process_index(), jax.process_count()
    folder = None
    if out_dir is not None:
        folder = Path(out_dir) / "checkpoints"
        if size > 1:
            folder = folder / f"process_{rank}"
    if resume:
        _check_resumable(Path(out_dir), folder)
    groups: dict = {}
    for index in range(rank, len(built), size):
        groups.setdefault(built[index].config, []).append(index)
    rows: dict[int, dict] = {}
    member_histories: dict[int, dict] = {}
    compile_s = run_s = 0.0
    capacity_raises, resumed = [], []
    for g, indices in enumerate(groups.values()):
        group = [built[i] for i in indices]
        finals, histories, c, r, raised, chunk = _run_group(
            group,
            devices=n_devices,
            progress=progress and rank == 0,
            checkpoint_dir=None if folder is None else folder / f"group_{g:03d}",
            checkpoint_every=checkpoint_every,
            resume=resume,
            indices=indices,
            snapshot_dirs=None
            if out_dir is None
            else [Path(out_dir) / "members" / f"{i:03d}" for i in indices],
        )
        compile_s, run_s = compile_s + c, run_s + r
        capacity_raises += [{**record, "member": indices[record["member"]]} for record in raised]
        if chunk is not None:
            resumed.append({"members": indices, "chunk": chunk})
        for i, member, final, history in zip(indices, group, finals, histories, strict=True):
            rows[i], member_histories[i] = _row(member, list(vary), final, history), history
    if size > 1:
        rows, member_histories, compile_s, run_s, capacity_raises, resumed = _gather(
            rows, member_histories, compile_s, run_s, capacity_raises, resumed
        )
    shared = {k: v for k, v in built[0].values.items() if k not in vary}
    return SweepResult(
        [rows[i] for i in range(len(built))],
        list(vary),
        shared,
        len({m.config for m in built}),
        compile_s,
        run_s,
        n_devices * size,
        [member_histories[i] for i in range(len(built))],
        sorted(capacity_raises, key=lambda record: (record["member"], record["step"])),
        size,
        resumed,
    )


def _write_checkpoint(directory: Path, meta: dict, state, histories: list[dict]) -> Path:
    """Write ``directory/sweep_<chunk:06d>.h5`` atomically (the members' rows of the stacked
    ``state``, their histories and ``meta``, with the SHA-256 of ``checkpoint.py``) and keep
    the ``KEEP`` newest; files of later chunks are removed (not of this sweep's path)."""
    directory.mkdir(parents=True, exist_ok=True)
    n_members = len(histories)
    arrays = {
        f.name: np.asarray(getattr(state, f.name))[:n_members] for f in dataclasses.fields(State)
    }
    series = {
        f"{i:03d}/{key}": np.asarray(value)
        for i, history in enumerate(histories)
        for key, value in history.items()
    }
    text = json.dumps(_jsonable({"format": FORMAT, **meta}), sort_keys=True, allow_nan=False)
    path = directory / f"sweep_{meta['chunk']:06d}.h5"
    write_verified(path, arrays, series, text)
    prune(_newest_first(directory), meta["chunk"])
    return path


def read_checkpoint(path: str | os.PathLike) -> dict:
    """Read and verify a sweep checkpoint: its meta (scene, members' indices and parameters,
    chunks done, chunk length, capacity raises), the members' ``states`` and ``histories``.

    Raises:
        CheckpointError: if the file is unreadable, corrupt (checksum) or not a sweep
            checkpoint.
    """
    name = os.fspath(path)
    try:
        with h5py.File(path, "r") as f:
            arrays = {key: np.asarray(f["state"][key][()]) for key in f["state"]}
            series = {
                f"{m}/{key}": np.asarray(f["history"][m][key][()])
                for m in f["history"]
                for key in f["history"][m]
            }
            text, stored = str(f.attrs["meta"]), str(f.attrs["sha256"])
    except Exception as e:  # h5py raises OSError, KeyError, ValueError... on damaged files
        raise CheckpointError(f"cannot read checkpoint {name!r} (truncated or corrupt): {e}") from e
    if _digest(arrays, series, text) != stored:
        raise CheckpointError(f"checkpoint {name!r} is corrupt: SHA-256 checksum mismatch")
    info = json.loads(text)
    if info.get("format") == FORMAT and "divergence_residual" not in arrays:
        arrays = with_zero_residual(name, arrays)
    if info.get("format") != FORMAT or set(arrays) != {f.name for f in dataclasses.fields(State)}:
        raise CheckpointError(f"{name!r} is not a {FORMAT} file")
    n_members = len(info["indices"])
    info["states"] = [
        State(**{key: jnp.asarray(value[i]) for key, value in arrays.items()})
        for i in range(n_members)
    ]
    info["histories"] = [{} for _ in range(n_members)]
    for key, value in series.items():
        member, name = key.split("/", 1)
        info["histories"][int(member)][name] = value
    return info


def _find_checkpoint(directory: Path, identity: dict, length: int) -> dict | None:
    """The newest intact sweep checkpoint in ``directory`` (corrupt ones skipped with a
    ``CheckpointWarning``), refused with a ``ParameterError`` if it is of another sweep."""
    found = _newest_first(directory)
    for _, path in found:
        try:
            checkpoint = read_checkpoint(path)
        except CheckpointError as e:
            warnings.warn(f"{e}; skipping it", CheckpointWarning, stacklevel=3)
            continue
        _check_matches(path, checkpoint, identity, length)
        return checkpoint
    if found:
        warnings.warn(
            f"no usable checkpoint in {os.fspath(directory)!r}; members "
            f"{', '.join(map(str, identity['indices']))} start from step 0",
            CheckpointWarning,
            stacklevel=3,
        )
    return None


def _check_matches(path: Path, checkpoint: dict, identity: dict, length: int) -> None:
    advice = (
        "resume with the same scene, --vary and --set values (and process count), or start "
        "the sweep in another folder"
    )
    where = f"checkpoint {os.fspath(path)!r} is of another sweep"
    if checkpoint["scene"] != identity["scene"]:
        raise ParameterError(
            f"{where} (scene '{checkpoint['scene']}', not '{identity['scene']}'); {advice}"
        )
    if checkpoint["indices"] != identity["indices"]:
        raise ParameterError(
            f"{where} (members {checkpoint['indices']} there, {identity['indices']} here); {advice}"
        )
    current = json.loads(json.dumps(_jsonable(identity["members"])))
    for index, there, here in zip(identity["indices"], checkpoint["members"], current, strict=True):
        differ = sorted(k for k in there.keys() | here.keys() if there.get(k) != here.get(k))
        if differ:
            changes = ", ".join(
                f"{k} = {there.get(k)!r} there, {here.get(k)!r} here" for k in differ
            )
            raise ParameterError(f"{where} (member {index}: {changes}); {advice}")
    if checkpoint["chunk_length"] != length:
        raise ParameterError(
            f"{where} (chunks of {checkpoint['chunk_length']} steps there, {length} here); {advice}"
        )


def _check_resumable(out: Path, folder: Path) -> None:
    """Refuse a resume that has nothing to continue: no sweep checkpoint under ``folder``."""
    if any(folder.glob("group_*/sweep_*.h5")):
        return
    if any((out / "checkpoints").glob("checkpoint_*.h5")):
        raise ParameterError(
            f"{os.fspath(out)!r} holds the checkpoints of a run (jaxsph run), not of a sweep"
        )
    raise ParameterError(
        f"no sweep checkpoint to resume from in {os.fspath(folder)!r}; start the sweep without "
        "--resume (with --checkpoint-every N to make it resumable)"
    )


def _newest_first(directory: Path) -> list[tuple[int, Path]]:
    found = [(int(m[1]), p) for p in directory.glob("*.h5") if (m := _NAME.fullmatch(p.name))]
    return sorted(found, reverse=True)


def _gather(rows, histories, compile_s, run_s, raises, resumed):
    """Every process's rows, histories, capacity raises and resumed groups, on every process
    (``multihost_utils.process_allgather`` of their bytes; JSON and ``.npz``, no pickle); the
    largest compile and run times."""
    from jax.experimental import multihost_utils

    buffer = stdio.BytesIO()
    own = {"rows": rows, "raises": raises, "resumed": resumed, "times": [compile_s, run_s]}
    text = np.frombuffer(json.dumps(_jsonable(own)).encode(), np.uint8)
    series = {f"{i}:{k}": v for i, h in histories.items() for k, v in h.items()}
    np.savez(buffer, **{"__own__": text}, **series)
    data = np.frombuffer(buffer.getvalue(), np.uint8)
    with _stdout_to_stderr():  # gloo announces its connections on stdout
        sizes = np.asarray(multihost_utils.process_allgather(np.asarray(data.size, np.int32)))
        padded = np.zeros(int(sizes.max()), np.uint8)
        padded[: data.size] = data
        everything = np.asarray(multihost_utils.process_allgather(padded))
    rows, histories, raises, resumed, times = {}, {}, [], [], []
    for part, n in zip(everything, sizes, strict=True):
        with np.load(stdio.BytesIO(part[: int(n)].tobytes()), allow_pickle=False) as f:
            got = json.loads(f["__own__"].tobytes().decode())
            for key in f.files:
                if key != "__own__":
                    index, name = key.split(":", 1)
                    histories.setdefault(int(index), {})[name] = f[key]
        rows.update({int(i): row for i, row in got["rows"].items()})
        raises += got["raises"]
        resumed += got["resumed"]
        times.append(got["times"])
    compile_s, run_s = (max(column) for column in zip(*times, strict=True))
    return rows, histories, compile_s, run_s, raises, resumed


@contextlib.contextmanager
def _stdout_to_stderr():
    """File descriptor 1 sent to 2 (what C++ libraries print), so stdout keeps only the
    command's own report."""
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        os.dup2(2, 1)
        yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)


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
