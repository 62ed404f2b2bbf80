"""Checkpoints: full snapshots of a run that let it continue, bit for bit, after a crash.

``simulate(scene, out_dir=DIR, checkpoint_every=N)`` writes ``DIR/checkpoints/
checkpoint_<step:08d>.h5`` at chunk ends and keeps the newest two. One file holds everything
the driver needs to go on as if it had never stopped:

* ``state/<field>``: every leaf of the ``State`` at full capacity (inactive slots included),
  with its exact dtype (a file without the particle ids ``id``, ``next_id``, written before
  they were recorded, still reads: its particles get the ids 0..n-1, with a warning);
* ``history/<key>``: the per-step time series recorded so far;
* the root attribute ``meta``: JSON with the scene name, its resolved parameters, the number
  of chunks done, the chunk length, the step count of the whole run, its time step, the
  snapshot cadence (in chunks), the snapshots written so far (paths relative to DIR, time,
  particle count) and the automatic capacities the driver raised so far;
* the root attribute ``sha256``: the SHA-256 of the datasets (name, dtype, shape, bytes, in
  name order) and of ``meta``.

Files are written atomically (temporary file, fsync, ``os.replace``), so a crash leaves the
previous checkpoints intact; :func:`find_checkpoint` still checks each candidate, newest first,
and skips a truncated or corrupt one with a ``CheckpointWarning`` naming it. A checkpoint of
another scene or other parameters is refused with a ``ParameterError``: continuing from it
would not reproduce the run it claims to belong to. The one parameter that may differ is
``t_end``, past the checkpoint's time: the driver then extends (or cuts short) the run from it
with the checkpoint's time step and chunks, so up to the old end it is the run that wrote the
checkpoint.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import re
import warnings
from pathlib import Path

import h5py
import jax.numpy as jnp
import numpy as np

from jaxsph.io import _atomic_target, _jsonable
from jaxsph.scenes import ParameterError
from jaxsph.state import Kind, State

FORMAT = "jaxsph-checkpoint-1"
KEEP = 2
_NAME = re.compile(r"checkpoint_(\d+)\.h5")


class CheckpointError(ValueError):
    """A checkpoint file is unreadable, truncated or corrupt."""


class CheckpointWarning(UserWarning):
    """A checkpoint was skipped on resume, or none was usable."""


@dataclasses.dataclass(frozen=True)
class Checkpoint:
    """Everything needed to continue a run after its first ``chunk`` chunks.

    Attributes:
        scene: scene name.
        params: the scene's resolved parameter values (``Scene.values``).
        chunk: number of chunks done; the run continues with chunk index ``chunk``.
        chunk_length: steps per chunk of the run's plan.
        n_steps: steps of the whole run.
        dt: the run's time step; None in checkpoints written before it was recorded (then
            t_end / n_steps, as the scenes set it).
        snapshot_every: chunks between snapshots (0: none); None in checkpoints written
            before it was recorded (then it follows from the plan of ``n_steps``).
        state: the state after ``chunk`` chunks.
        history: per-step series of the steps done so far.
        snapshots: ``(path relative to the run folder, time, particle count)`` of each snapshot
            written so far.
        capacity_raises: the automatic capacities the driver raised so far, in order
            (``{"parameter", "from", "to", "step", "time"}``); a resumed run starts with them.
    """

    scene: str
    params: dict
    chunk: int
    chunk_length: int
    n_steps: int
    state: State
    history: dict[str, np.ndarray]
    snapshots: tuple[tuple[str, float, int], ...]
    capacity_raises: tuple[dict, ...] = ()
    dt: float | None = None
    snapshot_every: int | None = None

    @property
    def step(self) -> int:
        return int(self.state.step)


def write_checkpoint(directory: str | os.PathLike, checkpoint: Checkpoint) -> Path:
    """Write ``directory/checkpoint_<step:08d>.h5`` atomically and prune the folder.

    Pruning keeps the new file and the ``KEEP - 1`` newest ones before it. Files of later
    steps are removed too: they are not part of the run that has just reached this step (an
    earlier, longer run in the same folder, or damaged files skipped on resume).

    Returns:
        Path of the written file.
    """
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    fields = dataclasses.fields(State)
    state = {f.name: np.asarray(getattr(checkpoint.state, f.name)) for f in fields}
    history = {key: np.asarray(value) for key, value in checkpoint.history.items()}
    meta = json.dumps(
        _jsonable(
            {
                "format": FORMAT,
                "scene": checkpoint.scene,
                "params": checkpoint.params,
                "chunk": checkpoint.chunk,
                "chunk_length": checkpoint.chunk_length,
                "n_steps": checkpoint.n_steps,
                "dt": checkpoint.dt,
                "snapshot_every": checkpoint.snapshot_every,
                "snapshots": checkpoint.snapshots,
                "capacity_raises": checkpoint.capacity_raises,
            }
        ),
        sort_keys=True,
        allow_nan=False,
    )
    path = directory / f"checkpoint_{checkpoint.step:08d}.h5"
    write_verified(path, state, history, meta)
    prune(_checkpoints_newest_first(directory), checkpoint.step)
    return path


def write_verified(path: Path, state: dict, history: dict, meta: str) -> None:
    """Write ``state/<name>`` and ``history/<name>`` datasets, the ``meta`` text and their
    SHA-256 (``_digest``) to ``path`` atomically: the file layout of run and sweep checkpoints."""
    with _atomic_target(path) as tmp, h5py.File(tmp, "w") as f:
        for group, arrays in (("state", state), ("history", history)):
            g = f.create_group(group, track_order=True)
            for name, value in arrays.items():
                g.create_dataset(name, data=value)
        f.attrs["meta"] = meta
        f.attrs["sha256"] = _digest(state, history, meta)


def prune(newest_first: list[tuple[int, Path]], current: int) -> None:
    """Keep the file of ``current`` and the ``KEEP - 1`` newest before it; remove the rest and
    any file past ``current`` (``newest_first``: (step or chunk, path), newest first)."""
    older = 0
    for index, old in newest_first:
        older += index < current
        if index > current or older >= KEEP:
            old.unlink(missing_ok=True)


def read_checkpoint(path: str | os.PathLike) -> Checkpoint:
    """Read and verify a checkpoint written by :func:`write_checkpoint`.

    Raises:
        CheckpointError: if the file is unreadable, truncated or corrupt, or its checksum does
            not match its content.
    """
    name = os.fspath(path)
    try:
        with h5py.File(path, "r") as f:
            state = {key: np.asarray(f["state"][key][()]) for key in f["state"]}
            history = {key: np.asarray(f["history"][key][()]) for key in f["history"]}
            meta = str(f.attrs["meta"])
            stored = str(f.attrs["sha256"])
    except Exception as e:  # h5py raises OSError, KeyError, ValueError... on damaged files
        raise CheckpointError(f"cannot read checkpoint {name!r} (truncated or corrupt): {e}") from e
    if _digest(state, history, meta) != stored:
        raise CheckpointError(f"checkpoint {name!r} is corrupt: SHA-256 checksum mismatch")
    info = json.loads(meta)
    if info.get("format") == FORMAT and "divergence_residual" not in state:
        state = with_zero_residual(name, state)
    if info.get("format") == FORMAT and not set(_ADDED_IDS) & set(state):
        state = _with_ids(name, state)
    if info.get("format") != FORMAT or set(state) != {f.name for f in dataclasses.fields(State)}:
        raise CheckpointError(f"{name!r} is not a {FORMAT} file")
    return Checkpoint(
        scene=info["scene"],
        params=info["params"],
        chunk=info["chunk"],
        chunk_length=info["chunk_length"],
        n_steps=info["n_steps"],
        state=State(**{key: jnp.asarray(value) for key, value in state.items()}),
        history=history,
        snapshots=tuple((str(p), float(t), int(n)) for p, t, n in info["snapshots"]),
        capacity_raises=tuple(info.get("capacity_raises", ())),
        dt=info.get("dt"),
        snapshot_every=info.get("snapshot_every"),
    )


def find_checkpoint(
    directory: str | os.PathLike,
    *,
    scene: str,
    params: dict,
    defaults: dict | None = None,
) -> Checkpoint | None:
    """The newest intact checkpoint in ``directory``, checked against the run to continue.

    Truncated or corrupt files are skipped with a ``CheckpointWarning`` naming the file and the
    reason; when none is usable a ``CheckpointWarning`` says so and None is returned (the run
    starts from step 0).

    Args:
        directory: the run's ``checkpoints`` folder.
        scene: name of the scene of the run to continue.
        params: resolved parameters (``Scene.values``) of the run to continue (its ``t_end``
            may differ: a later one extends the checkpoint's run).
        defaults: the scene's parameter defaults. A parameter the checkpoint does not record
            (one added to the scene after it was written) matches at its default value.

    Raises:
        ParameterError: if the newest intact checkpoint belongs to another scene or other
            parameters, or this run's ``t_end`` is not past it.
    """
    for _, path in _checkpoints_newest_first(Path(directory)):
        try:
            checkpoint = read_checkpoint(path)
        except CheckpointError as e:
            warnings.warn(f"{e}; skipping it", CheckpointWarning, stacklevel=2)
            continue
        _check_matches(path, checkpoint, scene, params, defaults or {})
        return checkpoint
    warnings.warn(
        f"no usable checkpoint in {os.fspath(directory)!r}; starting from step 0",
        CheckpointWarning,
        stacklevel=2,
    )
    return None


def _check_matches(path, checkpoint, scene, params, defaults) -> None:
    if checkpoint.scene != scene:
        raise ParameterError(
            f"checkpoint {os.fspath(path)!r} is of scene '{checkpoint.scene}', not '{scene}'"
        )
    current = json.loads(json.dumps(_jsonable(params)))
    defaults = json.loads(json.dumps(_jsonable(defaults)))
    added_at_default = {
        k
        for k in current.keys() - checkpoint.params.keys()
        if k in defaults and current[k] == defaults[k]
    }
    keys = (current.keys() | checkpoint.params.keys()) - added_at_default - {"t_end"}
    differ = sorted(k for k in keys if current.get(k) != checkpoint.params.get(k))
    if differ:
        changes = ", ".join(
            f"{k} = {checkpoint.params.get(k)!r} there, {current.get(k)!r} here" for k in differ
        )
        raise ParameterError(
            f"checkpoint {os.fspath(path)!r} was written with other parameters ({changes}); "
            "resume with the same scene and parameters (--set values), or start a new run in "
            "another folder"
        )
    t_end, t = current.get("t_end"), float(checkpoint.state.time)
    if t_end != checkpoint.params.get("t_end") and not t_end > t * (1 + 1e-9):
        raise ParameterError(
            f"checkpoint {os.fspath(path)!r} is at t = {t:.6g}; t_end = {t_end!r} does not "
            f"reach past it: resume with a later t_end (or the run's own, "
            f"{checkpoint.params.get('t_end')!r})"
        )


_ADDED_IDS = ("id", "next_id")


def with_zero_residual(name: str, state: dict) -> dict:
    """A stored state (arrays by field name) written before ``State.divergence_residual``
    was carried, with a zero one, announced with a ``CheckpointWarning``."""
    warnings.warn(
        f"checkpoint {name!r} has no divergence residual (written before it was carried): "
        "the run goes on from zero, which changes the next steps where the feedback acts "
        "(residual_cfl > 0 and dt < residual_cfl h / U)",
        CheckpointWarning,
        stacklevel=3,
    )
    return {**state, "divergence_residual": np.zeros_like(state["pressure"])}


def _with_ids(name: str, state: dict) -> dict:
    """A state read from a checkpoint written before particles had ids: ids 0..n-1 in its slot
    order (-1 for free slots), next id n, announced with a ``CheckpointWarning``."""
    n = len(state["kind"])
    warnings.warn(
        f"checkpoint {name!r} has no particle ids (written before they were recorded): the "
        "particles get the ids 0..n-1 in its slot order",
        CheckpointWarning,
        stacklevel=3,
    )
    active = state["kind"] != Kind.INACTIVE
    ids = np.where(active, np.arange(n, dtype=np.int32), -1).astype(np.int32)
    return {**state, "id": ids, "next_id": np.asarray(n, dtype=np.int32)}


def _checkpoints_newest_first(directory: Path) -> list[tuple[int, Path]]:
    """``(step, path)`` of the ``checkpoint_<step>.h5`` files in ``directory``, newest first."""
    found = [(int(m[1]), p) for p in directory.glob("*.h5") if (m := _NAME.fullmatch(p.name))]
    return sorted(found, reverse=True)


def _digest(state: dict, history: dict, meta: str) -> str:
    sha = hashlib.sha256()
    for group, arrays in (("state", state), ("history", history)):
        for name in sorted(arrays):
            value = np.asarray(arrays[name])
            sha.update(f"{group}/{name}:{value.dtype.str}:{value.shape}".encode())
            sha.update(value.tobytes())
    sha.update(meta.encode())
    return sha.hexdigest()
