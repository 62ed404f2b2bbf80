"""Vmapped sweeps: members equal individual runs, one compiled program per static
configuration, a failing member reports its status without stopping the others, sharding over
2 forced CPU devices agrees with the unsharded sweep, automatic capacities grow for the whole
group, and the CLI writes sweep.csv, a plot and each member's history."""

import csv
import dataclasses
import json
import os
import subprocess
import sys
import textwrap
import warnings

import equinox as eqx
import numpy as np
import pytest

import jaxsph
from jaxsph import driver, io, sweep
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
    import jaxsph
    from jaxsph import driver, io, sweep
    assert len(jax.devices()) == 2, jax.devices()
    vary = {"re": [50.0, 100.0, 200.0]}  # 3 members: padded to 4 when sharded
    small = {"nx": 16, "t_end": 0.1}
    sharded = sweep.sweep("taylor-green", vary, small, devices=2)
    single = sweep.sweep("taylor-green", vary, small, devices=1)
    print(json.dumps({"sharded": sharded.rows, "single": single.rows,
                      "devices": sharded.devices}))
    """
)


@pytest.mark.integration
def test_sharded_sweep_on_two_cpu_devices_agrees_with_unsharded():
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
    for a, b in zip(out["sharded"], out["single"], strict=True):
        assert a["status"] == b["status"] == "ok"
        for key in METRICS:
            np.testing.assert_allclose(a[key], b[key], rtol=1e-9)


def test_cli_sweep_writes_csv_json_and_plot(tmp_path, capsys):
    out = tmp_path / "sweep"
    args = ["sweep", "taylor-green", "--vary", "re=50,100", "--quiet", "--out", str(out)]
    code = main([*args, "--set", "nx=16", "--set", "t_end=0.2"])
    assert code == 0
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
    single = jaxsph.run("taylor-green", re=50.0, **SMALL).history
    histories = [io.read_history(out / "members" / f"{k:03d}" / "history.h5") for k in (0, 1)]
    assert [len(h["time"]) for h in histories] == [int(r["steps"]) for r in rows]
    assert set(histories[0]) == set(single)
    np.testing.assert_array_equal(histories[0]["time"], single["time"])
    np.testing.assert_allclose(histories[0]["kinetic_energy"], single["kinetic_energy"], rtol=1e-9)
    assert not np.allclose(histories[1]["kinetic_energy"], single["kinetic_energy"], rtol=1e-6)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--vary", "re="], "--vary expects PARAM=v1,v2"),
        (["--vary", "re=-1,100"], "parameter 're' must be"),
        (["--vary", "bogus=1"], "unknown parameter 'bogus'"),
        (["--vary", "re=50", "--set", "re=60"], "both varied and set"),
        ([], "needs at least one --vary"),
        (["--vary", "re=50", "--devices", "9"], "devices must be in"),
    ],
)
def test_cli_sweep_bad_input_exits_2(args, message, capsys):
    assert main(["sweep", "taylor-green", *args]) == EXIT_BAD_INPUT
    assert message in capsys.readouterr().err


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--of", "kinetic_energy", "--wrt", "bogus"], "cannot differentiate"),
        (["--of", "cd_mean", "--wrt", "re"], "output 'cd_mean' is not available"),
        (["--of", "kinetic_energy", "--wrt", "re", "--fd-step", "2"], "--fd-step"),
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
