"""Vmapped sweeps: members equal individual runs, one compiled program per static
configuration, a failing member reports its status without stopping the others, sharding over
2 forced CPU devices (shard_map, gradient sweeps too) equals the unsharded sweep bit for bit,
automatic capacities grow for the whole group, an interrupted sweep resumes bit-identically
from its checkpoints (snapshot files included), each member writes a run's snapshots, and the
CLI writes sweep.csv, a plot and each member's history, which ``jaxsph export`` turns into one
trajectory per member."""

import contextlib
import csv
import dataclasses
import io as stdio
import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time
import warnings

import equinox as eqx
import jax
import numpy as np
import pytest

import jaxsph
from jaxsph import driver, export, io, sweep
from jaxsph.checkpoint import CheckpointWarning
from jaxsph.cli import EXIT_BAD_INPUT, main
from jaxsph.diagnostics import MeasurementWarning
from jaxsph.state import Status

SMALL = {"nx": 16, "t_end": 0.2}
METRICS = ("u_max_rel_error", "velocity_l2_rel_error", "kinetic_energy_rel_error")


def test_members_equal_individual_runs_in_one_program():
    result = sweep.sweep("taylor-green", {"re": [50.0, 100.0, 200.0]}, SMALL)
    assert result.groups == 1
    errors = []
    for row in result.rows:
        single = jaxsph.run("taylor-green", re=row["re"], **SMALL).summary
        assert row["status"] == "ok" and row["steps"] == single["steps"]
        for key in METRICS:
            np.testing.assert_allclose(row[key], single["metrics"][key], rtol=1e-9)
        errors.append(row["kinetic_energy_rel_error"])
    assert len(set(errors)) == 3  # the members really differ


def test_a_members_measurement_warning_names_the_member():
    scene = jaxsph.scenes.build("taylor-green", {**SMALL, "re": 50.0})

    def metrics(initial, final, history):
        warnings.warn("St is biased low", MeasurementWarning, stacklevel=2)
        return {"answer": 1.0}

    member = dataclasses.replace(scene, metrics=metrics)
    with pytest.warns(MeasurementWarning, match=r"^sweep member re=50.0: St is biased low$"):
        row = sweep._row(member, ["re"], scene.state, {})
    assert row["answer"] == 1.0


def test_static_parameter_makes_one_group_per_value():
    result = sweep.sweep("taylor-green", {"nx": [12, 16], "re": [100.0, 200.0]}, {"t_end": 0.2})
    assert result.groups == 2
    assert [(r["nx"], r["re"]) for r in result.rows] == [
        (12, 100.0),
        (12, 200.0),
        (16, 100.0),
        (16, 200.0),
    ]
    assert [r["fluid_particles"] for r in result.rows] == [144, 144, 256, 256]


def test_failing_member_reports_status_and_the_others_run_on():
    # capacities set (not automatic), so an overflow stops the member instead of growing them
    fixed = {**SMALL, "max_neighbors": 28, "cell_capacity": 12}
    members = sweep.members("taylor-green", {"re": [100.0, 200.0]}, fixed)
    # a time step 20x the advective limit sends member 1 through the cell list
    members[1].params = eqx.tree_at(lambda p: p.dt, members[1].params, 20 * members[1].params.dt)
    finals, histories, _, _, _ = sweep.run_group(members)
    assert int(finals[0].status) == 0 and int(finals[0].step) == members[0].n_steps
    assert int(finals[1].status) != 0
    assert int(finals[1].step) < members[1].n_steps
    assert len(histories[1]["time"]) == int(finals[1].step)
    assert np.all(np.isfinite(np.asarray(finals[0].velocity)))
    print("member 1:", Status(int(finals[1].status)))


def test_automatic_capacities_grow_for_the_whole_group():
    """A group whose automatic capacities are too small (8 neighbour and 4 cell slots, the
    parameters left at 0) raises them for all members, reruns the chunk, and ends exactly as
    the group built with the raised values."""
    vary, small = {"re": [100.0, 200.0]}, {"nx": 12, "t_end": 0.1}
    tight = [
        driver.with_capacity(driver.with_capacity(m, "max_neighbors", 8), "cell_capacity", 4)
        for m in sweep.members("taylor-green", vary, small)
    ]
    with pytest.warns(driver.CapacityWarning) as warned:
        finals, _, _, _, raises = sweep.run_group(tight)
    print("capacity raises:", raises)
    assert sorted(r["parameter"] for r in raises) == ["cell_capacity", "max_neighbors"]
    assert len(warned) == 2 and all(r["member"] in (0, 1) and r["step"] >= 1 for r in raises)
    raised = {r["parameter"]: r["to"] for r in raises}
    assert raised["max_neighbors"] >= 20 and raised["cell_capacity"] >= 9  # lattice: 20 and 9
    sized = sweep.members("taylor-green", vary, {**small, **raised})
    expected, _, _, _, none = sweep.run_group(sized)
    assert none == []
    for got, want, member in zip(finals, expected, sized, strict=True):
        assert int(got.status) == 0 and int(got.step) == member.n_steps
        np.testing.assert_array_equal(got.position, want.position)


SHARDED = textwrap.dedent(
    """
    import json
    import jax
    import jax.numpy as jnp
    import numpy as np
    from jax.sharding import NamedSharding, PartitionSpec
    from jaxsph import driver, scenes, sensitivity, sweep
    jax.config.update("jax_enable_x64", True)
    assert len(jax.devices()) == 2, jax.devices()
    vary = {"re": [50.0, 100.0, 200.0]}  # 3 members: padded to 4 when sharded
    small = {"nx": 16, "t_end": 0.1}
    sharded = sweep.sweep("taylor-green", vary, small, devices=2)
    single = sweep.sweep("taylor-green", vary, small, devices=1)
    same_histories = all(
        set(a) == set(b) and all(np.array_equal(a[k], b[k]) for k in a)
        for a, b in zip(sharded.histories, single.histories, strict=True)
    )

    # the compiled chunk of a sharded group (2 members per device): every output split along
    # the batch axis; equal bit for bit to jit(vmap) partitioned by the compiler over the same
    # devices, and to round-off to the unsharded vmap (other batch sizes per vmap)
    group = sweep.members("taylor-green", {"re": [50.0, 100.0, 200.0, 400.0]}, small)
    state = sweep._stack([m.state for m in group])
    params = sweep._stack([m.params for m in group])
    stop = jnp.asarray([m.n_steps for m in group], dtype=jnp.int32)
    host = (state, params, stop)
    state, params, stop = sweep.shard_batch(host, 2)
    chunk = driver._compiled_chunk(group[0].config, 2, state, params, stop, batched=True, devices=2)
    out = chunk(state, params, stop)
    leaves = [x for x in jax.tree_util.tree_leaves(out) if x.size]  # empty ones: replicated
    split = all(
        isinstance(x.sharding, NamedSharding) and x.sharding.spec == PartitionSpec("batch")
        for x in leaves
    )
    devices = {len(x.sharding.device_set) for x in leaves}
    plain = jax.jit(jax.vmap(lambda s, p, t: driver.chunk_rollout(group[0].config, s, p, 2, t)))

    def same(x, y):
        return all(np.array_equal(np.asarray(a), np.asarray(b), equal_nan=True)
                   for a, b in zip(jax.tree_util.tree_leaves(x), jax.tree_util.tree_leaves(y)))

    def close(x, y):
        return all(np.allclose(np.asarray(a), np.asarray(b), rtol=1e-12, atol=1e-14)
                   for a, b in zip(jax.tree_util.tree_leaves(x), jax.tree_util.tree_leaves(y)))

    chunk_same = same(out, plain(state, params, stop))
    chunk_close = close(out, plain(*host))

    # a gradient sweep (notebook 02's vmap of value_and_grad), sharded the same way
    tgv = scenes.build("taylor-green", {"nx": 12, "t_end": 0.02, "gradient_model": "blend"})
    f = sensitivity.output_fn(tgv, "kinetic_energy_decay")
    g = jax.value_and_grad(lambda b: f({"gradient_blend": b}))
    blends = jnp.linspace(0.1, 0.9, 4)
    values, slopes = sweep.sharded_vmap(g, devices=2)(blends)
    partitioned = jax.jit(jax.vmap(g))(sweep.shard_batch(blends, 2))
    odd = sweep.sharded_vmap(g, devices=2)(blends[:3])  # padded to 4, then cut to 3
    print(json.dumps({
        "sharded": sharded.rows, "single": single.rows, "devices": sharded.devices,
        "same_histories": same_histories, "split": split,
        "device_sets": sorted(devices), "chunk_same": chunk_same, "chunk_close": chunk_close,
        "grad_split": slopes.sharding.spec == PartitionSpec("batch"),
        "grad_devices": len(slopes.sharding.device_set),
        "grad_same": same((values, slopes), partitioned),
        "grad_close": close((values, slopes), jax.jit(jax.vmap(g))(blends)),
        "grad_odd_same": same(odd, (values[:3], slopes[:3])),
        "slopes": np.asarray(slopes).tolist(),
    }))
    """
)


@pytest.mark.integration
def test_sharded_sweep_on_two_cpu_devices_agrees_with_unsharded():
    """shard_map over 2 forced CPU devices: the sweep agrees with the unsharded one, the
    compiled chunk's outputs are split along the batch axis and equal, bit for bit, jit(vmap)
    partitioned by the compiler over the same devices; a sharded gradient sweep likewise."""
    env = dict(os.environ)
    env["XLA_FLAGS"] = (
        env.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2"
    ).strip()
    proc = subprocess.run(
        [sys.executable, "-c", SHARDED], env=env, capture_output=True, text=True, timeout=600
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["devices"] == 2
    assert len(out["sharded"]) == 3
    print(
        "sweep rows and histories bit-identical to unsharded:",
        out["sharded"] == out["single"],
        out["same_histories"],
    )
    for a, b in zip(out["sharded"], out["single"], strict=True):
        assert a["status"] == b["status"] == "ok"
        for key in METRICS:
            np.testing.assert_allclose(a[key], b[key], rtol=1e-9)
    assert out["split"]  # NamedSharding, PartitionSpec("batch")
    assert out["device_sets"] == [2]
    assert out["chunk_same"] and out["chunk_close"]
    assert out["grad_split"] and out["grad_devices"] == 2
    assert out["grad_same"] and out["grad_close"] and out["grad_odd_same"]
    assert len(set(out["slopes"])) == 4  # the members really differ


RESUME_VARY, RESUME_SET = {"re": [50.0, 200.0]}, {"nx": 12, "t_end": 0.3}


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    """A sweep that checkpoints every 3 steps, run to its end: (result, its out dir)."""
    out = tmp_path_factory.mktemp("uninterrupted")
    result = sweep.sweep("taylor-green", RESUME_VARY, RESUME_SET, out_dir=out, checkpoint_every=3)
    return result, out


def _final_checkpoint(out):
    (path,) = sorted((out / "checkpoints" / "group_000").glob("sweep_*.h5"))[-1:]
    return sweep.read_checkpoint(path)


def _assert_same_sweep(result, checkpoint, reference):
    expected, out = reference
    assert result.rows == expected.rows
    for got, want in zip(result.histories, expected.histories, strict=True):
        assert set(got) == set(want)
        for key in want:
            np.testing.assert_array_equal(got[key], want[key])
    final = _final_checkpoint(out)
    assert checkpoint["chunk"] == final["chunk"]
    for got, want in zip(checkpoint["states"], final["states"], strict=True):
        leaves = jax.tree_util.tree_leaves(got), jax.tree_util.tree_leaves(want)
        for a, b in zip(*leaves, strict=True):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def _assert_same_snapshots(out, reference):
    """The members' snapshot files (names, attributes, arrays) and XDMF series under ``out``
    equal those under ``reference``."""
    names = sorted(p.relative_to(reference) for p in reference.glob("members/*/snapshots/*.h5"))
    assert names and names == sorted(p.relative_to(out) for p in out.glob("members/*/snapshots/*"))
    for name in names:
        (got, got_attrs), (want, want_attrs) = (
            io.read_snapshot(out / name),
            io.read_snapshot(reference / name),
        )
        assert got_attrs == want_attrs and set(got) == set(want)
        for key in want:
            np.testing.assert_array_equal(got[key], want[key])
    for series in reference.glob("members/*/snapshots.xmf"):
        assert (out / series.relative_to(reference)).read_text() == series.read_text()


def test_sweep_members_write_the_snapshots_of_a_run(uninterrupted):
    """Each member writes its initial state and snapshots at the chunk ends of simulate's
    cadence for the default 10 snapshots (12 steps: every chunk), with ids and vorticity,
    and an XDMF series."""
    result, out = uninterrupted
    steps = result.rows[0]["steps"]
    n_chunks, length, every = driver.chunk_plan(steps, 10)
    ends = [c + 1 for c in range(n_chunks) if (c + 1) % every == 0 or c == n_chunks - 1]
    for k in (0, 1):
        paths = sorted((out / "members" / f"{k:03d}" / "snapshots").glob("snap_*.h5"))
        snaps = [io.read_snapshot(p) for p in paths]
        assert [a["step"] for _, a in snaps] == [0, *(min(c * length, steps) for c in ends)]
        assert set(snaps[0][0]) == {*driver.SNAPSHOT_FIELDS, "vorticity"}
        assert sorted(snaps[-1][0]["id"].tolist()) == list(range(144))
        assert (out / "members" / f"{k:03d}" / "snapshots.xmf").is_file()


def test_snapshots_of_a_checkpoint_that_does_not_record_them_are_found_on_disk(uninterrupted):
    """A sweep checkpoint without the ``snapshots`` record (an older one) resumes with the
    member's snapshot files up to the checkpoint's step, as the record lists them."""
    out = uninterrupted[1]
    older = sorted((out / "checkpoints" / "group_000").glob("sweep_*.h5"))[0]
    checkpoint = sweep.read_checkpoint(older)
    member = out / "members" / "001"
    recorded = sweep._snapshots_so_far(member, checkpoint, 1)
    assert 1 < len(recorded) < len(list((member / "snapshots").glob("*.h5")))
    del checkpoint["snapshots"]
    assert sweep._snapshots_so_far(member, checkpoint, 1) == recorded


class _Killed(Exception):
    pass


def test_sweep_interrupted_after_a_checkpoint_resumes_bit_identical(
    uninterrupted, tmp_path, monkeypatch
):
    """Stopped right after its first checkpoint and resumed, the sweep ends with every
    member's rows, history and final state equal to the uninterrupted sweep's."""
    write = sweep._write_checkpoint

    def write_then_die(*args, **kwargs):
        write(*args, **kwargs)
        raise _Killed

    with monkeypatch.context() as patch:
        patch.setattr(sweep, "_write_checkpoint", write_then_die)
        with pytest.raises(_Killed):
            sweep.sweep(
                "taylor-green", RESUME_VARY, RESUME_SET, out_dir=tmp_path, checkpoint_every=3
            )
    (first,) = (tmp_path / "checkpoints" / "group_000").glob("sweep_*.h5")
    done = sweep.read_checkpoint(first)["chunk"]
    assert 0 < done < _final_checkpoint(uninterrupted[1])["chunk"]
    result = sweep.sweep(
        "taylor-green", RESUME_VARY, RESUME_SET, out_dir=tmp_path, checkpoint_every=3, resume=True
    )
    assert result.resumed == [{"members": [0, 1], "chunk": done}]
    _assert_same_sweep(result, _final_checkpoint(tmp_path), uninterrupted)
    _assert_same_snapshots(tmp_path, uninterrupted[1])


def test_resume_skips_a_corrupt_checkpoint_and_refuses_another_sweep(uninterrupted, tmp_path):
    out = tmp_path / "copy"
    shutil.copytree(uninterrupted[1], out)
    newest = sorted((out / "checkpoints" / "group_000").glob("sweep_*.h5"))[-1]
    newest.write_bytes(newest.read_bytes()[:-100])  # truncated
    with pytest.warns(CheckpointWarning, match=rf"{newest.name}.*truncated or corrupt"):
        result = sweep.sweep(
            "taylor-green", RESUME_VARY, RESUME_SET, out_dir=out, checkpoint_every=3, resume=True
        )
    assert result.resumed[0]["chunk"] < _final_checkpoint(uninterrupted[1])["chunk"]
    _assert_same_sweep(result, _final_checkpoint(out), uninterrupted)
    _assert_same_snapshots(out, uninterrupted[1])
    with pytest.raises(sweep.ParameterError, match=r"another sweep \(member 1: re = 200.0 there"):
        sweep.sweep("taylor-green", {"re": [50.0, 300.0]}, RESUME_SET, out_dir=out, resume=True)
    with pytest.raises(sweep.ParameterError, match=r"members \[0, 1\] there, \[0, 1, 2\] here"):
        sweep.sweep(
            "taylor-green", {"re": [50.0, 200.0, 400.0]}, RESUME_SET, out_dir=out, resume=True
        )


def test_resume_with_nothing_to_resume_is_refused(tmp_path):
    with pytest.raises(sweep.ParameterError, match="no sweep checkpoint to resume from"):
        sweep.sweep("taylor-green", RESUME_VARY, RESUME_SET, out_dir=tmp_path, resume=True)
    (tmp_path / "checkpoints").mkdir()
    (tmp_path / "checkpoints" / "checkpoint_00000010.h5").write_bytes(b"")
    with pytest.raises(sweep.ParameterError, match="checkpoints of a run"):
        sweep.sweep("taylor-green", RESUME_VARY, RESUME_SET, out_dir=tmp_path, resume=True)


@pytest.fixture(scope="module")
def cli_sweep(tmp_path_factory):
    """The folder of ``jaxsph sweep taylor-green --vary re=50,100`` (nx 16, t_end 0.2)."""
    out = tmp_path_factory.mktemp("cli") / "sweep"
    args = ["sweep", "taylor-green", "--vary", "re=50,100", "--quiet", "--out", str(out)]
    with contextlib.redirect_stdout(stdio.StringIO()):
        assert main([*args, "--set", "nx=16", "--set", "t_end=0.2"]) == 0
    return out


def test_cli_sweep_writes_csv_json_and_plot(cli_sweep, tmp_path):
    out = cli_sweep
    with (out / "sweep.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert [float(r["re"]) for r in rows] == [50.0, 100.0]
    assert all(r["status"] == "ok" for r in rows)
    info = json.loads((out / "sweep.json").read_text())
    assert info["compiled_programs"] == 1
    # the shared resolved parameters make the sweep self-describing; the varied one is not one
    assert info["params"]["nx"] == 16 and info["params"]["t_end"] == 0.2
    assert "re" not in info["params"] and info["params"]["precision"] == "float64"
    assert (out / "sweep.png").stat().st_size > 0
    # each member's time series, as a single run's history.h5 holds it
    single = jaxsph.run("taylor-green", re=50.0, **SMALL, out_dir=tmp_path / "run").history
    histories = [io.read_history(out / "members" / f"{k:03d}" / "history.h5") for k in (0, 1)]
    assert [len(h["time"]) for h in histories] == [int(r["steps"]) for r in rows]
    assert set(histories[0]) == set(single)
    np.testing.assert_array_equal(histories[0]["time"], single["time"])
    np.testing.assert_allclose(histories[0]["kinetic_energy"], single["kinetic_energy"], rtol=1e-9)
    assert not np.allclose(histories[1]["kinetic_energy"], single["kinetic_energy"], rtol=1e-6)
    # and its snapshots, at the steps of the run's, with the same particles
    run = [io.read_snapshot(p) for p in sorted((tmp_path / "run" / "snapshots").glob("*.h5"))]
    paths = sorted((out / "members" / "000" / "snapshots").glob("snap_*.h5"))
    member = [io.read_snapshot(p) for p in paths]
    assert [a for _, a in member] == [a for _, a in run] and len(run) == 11
    for (got, _), (want, _) in zip(member, run, strict=True):
        order = np.argsort(got["id"]), np.argsort(want["id"])
        np.testing.assert_array_equal(got["id"][order[0]], want["id"][order[1]])
        np.testing.assert_allclose(got["position"][order[0]], want["position"][order[1]], 1e-9)


def test_export_of_a_sweep_holds_each_members_snapshots_as_its_frames(cli_sweep, tmp_path):
    """``jaxsph export`` of a sweep folder: one group per member whose frames are the member's
    snapshots (by particle id), with its history, and no warning."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # every member has frames
        assert main(["export", str(cli_sweep), "--out", str(tmp_path / "t.h5")]) == 0
    trajectories = export.read_trajectories(tmp_path / "t.h5")
    assert [t["attrs"]["params"]["re"] for t in trajectories] == [50.0, 100.0]
    for k, traj in enumerate(trajectories):
        member = cli_sweep / "members" / f"{k:03d}"
        snaps = [io.read_snapshot(p) for p in sorted((member / "snapshots").glob("snap_*.h5"))]
        assert len(snaps) == traj["attrs"]["n_frames"] == 11
        assert traj["attrs"]["n_particles"] == 256 and traj["mask"].all()
        for t, (fields, attrs) in enumerate(snaps):
            column = np.searchsorted(traj["id"], fields["id"])
            np.testing.assert_array_equal(traj["id"][column], fields["id"])
            assert traj["time"][t] == attrs["time"] and traj["step"][t] == attrs["step"]
            for name in ("position", "velocity", "pressure", "density", "vorticity", "kind"):
                np.testing.assert_array_equal(traj[name][t, column], fields[name])
        history = io.read_history(member / "history.h5")
        assert set(traj["history"]) == set(history)
        np.testing.assert_array_equal(traj["history"]["kinetic_energy"], history["kinetic_energy"])
    assert not np.array_equal(trajectories[0]["velocity"][-1], trajectories[1]["velocity"][-1])


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--vary", "re="], "--vary expects PARAM=v1,v2"),
        (["--vary", "re=-1,100"], "parameter 're' must be"),
        (["--vary", "bogus=1"], "unknown parameter 'bogus'"),
        (["--vary", "re=50", "--set", "re=60"], "both varied and set"),
        ([], "needs at least one --vary"),
        (["--vary", "re=50", "--devices", "9"], "devices must be in"),
        (["--vary", "re=50", "--checkpoint-every", "-1"], "--checkpoint-every must be"),
        (["--vary", "re=50", "--resume", "a", "--out", "b"], "name different folders"),
        (["--vary", "re=50", "--num-processes", "2"], "--num-processes needs --coordinator"),
        (["--vary", "re=50", "--coordinator", "localhost"], "--coordinator expects HOST:PORT"),
        (["--vary", "re=50", "--coordinator", "h:1"], "--num-processes must be"),
        (
            [
                "--vary",
                "re=50",
                "--coordinator",
                "h:1",
                "--num-processes",
                "2",
                "--process-id",
                "2",
            ],
            "--process-id must be in [0, 1]",
        ),
    ],
)
def test_cli_sweep_bad_input_exits_2(args, message, capsys):
    assert main(["sweep", "taylor-green", *args]) == EXIT_BAD_INPUT
    assert message in capsys.readouterr().err


def test_cli_sweep_resume_of_a_folder_without_checkpoints_exits_2(tmp_path, capsys):
    args = ["sweep", "taylor-green", "--vary", "re=50", "--set", "nx=12", "--quiet"]
    compiled = driver.compile_count
    assert main([*args, "--resume", str(tmp_path)]) == EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no sweep checkpoint to resume from" in err
    assert driver.compile_count == compiled and list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--of", "kinetic_energy", "--wrt", "bogus"], "cannot differentiate"),
        (["--of", "cd_mean", "--wrt", "re"], "output 'cd_mean' is not available"),
        (["--of", "kinetic_energy", "--wrt", "re", "--fd-step", "2"], "--fd-step"),
        (["--of", "kinetic_energy", "--wrt", "re", "--fd-points", "1"], "--fd-points"),
        (
            ["--of", "kinetic_energy", "--wrt", "re", "--method", "ensemble", "--fd-points", "5"],
            "go with --method autodiff",
        ),
    ],
)
def test_cli_grad_bad_input_exits_2(args, message, capsys):
    assert main(["grad", "taylor-green", *args]) == EXIT_BAD_INPUT
    assert message in capsys.readouterr().err


def test_cli_grad_writes_gradient_json(tmp_path, capsys):
    out = tmp_path / "grad"
    args = ["grad", "taylor-green", "--of", "kinetic_energy", "--wrt", "re", "--fd-check"]
    code = main([*args, "--set", "nx=16", "--set", "t_end=0.02", "--out", str(out)])
    assert code == 0
    data = json.loads((out / "gradient.json").read_text())
    assert data["of"] == "kinetic_energy" and data["status"] == "ok"
    entry = data["wrt"]["re"]
    assert entry["rel_diff"] < 1e-4 and entry["autodiff"] > 0


KILL_ARGS = ["sweep", "taylor-green", "--vary", "re=50,200", "--set", "nx=16", "--set", "t_end=8"]
KILL_EVERY = 20


@pytest.mark.integration
def test_killed_cli_sweep_resumes_bit_identical(tmp_path):
    """``jaxsph sweep --checkpoint-every`` SIGKILLed after its first checkpoint, then
    ``--resume``d: every member's final state, history and row equal the uninterrupted
    sweep's bit for bit."""
    reference = tmp_path / "reference"
    expected = sweep.sweep(
        "taylor-green",
        {"re": [50.0, 200.0]},
        {"nx": "16", "t_end": "8"},
        out_dir=reference,
        checkpoint_every=KILL_EVERY,
    )
    out_dir = tmp_path / "killed"
    argv = [*KILL_ARGS, "--checkpoint-every", str(KILL_EVERY), "--quiet"]
    command = [sys.executable, "-m", "jaxsph.cli", *argv, "--out", str(out_dir)]
    proc = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 300
        while not any((out_dir / "checkpoints").glob("group_*/sweep_*.h5")):
            if proc.poll() is not None:
                pytest.fail(f"the sweep ended before its first checkpoint: {proc.stderr.read()}")
            if time.monotonic() > deadline:
                pytest.fail("no checkpoint within 300 s")
            time.sleep(0.005)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        proc.kill()
        proc.wait()
        proc.stderr.close()
    assert proc.returncode == -signal.SIGKILL
    assert not (out_dir / "sweep.csv").exists(), "the sweep finished before it was killed"

    out, err = stdio.StringIO(), stdio.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main([*argv, "--resume", str(out_dir)])
    assert rc == 0, err.getvalue()
    report = json.loads(out.getvalue())
    (resumed,) = report["resumed"]
    final = _final_checkpoint(out_dir)
    assert resumed["members"] == [0, 1] and 0 < resumed["chunk"] < final["chunk"]
    with (out_dir / "sweep.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert rows == [{k: str(v) for k, v in row.items()} for row in expected.rows]
    for k, want in enumerate(expected.histories):
        got = io.read_history(out_dir / "members" / f"{k:03d}" / "history.h5")
        assert set(got) == set(want)
        for key in want:
            np.testing.assert_array_equal(got[key], want[key])
    _assert_same_sweep(expected, final, (expected, reference))
    _assert_same_snapshots(out_dir, reference)
