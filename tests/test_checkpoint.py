"""Checkpoint and resume: a run interrupted (or SIGKILLed) and resumed ends bit-identical to an
uninterrupted one; a resume with a later t_end extends the run, the original run unchanged up
to its end; damaged checkpoints are skipped with a warning naming them; a resume with other
parameters, or a bad ``--checkpoint-every``, is refused before anything compiles.

Every run here is the same small scene (TGV, nx = 16, t_end = 10: 493 steps in 20 chunks of 25),
so the process compiles its chunk once."""

import contextlib
import dataclasses
import io as stdio
import itertools
import json
import shutil
import signal
import subprocess
import sys
import time

import equinox as eqx
import h5py
import jax.numpy as jnp
import numpy as np
import pytest

from jaxsph import driver, io, scenes
from jaxsph.checkpoint import (
    Checkpoint,
    CheckpointWarning,
    find_checkpoint,
    read_checkpoint,
    write_checkpoint,
)
from jaxsph.cli import EXIT_BAD_INPUT, main
from jaxsph.scenes import ParameterError
from jaxsph.state import State

TGV = "taylor-green"
VALUES = {"nx": "16", "t_end": "10"}
SET = [arg for key, value in VALUES.items() for arg in ("--set", f"{key}={value}")]
EVERY = 50  # two chunks of 25 steps
INTERRUPT_AFTER = 7  # chunks; the newest checkpoint is then at step 150, the previous at 100
TIMING_KEYS = {"wall_time_s", "compile_time_s", "run_time_s"}


@pytest.fixture(scope="module")
def scene():
    return scenes.build(TGV, VALUES)


@pytest.fixture(scope="module")
def reference(scene, tmp_path_factory):
    """An uninterrupted run without checkpoints."""
    out_dir = tmp_path_factory.mktemp("reference")
    return driver.simulate(scene, out_dir=out_dir), out_dir


class Interrupted(Exception):
    """Raised by the patched chunk: the process 'died' after some chunks."""


@pytest.fixture(scope="module")
def interrupted(scene, tmp_path_factory):
    """Output folder of a checkpointed run that stopped after ``INTERRUPT_AFTER`` chunks."""
    out_dir = tmp_path_factory.mktemp("interrupted")
    compiled_chunk = driver._compiled_chunk

    def dying_chunk(*args, **kwargs):
        compiled = compiled_chunk(*args, **kwargs)
        calls = itertools.count()

        def chunk(*inputs):
            if next(calls) == INTERRUPT_AFTER:
                raise Interrupted
            return compiled(*inputs)

        return chunk

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(driver, "_compiled_chunk", dying_chunk)
        with pytest.raises(Interrupted):
            driver.simulate(scene, out_dir=out_dir, checkpoint_every=EVERY)
    return out_dir


def _copy(src, tmp_path):
    return shutil.copytree(src, tmp_path / "run")


def _assert_same_state(a: State, b: State) -> None:
    for f in dataclasses.fields(State):
        x, y = np.asarray(getattr(a, f.name)), np.asarray(getattr(b, f.name))
        assert x.dtype == y.dtype and x.shape == y.shape, f.name
        assert np.array_equal(x, y), f"State.{f.name} differs"


def _assert_same_series(a: dict, b: dict) -> None:
    assert list(a) == list(b)
    for key in a:
        assert a[key].dtype == b[key].dtype, key
        assert np.array_equal(a[key], b[key]), f"history[{key!r}] differs"


def _assert_same_output(out_dir, ref_dir) -> None:
    """history.h5, summary.json (but its timings), snapshots and their XDMF are the same."""
    _assert_same_series(
        io.read_history(out_dir / "history.h5"), io.read_history(ref_dir / "history.h5")
    )
    summary, ref = (json.loads((d / "summary.json").read_text()) for d in (out_dir, ref_dir))
    assert {k: v for k, v in summary.items() if k not in TIMING_KEYS} == {
        k: v for k, v in ref.items() if k not in TIMING_KEYS
    }
    snaps = sorted(p.name for p in (out_dir / "snapshots").glob("*.h5"))
    assert snaps == sorted(p.name for p in (ref_dir / "snapshots").glob("*.h5"))
    for name in snaps:
        fields, attrs = io.read_snapshot(out_dir / "snapshots" / name)
        ref_fields, ref_attrs = io.read_snapshot(ref_dir / "snapshots" / name)
        assert attrs == ref_attrs
        _assert_same_series(fields, ref_fields)
    assert (out_dir / "snapshots.xmf").read_text() == (ref_dir / "snapshots.xmf").read_text()


def _assert_same_run(result, reference) -> None:
    ref = reference[0]
    _assert_same_state(result.final, ref.final)
    _assert_same_series(result.history, ref.history)


def _checkpoint_path(out_dir, step):
    return out_dir / "checkpoints" / f"checkpoint_{step:08d}.h5"


def test_checkpoint_due_rounds_up_to_chunk_ends():
    def due_ends(length, every, n_chunks):
        return [
            (c + 1) * length for c in range(n_chunks) if driver.checkpoint_due(c, length, every)
        ]

    assert due_ends(25, 50, 8) == [50, 100, 150, 200]
    assert due_ends(25, 60, 20) == [75, 125, 200, 250, 300, 375, 425, 500]  # first end >= k 60
    assert due_ends(25, 10, 4) == [25, 50, 75, 100]  # every < chunk length: every chunk
    assert due_ends(25, 0, 4) == []


def test_round_trip_keeps_every_leaf_dtype_and_bookkeeping(tmp_path):
    scene = scenes.build(TGV, {"nx": 16, "precision": "float32"})
    history = {
        "time": np.linspace(0.0, 1.0, 5),
        "n_fluid": np.arange(5, dtype=np.int32),
        "energy": np.ones(5, dtype=np.float32),
    }
    snapshots = (("snapshots/snap_000000.h5", 0.0, 256), ("snapshots/snap_000001.h5", 0.5, 256))
    for step in (10, 20, 30):
        state = eqx.tree_at(lambda s: s.step, scene.state, jnp.asarray(step, dtype=jnp.int32))
        written = Checkpoint(
            scene=TGV,
            params=scene.values,
            chunk=step // 10,
            chunk_length=10,
            n_steps=40,
            state=state,
            history=history,
            snapshots=snapshots,
        )
        path = write_checkpoint(tmp_path, written)
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "checkpoint_00000020.h5",
        "checkpoint_00000030.h5",
    ]  # the newest two, no temporary file
    read = read_checkpoint(path)
    _assert_same_state(read.state, state)
    assert np.asarray(read.state.position).dtype == np.float32
    assert np.asarray(read.state.kind).shape == (scene.config.capacity,)
    _assert_same_series(read.history, history)
    assert (read.scene, read.chunk, read.chunk_length, read.n_steps) == (TGV, 3, 10, 40)
    assert read.params == json.loads(json.dumps(scene.values))
    assert read.snapshots == snapshots

    # a new run in the same folder: its first checkpoint drops those of later steps
    restart = dataclasses.replace(written, chunk=1, state=scene.state)
    write_checkpoint(tmp_path, restart)
    assert [p.name for p in tmp_path.iterdir()] == ["checkpoint_00000000.h5"]


def test_resume_after_interrupt_is_bit_identical(scene, reference, interrupted, tmp_path):
    assert sorted(p.name for p in (interrupted / "checkpoints").iterdir()) == [
        "checkpoint_00000100.h5",
        "checkpoint_00000150.h5",
    ]
    assert not (interrupted / "summary.json").exists()
    out_dir = _copy(interrupted, tmp_path)
    result = driver.simulate(scene, out_dir=out_dir, checkpoint_every=EVERY, resume=True)
    assert result.resumed_from_step == 150
    _assert_same_run(result, reference)
    _assert_same_output(out_dir, reference[1])
    final = read_checkpoint(_checkpoint_path(out_dir, scene.n_steps))
    _assert_same_state(final.state, reference[0].final)
    _assert_same_series(final.history, reference[0].history)


def test_resume_with_a_later_t_end_extends_the_run(scene, reference, interrupted, tmp_path):
    """The interrupted run (checkpoint at step 150 of 493, dt = 10 / 493) resumed with t_end 12
    goes on with its time step and chunks of 25 steps to step 592 (t = 12.008): up to step 493
    it is the reference run bit for bit. Resumed again with t_end 12 it has nothing left to
    run. A t_end before the checkpoint's time is refused, naming t_end."""
    out_dir = _copy(interrupted, tmp_path)
    longer = scenes.build(TGV, {**VALUES, "t_end": "12"})
    compiled = driver.compile_count
    message = r"t_end 10.0 -> 12.0: the run goes on from step 150 to step 592 \(t = 12.008"
    with pytest.warns(CheckpointWarning, match=message):
        result = driver.simulate(longer, out_dir=out_dir, checkpoint_every=EVERY, resume=True)
    assert driver.compile_count == compiled  # the same compiled chunk
    assert result.resumed_from_step == 150 and result.scene.n_steps == 592
    assert float(result.scene.params.dt) == float(scene.params.dt)
    assert int(result.final.step) == 592
    assert float(result.final.time) == pytest.approx(592 * 10 / 493, rel=1e-12)
    history = result.history
    _assert_same_series({k: v[: scene.n_steps] for k, v in history.items()}, reference[0].history)
    assert len(history["time"]) == 592 and np.all(np.diff(history["time"]) > 0)
    summary = json.loads((out_dir / "summary.json").read_text())
    assert summary["params"]["t_end"] == 12.0 and summary["steps"] == 592
    # the metrics are those of the new end
    assert summary["metrics"] == result.summary["metrics"] != reference[0].summary["metrics"]
    final = read_checkpoint(_checkpoint_path(out_dir, 592))
    assert (final.params["t_end"], final.chunk_length, final.dt) == (12.0, 25, 10 / 493)
    again = driver.simulate(longer, out_dir=out_dir, resume=True)
    assert again.resumed_from_step == 592
    _assert_same_state(again.final, result.final)

    shorter = scenes.build(TGV, {**VALUES, "t_end": "2"})
    with pytest.raises(ParameterError, match=r"t = 3.04.*; t_end = 2.0 does not reach past it"):
        driver.simulate(shorter, out_dir=_copy(interrupted, tmp_path / "short"), resume=True)


def _truncate(path):
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


def _flip_bytes_in(dataset_name):
    """Damage: invert 8 bytes in the middle of a dataset's stored data (the middle of the
    file itself may be HDF5 slack space, where a flip changes no content)."""

    def flip(path):
        with h5py.File(path, "r") as f:
            dataset = f[dataset_name].id
            at = dataset.get_offset() + dataset.get_storage_size() // 2
        data = bytearray(path.read_bytes())
        data[at : at + 8] = bytes(b ^ 0xFF for b in data[at : at + 8])
        path.write_bytes(bytes(data))

    return flip


def _overwrite_header(path):
    data = bytearray(path.read_bytes())
    data[:8] = b"garbage!"
    path.write_bytes(bytes(data))


DAMAGE = {
    "truncated": (_truncate, "truncated or corrupt"),
    "flipped-state-bytes": (_flip_bytes_in("state/position"), "checksum mismatch"),
    "overwritten-header": (_overwrite_header, "truncated or corrupt"),
}


@pytest.mark.parametrize("damage", list(DAMAGE), ids=list(DAMAGE))
def test_damaged_newest_checkpoint_falls_back_to_previous(
    damage, scene, reference, interrupted, tmp_path
):
    damage_fn, reason = DAMAGE[damage]
    out_dir = _copy(interrupted, tmp_path)
    damage_fn(_checkpoint_path(out_dir, 150))
    with pytest.warns(CheckpointWarning, match=rf"checkpoint_00000150\.h5.*{reason}") as caught:
        result = driver.simulate(scene, out_dir=out_dir, checkpoint_every=EVERY, resume=True)
    assert len(caught) == 1
    assert result.resumed_from_step == 100
    _assert_same_run(result, reference)
    _assert_same_output(out_dir, reference[1])


def test_no_usable_checkpoint_starts_from_step_0(scene, reference, interrupted, tmp_path):
    out_dir = _copy(interrupted, tmp_path)
    _truncate(_checkpoint_path(out_dir, 150))
    _flip_bytes_in("history/time")(_checkpoint_path(out_dir, 100))
    with pytest.warns(CheckpointWarning) as caught:
        result = driver.simulate(scene, out_dir=out_dir, resume=True)
    messages = [str(w.message) for w in caught]
    assert len(messages) == 3
    assert "checkpoint_00000150.h5" in messages[0] and "truncated" in messages[0]
    assert "checkpoint_00000100.h5" in messages[1] and "checksum" in messages[1]
    assert "no usable checkpoint" in messages[2] and "starting from step 0" in messages[2]
    assert result.resumed_from_step is None
    _assert_same_run(result, reference)
    _assert_same_output(out_dir, reference[1])


def _run(argv):
    out, err = stdio.StringIO(), stdio.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(argv)
    return rc, out.getvalue(), err.getvalue()


@pytest.mark.integration
def test_killed_cli_run_resumes_bit_identical(scene, reference, tmp_path):
    out_dir = tmp_path / "killed"
    argv = ["run", TGV, *SET, "--checkpoint-every", str(EVERY), "--quiet"]
    command = [sys.executable, "-m", "jaxsph.cli", *argv, "--out", str(out_dir)]
    proc = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 120
        while not any((out_dir / "checkpoints").glob("checkpoint_*.h5")):
            if proc.poll() is not None:
                pytest.fail(f"the run ended before its first checkpoint: {proc.stderr.read()}")
            if time.monotonic() > deadline:
                pytest.fail("no checkpoint within 120 s")
            time.sleep(0.005)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        proc.kill()
        proc.wait()
        proc.stderr.close()
    assert proc.returncode == -signal.SIGKILL
    assert not (out_dir / "summary.json").exists(), "the run finished before it was killed"

    rc, out, err = _run([*argv, "--resume", str(out_dir)])
    assert rc == 0, err
    assert err == ""
    report = json.loads(out)
    assert report["out"] == str(out_dir) and report["status"] == "ok"
    assert 0 < report["resumed_from_step"] < scene.n_steps
    final = read_checkpoint(_checkpoint_path(out_dir, scene.n_steps))
    _assert_same_state(final.state, reference[0].final)
    _assert_same_series(final.history, reference[0].history)
    _assert_same_output(out_dir, reference[1])


@pytest.mark.parametrize("value", ["-1", "abc", "2.5"])
def test_bad_checkpoint_every_exits_2_naming_the_option(value, tmp_path):
    out_dir = tmp_path / "out"
    compiled = driver.compile_count
    rc, out, err = _run(["run", TGV, *SET, "--checkpoint-every", value, "--out", str(out_dir)])
    assert rc == EXIT_BAD_INPUT
    assert out == ""
    assert err.count("\n") == 1 and "Traceback" not in err
    assert err.startswith("jaxsph: error: --checkpoint-every must be an integer >= 0")
    assert repr(value) in err
    assert driver.compile_count == compiled
    assert not out_dir.exists()


def test_resume_with_other_parameters_or_folder_is_refused(interrupted, tmp_path):
    out_dir = _copy(interrupted, tmp_path)
    before = sorted(p.name for p in out_dir.rglob("*"))
    compiled = driver.compile_count
    rc, out, err = _run(["run", TGV, *SET, "--set", "re=200", "--resume", str(out_dir)])
    assert rc == EXIT_BAD_INPUT and out == ""
    assert err.count("\n") == 1
    assert "checkpoint_00000150.h5" in err
    assert "re = 100.0 there, 200.0 here" in err
    assert driver.compile_count == compiled
    assert sorted(p.name for p in out_dir.rglob("*")) == before  # nothing written

    other = tmp_path / "other"
    rc, _, err = _run(["run", TGV, *SET, "--resume", str(out_dir), "--out", str(other)])
    assert rc == EXIT_BAD_INPUT
    assert "--out" in err and "--resume" in err and "different folders" in err
    assert not other.exists()

    with pytest.raises(ParameterError, match="of scene 'taylor-green', not 'poiseuille'"):
        find_checkpoint(out_dir / "checkpoints", scene="poiseuille", params={})


def test_a_parameter_added_since_the_checkpoint_matches_only_at_its_default(scene, interrupted):
    """A checkpoint written before the scene had a parameter resumes while that parameter is
    at its default (the run it continues had the same physics); any other value is refused."""
    folder = interrupted / "checkpoints"
    newer = {**scene.values, "new_option": 1.5}
    found = find_checkpoint(folder, scene=TGV, params=newer, defaults={"new_option": 1.5})
    assert found is not None and found.step > 0
    with pytest.raises(ParameterError, match="new_option = None there, 2.0 here"):
        find_checkpoint(
            folder,
            scene=TGV,
            params={**newer, "new_option": 2.0},
            defaults={"new_option": 1.5},
        )
    with pytest.raises(ParameterError, match="new_option = None there, 1.5 here"):
        find_checkpoint(folder, scene=TGV, params=newer)  # no defaults: a difference


def test_a_checkpoint_without_the_divergence_residual_resumes_from_zero_with_a_warning(tmp_path):
    """Files written before the step carried the divergence a projection leaves have no
    state/divergence_residual: they read with a zero one and say so."""
    from jaxsph.checkpoint import _digest

    scene = scenes.build("taylor-green", {"nx": 8, "t_end": 0.01})
    ck = Checkpoint(
        scene=scene.name,
        params=scene.values,
        chunk=1,
        chunk_length=5,
        n_steps=10,
        state=eqx.tree_at(lambda s: s.divergence_residual, scene.state, jnp.ones(64)),
        history={"time": np.zeros(5)},
        snapshots=(),
        dt=float(scene.params.dt),
        snapshot_every=0,
    )
    path = write_checkpoint(tmp_path, ck)
    assert np.asarray(read_checkpoint(path).state.divergence_residual).tolist() == [1] * 64
    with h5py.File(path, "r+") as f:
        del f["state/divergence_residual"]
        state = {k: f["state"][k][()] for k in f["state"]}
        history = {k: f["history"][k][()] for k in f["history"]}
        f.attrs["sha256"] = _digest(state, history, str(f.attrs["meta"]))
    with pytest.warns(CheckpointWarning, match="no divergence residual"):
        old = read_checkpoint(path)
    assert not np.asarray(old.state.divergence_residual).any()
    np.testing.assert_array_equal(np.asarray(old.state.velocity), np.asarray(scene.state.velocity))
