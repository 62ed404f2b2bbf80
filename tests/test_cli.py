"""Command-line contract: bad input is one line on stderr with exit code 2 before anything is
compiled; ``jaxsph scenes`` lists every parameter; a small run writes its outputs; an unhealthy
run exits 3 and still leaves a summary; a run or sweep described in a TOML file is the run the
same ``--set`` values give (which override the file); ``--from`` reruns a recorded run bit for
bit; Ctrl-C ends a run with one line, exit 130, a summary and a checkpoint that ``--resume``
continues bit-identically; ``--resume`` without a checkpoint is refused."""

import contextlib
import dataclasses
import io as stdio
import json
import pathlib
import signal
import subprocess
import sys
import time
import xml.etree.ElementTree as ET

import numpy as np
import pytest

import jaxsph.bench
import jaxsph.driver
import jaxsph.sweep
from jaxsph import io, scenes
from jaxsph.cli import EXIT_BAD_INPUT, EXIT_BROKEN_PIPE, EXIT_INTERRUPTED, EXIT_UNHEALTHY, main

TGV = "taylor-green"
SMALL = ["--set", "nx=16", "--set", "t_end=0.02"]
N_SMALL = 16 * 16
# explicit-dt hard limit of the small TGV: min(h / U, 0.125 h^2 / nu), h = 1.3 / 16, nu = 1/100
H_SMALL = 1.3 / 16
DT_LIMIT = min(H_SMALL / 1.0, 0.125 * H_SMALL**2 * 100.0)
# narrowest cylinder channel at resolution 4: D + 2 * support, support = 2 * 1.3 * D / 4
MIN_WIDTH_R4 = 1.0 + 2 * 2.6 / 4


def _allowed(name, scene=TGV):
    return {p.name: p for p in scenes.SCENES[scene].parameters}[name].allowed


class Reached(Exception):
    """Raised by the stand-in ``simulate``: validation passed and the run would start."""


@pytest.fixture
def no_simulate(monkeypatch):
    calls = []

    def fake(scene, **kwargs):
        calls.append(scene)
        raise Reached

    monkeypatch.setattr(jaxsph.driver, "simulate", fake)
    return calls


BAD_INPUT = {
    "unknown-scene": (["run", "no-such-scene"], ["no-such-scene", *scenes.SCENES]),
    "unknown-parameter": (["run", TGV, "--set", "bogus_param=1"], ["bogus_param", "nx", "re"]),
    "negative-re": (["run", TGV, "--set", "re=-1"], ["'re'", _allowed("re"), "-1"]),
    "zero-re": (["run", TGV, "--set", "re=0"], ["'re'", _allowed("re")]),
    "nx-below-minimum": (["run", TGV, "--set", "nx=4"], ["'nx'", _allowed("nx"), "[8,"]),
    "nx-not-an-integer": (["run", TGV, "--set", "nx=abc"], ["'nx'", _allowed("nx"), "abc"]),
    "set-without-equals": (["run", TGV, "--set", "nx"], ["nx", "key=value"]),
    "capacity-too-small": (
        ["run", TGV, *SMALL, "--set", "capacity=100"],
        ["'capacity'", f">= {N_SMALL}", "100"],
    ),
    "dt-above-limit": (
        ["run", TGV, *SMALL, "--set", "dt=0.1"],
        ["'dt'", f"{DT_LIMIT:.6g}", "stability limit", "0.1"],
    ),
    "bogus-gradient-model": (
        ["run", TGV, "--set", "gradient_model=bogus"],
        ["gradient_model", _allowed("gradient_model"), "bogus"],
    ),
    "float16": (
        ["run", TGV, "--set", "precision=float16"],
        ["precision", _allowed("precision"), "float16"],
    ),
    "cylinder-too-narrow": (
        ["run", "cylinder", "--set", "width=2", "--set", "resolution=4"],
        ["parameter 'width'", f"more than {MIN_WIDTH_R4:g} D", "resolution 4", "got 2"],
    ),
    "cylinder-offset-too-large": (
        [
            "run",
            "cylinder",
            "--set",
            "width=3",
            "--set",
            "resolution=4",
            "--set",
            "center_offset=1",
        ],
        ["'center_offset'", f"|offset| < {(3 - MIN_WIDTH_R4) / 2:g}"],
    ),
    "grad-re-and-viscosity": (
        ["grad", TGV, *SMALL, "--of", "kinetic_energy_decay", "--wrt", "viscosity,re"],
        ["'viscosity' and 're'", "both set the viscosity"],
    ),
}


@pytest.mark.parametrize("case", list(BAD_INPUT), ids=list(BAD_INPUT))
def test_bad_input_is_one_line_exit_2_before_compiling(case, no_simulate, capsys, tmp_path):
    argv, expected = BAD_INPUT[case]
    out_dir = tmp_path / "out"
    t0 = time.perf_counter()
    rc = main([*argv, "--out", str(out_dir)])
    elapsed = time.perf_counter() - t0
    captured = capsys.readouterr()
    assert rc == EXIT_BAD_INPUT
    assert no_simulate == []  # failed in validation, simulate was never reached
    assert elapsed < 5.0
    assert captured.out == ""
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1, captured.err
    assert "Traceback" not in captured.err
    message = lines[0]
    assert message.startswith("jaxsph: error: ")
    for text in expected:
        assert text in message, f"{text!r} not in {message!r}"
    assert not out_dir.exists()


def test_a_narrow_cylinder_channel_blames_the_width_not_the_offset(capsys):
    assert main(["run", "cylinder", "--set", "width=2", "--set", "resolution=4"]) == 2
    assert "center_offset" not in capsys.readouterr().err


class Built(Exception):
    """Raised by the stand-in scene builders: the output folder passed its check."""


@pytest.fixture
def no_build(monkeypatch):
    def fake(*args, **kwargs):
        raise Built

    for module, name in ((scenes, "build"), (jaxsph.sweep, "sweep"), (jaxsph.bench, "build")):
        monkeypatch.setattr(module, name, fake)


OUT_COMMANDS = {
    "run": ["run", TGV, *SMALL],
    "grad": ["grad", TGV, *SMALL, "--of", "kinetic_energy", "--wrt", "re"],
    "sweep": ["sweep", TGV, *SMALL, "--vary", "re=50,100"],
    "bench": ["bench", "--n", "64", "--repeats", "1"],
}
BAD_OUT = {
    "a-file": (lambda tmp: tmp / "file", "is a file"),
    "below-a-file": (lambda tmp: tmp / "file" / "sub", "cannot be created"),
    "in-proc": (lambda tmp: pathlib.Path("/proc/x"), "cannot be created"),
}


@pytest.mark.parametrize("bad", list(BAD_OUT))
@pytest.mark.parametrize("command", list(OUT_COMMANDS))
def test_an_unusable_out_is_refused_before_the_scene_is_built(
    command, bad, no_build, capsys, tmp_path
):
    folder, expected = BAD_OUT[bad]
    folder = folder(tmp_path)
    if bad == "in-proc" and not pathlib.Path("/proc").is_dir():
        pytest.skip("no /proc")
    (tmp_path / "file").write_text("kept")
    rc = main([*OUT_COMMANDS[command], "--out", str(folder)])
    err = capsys.readouterr().err
    assert rc == EXIT_BAD_INPUT
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert err.startswith(f"jaxsph: error: --out {str(folder)!r} {expected}")
    assert (tmp_path / "file").read_text() == "kept"


@pytest.mark.parametrize("command", list(OUT_COMMANDS))
def test_a_new_out_passes_its_check_and_is_not_created_by_it(command, no_build, tmp_path):
    with pytest.raises(Built):
        main([*OUT_COMMANDS[command], "--out", str(tmp_path / "new" / "out")])
    assert list(tmp_path.iterdir()) == []


def test_allowed_ranges_in_messages_match_the_declarations():
    # the ranges the messages quote are the declared ones (guards against stale literals above)
    assert _allowed("nx") == "an integer in [8, 2000]"
    assert _allowed("re") == "a number in (0, 100000]"
    assert DT_LIMIT == pytest.approx(0.08125)


def test_dt_at_the_limit_is_accepted(no_simulate, capsys, tmp_path):
    with pytest.raises(Reached):
        main(["run", TGV, *SMALL, "--set", f"dt={DT_LIMIT!r}", "--out", str(tmp_path)])
    (scene,) = no_simulate
    assert float(scene.params.dt) <= DT_LIMIT
    assert scene.n_steps * float(scene.params.dt) == pytest.approx(0.02)
    assert scene.config.capacity == N_SMALL
    assert capsys.readouterr().err == ""


@pytest.mark.integration
def test_python_m_jaxsph_is_the_cli_with_its_exit_codes():
    proc = subprocess.run(
        [sys.executable, "-m", "jaxsph", "run", TGV, "--set", "nx=4"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == EXIT_BAD_INPUT
    assert proc.stderr.strip().splitlines()[-1].startswith("jaxsph: error: parameter 'nx'")


@pytest.mark.integration
def test_a_closed_stdout_ends_the_command_quietly():
    """``jaxsph scenes | head``: the reader is gone before the listing is written."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "jaxsph", "scenes"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    proc.stdout.close()
    with proc.stderr:
        stderr = proc.stderr.read()
    assert proc.wait(timeout=120) == EXIT_BROKEN_PIPE == 141
    assert stderr == ""


def test_scenes_lists_every_scene_and_parameter(capsys):
    assert main(["scenes"]) == 0
    out = capsys.readouterr().out
    listed: dict[str, list[str]] = {}
    current = None
    for line in out.splitlines():
        if not line.strip():
            continue
        if not line.startswith(" "):
            current = line.split(":", 1)[0]
            listed[current] = []
        else:
            listed[current].append(line.split()[0])
    presets = listed.pop("presets (--preset NAME, applied before --set)")
    assert [line.rstrip(":") for line in presets] == list(scenes.PRESETS)
    assert "fast: precision=float32, cfl=0.5, shifting_order=1 (cylinder: precision=float32)" in out
    assert list(listed) == list(scenes.SCENES)
    for name, spec in scenes.SCENES.items():
        assert listed[name] == [p.name for p in spec.parameters]
        for p in spec.parameters:
            assert p.allowed in out


def _run(argv):
    out, err = stdio.StringIO(), stdio.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(argv)
    return rc, out.getvalue(), err.getvalue()


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    out_dir = tmp_path_factory.mktemp("tgv")
    rc, out, err = _run(["run", TGV, *SMALL, "--out", str(out_dir), "--quiet"])
    return rc, out, err, out_dir


def test_small_run_exits_0_and_reports(small_run):
    rc, out, err, out_dir = small_run
    assert rc == 0, err
    assert err == ""  # --quiet: no progress bar
    report = json.loads(out)
    assert report["out"] == str(out_dir)
    assert report["status"] == "ok"
    assert set(report["metrics"]) >= {"u_max_rel_error", "velocity_l2_rel_error"}


def test_small_run_summary(small_run):
    _, _, _, out_dir = small_run
    summary = json.loads((out_dir / "summary.json").read_text())
    for key in ("scene", "params", "particles", "steps", "dt", "t_end", "wall_time_s", "metrics"):
        assert key in summary
    assert summary["status"] == "ok"
    assert summary["scene"] == TGV
    assert summary["params"]["nx"] == 16 and summary["params"]["t_end"] == 0.02
    assert summary["particles"] == N_SMALL
    assert summary["preconditioner"] == "jacobi"  # "auto" below 4,000 particles
    assert summary["steps"] >= 1
    assert summary["steps"] * summary["dt"] == pytest.approx(0.02, rel=1e-12)
    assert summary["t_end"] == pytest.approx(0.02, rel=1e-12)
    assert summary["wall_time_s"] > 0
    metrics = summary["metrics"]
    # one step of a coarse vortex: still near the analytic decay (sanity bounds only; the
    # accuracy of the scheme is tested elsewhere, here a blow-up or a sign error would fail)
    for name in ("u_max_rel_error", "velocity_l2_rel_error", "kinetic_energy_rel_error"):
        assert np.isfinite(metrics[name]) and metrics[name] >= 0
    assert metrics["u_max_rel_error"] < 0.1
    assert metrics["velocity_l2_rel_error"] < 0.15
    assert metrics["kinetic_energy_rel_error"] < 0.05


def test_small_run_history_and_snapshots(small_run):
    _, _, _, out_dir = small_run
    summary = json.loads((out_dir / "summary.json").read_text())
    history = io.read_history(out_dir / "history.h5")
    assert history
    lengths = {len(v) for v in history.values()}
    assert lengths == {summary["steps"]}

    root = ET.parse(out_dir / "snapshots.xmf").getroot()
    frames = [g for g in root.iter("Grid") if g.get("GridType") == "Uniform"]
    assert len(frames) >= 2  # the initial and the final state
    times = [float(g.find("Time").get("Value")) for g in frames]
    assert times[0] == 0.0 and times[-1] == pytest.approx(0.02)
    files = sorted((out_dir / "snapshots").glob("*.h5"))
    assert len(files) == len(frames)
    for item in root.iter("DataItem"):
        assert (out_dir / item.text.split(":")[0]).exists()
    last, attrs = io.read_snapshot(files[-1])
    assert attrs["time"] == pytest.approx(0.02) and attrs["step"] == summary["steps"]
    assert last["position"].shape == (N_SMALL, 2)
    assert np.all(np.isfinite(last["velocity"]))
    first, attrs0 = io.read_snapshot(files[0])
    assert attrs0["step"] == 0
    # the flow moved
    assert not np.array_equal(first["position"], last["position"])


def test_neighbour_overflow_exits_3_and_keeps_a_summary(tmp_path):
    out_dir = tmp_path / "overflow"
    rc, out, err = _run(
        ["run", TGV, *SMALL, "--set", "max_neighbors=8", "--out", str(out_dir), "--quiet"]
    )
    assert rc == EXIT_UNHEALTHY
    assert "max_neighbors" in err
    assert "Traceback" not in err
    summary = json.loads((out_dir / "summary.json").read_text())
    assert summary["status"] != "ok"
    assert "max_neighbors" in summary["status"]
    assert summary["params"]["max_neighbors"] == 8
    assert summary["metrics"] == {}


def test_presets_apply_before_the_users_overrides():
    fast = scenes.SCENES[TGV].resolve({"preset": "fast"})
    assert fast["preset"] == "fast"
    for key, value in scenes.PRESETS["fast"].items():
        assert fast[key] == value
    mixed = scenes.SCENES[TGV].resolve({"preset": "fast", "precision": "float64"})
    assert mixed["precision"] == "float64" and mixed["cfl"] == scenes.PRESETS["fast"]["cfl"]
    assert scenes.SCENES[TGV].resolve({})["preset"] == "balanced"
    with pytest.raises(scenes.ParameterError, match="parameter 'preset' must be one of"):
        scenes.SCENES[TGV].resolve({"preset": "ludicrous"})
    # a scene's own preset replaces the shared one; the others stay shared
    cylinder = scenes.SCENES["cylinder"]
    defaults = cylinder.defaults
    fast = cylinder.resolve({"preset": "fast"})
    assert fast["precision"] == "float32" != defaults["precision"]
    assert all(fast[k] == defaults[k] for k in ("cfl", "shifting_order"))
    accurate = cylinder.resolve({"preset": "accurate"})
    assert all(accurate[k] == v for k, v in scenes.PRESETS["accurate"].items())
    with pytest.raises(ValueError, match=r"replaces unknown presets \['quick'\]"):
        dataclasses.replace(cylinder, presets={"quick": {}})


def test_cli_preset_reaches_the_summary(tmp_path, capsys):
    out = tmp_path / "fast"
    assert main(["run", TGV, *SMALL, "--preset", "fast", "--quiet", "--out", str(out)]) == 0
    params = json.loads((out / "summary.json").read_text())["params"]
    assert params["preset"] == "fast" and params["precision"] == "float32"


def test_lift_prints_the_windows_and_writes_them(tmp_path):
    """``jaxsph lift`` on a run folder with a synthetic history (a growing sine of frequency
    0.2, a constant drag 1.5): one table row per window, the Stuart-Landau line, and
    lift_windows.json with the run's own force_filter; bad input exits 2."""
    time = np.arange(1, 2001) * 0.05
    scale = scenes.cylinder.FORCE_SCALE
    cl = 0.02 * np.exp(0.03 * time) * np.sin(2 * np.pi * 0.2 * time + 0.3)
    zero = np.zeros_like(time)
    history = {
        "time": time,
        "force_pressure_x": np.full_like(time, 1.5 * scale),
        "force_viscous_x": zero,
        "force_pressure_y": cl * scale,
        "force_viscous_y": zero,
    }
    io.write_history(tmp_path / "history.h5", history)
    (tmp_path / "summary.json").write_text(json.dumps({"params": {"force_filter": 0.5}}))
    rc, out, err = _run(["lift", str(tmp_path), "--window", "25", "--landau", "0.03", "0.2"])
    assert rc == 0, err
    lines = out.splitlines()
    assert lines[0].startswith("| t | Cl mean |") and len(lines) == 2 + 4 + 1
    assert lines[2].startswith("| 0-25 |") and "| 1.500 |" in lines[2]
    assert lines[-1].startswith("Stuart-Landau fit over t = ")
    saved = json.loads((tmp_path / "lift_windows.json").read_text())
    assert saved["force_filter"] == 0.5 and saved["window"] == 25.0
    assert len(saved["windows"]) == 4 and saved["landau"]["a_lo"] == 0.03
    assert saved["windows"][1]["growth_rate"] == pytest.approx(0.03, rel=0.01)
    for argv in (["lift", str(tmp_path / "none")], ["lift", str(tmp_path), "--window", "0"]):
        rc, out, err = _run(argv)
        assert (
            rc == EXIT_BAD_INPUT and err.startswith("jaxsph: error:") and len(err.splitlines()) == 1
        )


RUN_TOML = """\
scene = "taylor-green"
preset = "fast"
[params]
nx = 16
t_end = 0.04
re = 50
shifting = false
"""


def _config(tmp_path, text, name="run.toml"):
    path = tmp_path / name
    path.write_text(text)
    return str(path)


def test_a_config_file_is_the_run_its_set_values_give_and_set_overrides_it(no_simulate, tmp_path):
    config = _config(tmp_path, RUN_TOML)
    with pytest.raises(Reached):
        main(["run", "--config", config, "--set", "t_end=0.02", "--out", str(tmp_path / "a")])
    as_set = ["--set", "nx=16", "--set", "t_end=0.02", "--set", "re=50", "--set", "shifting=no"]
    with pytest.raises(Reached):
        main(["run", TGV, "--preset", "fast", *as_set, "--out", str(tmp_path / "b")])
    from_file, from_set = no_simulate
    assert from_file.name == TGV and from_file.values == from_set.values
    assert from_file.values["t_end"] == 0.02 and from_file.values["precision"] == "float32"
    # --preset overrides the file's; the positional scene may repeat the file's
    with pytest.raises(Reached):
        main(["run", TGV, "--config", config, "--preset", "balanced", "--out", str(tmp_path)])
    assert no_simulate[2].values["preset"] == "balanced"
    assert no_simulate[2].values["precision"] == "float64"


def test_a_run_from_a_config_file_is_the_run_from_the_same_set_values(small_run, tmp_path):
    _, _, _, reference = small_run  # TGV with --set nx=16 --set t_end=0.02
    config = _config(tmp_path, 'scene = "taylor-green"\n[params]\nnx = 16\nt_end = 0.02\n')
    rc, out, err = _run(["run", "--config", config, "--out", str(tmp_path / "run"), "--quiet"])
    assert rc == 0 and err == "", err
    first = io.read_history(reference / "history.h5")
    second = io.read_history(tmp_path / "run" / "history.h5")
    for key in first:
        np.testing.assert_array_equal(first[key], second[key], err_msg=key, strict=True)
    summary = json.loads((reference / "summary.json").read_text())
    assert json.loads(out)["metrics"] == summary["metrics"]


BAD_CONFIG = {
    "not-toml": ('scene = "taylor-green"\n[params\nnx = 16\n', ["is not valid TOML", "line 2"]),
    "unknown-parameter": (
        'scene = "taylor-green"\n[params]\nbogus = 1\n',
        ["unknown parameter 'bogus'", "known: alpha", "nx", "re"],
    ),
    "unknown-key": ('scene = "taylor-green"\nsteps = 3\n', ["unknown key 'steps'", "params"]),
    "vary-in-a-run": ('scene = "taylor-green"\n[vary]\nre = [1, 2]\n', ["[vary] belongs"]),
    "typed-value-out-of-type": (
        'scene = "taylor-green"\n[params]\nnx = 16.5\n',
        ["parameter 'nx' must be an integer in [8, 2000]; got 16.5"],
    ),
    "other-scene": ('scene = "poiseuille"\n', ["'taylor-green' on the command line", "differ"]),
    "no-scene": ("[params]\nnx = 16\n", ["no scene"]),
}


@pytest.mark.parametrize("case", list(BAD_CONFIG))
def test_a_bad_config_is_one_line_exit_2_before_compiling(case, no_simulate, capsys, tmp_path):
    text, expected = BAD_CONFIG[case]
    argv = ["run", "--config", _config(tmp_path, text)]
    if case == "other-scene":
        argv.insert(1, TGV)
    assert main([*argv, "--out", str(tmp_path / "out")]) == EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert no_simulate == [] and err.count("\n") == 1 and err.startswith("jaxsph: error: ")
    for text in expected:
        assert text in err, f"{text!r} not in {err!r}"
    assert not (tmp_path / "out").exists()


def test_a_missing_config_file_is_named(capsys, tmp_path):
    assert main(["run", "--config", str(tmp_path / "none.toml")]) == EXIT_BAD_INPUT
    assert "none.toml': no such file" in capsys.readouterr().err


def test_a_sweep_from_a_config_file_and_the_command_line_over_it(tmp_path, monkeypatch):
    config = _config(
        tmp_path,
        'scene = "taylor-green"\n[params]\nnx = 16\nt_end = 0.02\nalpha = 0.1\n'
        "[vary]\nre = [50, 100]\nshift_coefficient = [0.1, 0.2]\n",
    )
    calls = []

    def fake(scene, vary, fixed, **kwargs):
        calls.append((scene, vary, fixed))
        raise Reached

    with monkeypatch.context() as patch:
        patch.setattr(jaxsph.sweep, "sweep", fake)
        with pytest.raises(Reached):
            main(["sweep", "--config", config, "--vary", "alpha=0,0.2", "--set", "re=80"])
    assert calls == [
        (
            TGV,
            {"shift_coefficient": [0.1, 0.2], "alpha": ["0", "0.2"]},
            {"nx": 16, "t_end": 0.02, "re": "80"},
        )
    ]
    # a real one, two members from the file
    out_dir = tmp_path / "sweep"
    rc, out, err = _run(
        [
            "sweep",
            "--config",
            config,
            "--set",
            "alpha=0",
            "--vary",
            "shift_coefficient=0.2",
            "--out",
            str(out_dir),
            "--quiet",
        ]
    )
    assert rc == 0, err
    assert json.loads(out)["members"] == 2
    saved = json.loads((out_dir / "sweep.json").read_text())
    assert saved["scene"] == TGV and saved["varied"] == ["re", "shift_coefficient"]
    assert [row["re"] for row in _csv_rows(out_dir / "sweep.csv")] == ["50.0", "100.0"]


def _csv_rows(path):
    import csv

    with path.open() as f:
        return list(csv.DictReader(f))


def test_from_reruns_a_recorded_run_bit_for_bit(small_run, tmp_path):
    _, _, _, out_dir = small_run
    summary = json.loads((out_dir / "summary.json").read_text())
    code = io.code_version()
    assert summary["version"] == code["version"] and summary["commit"] == code["commit"]
    assert summary["params"]["preset"] == "balanced"
    again = tmp_path / "again"
    rc, out, err = _run(["run", "--from", str(out_dir), "--out", str(again), "--quiet"])
    assert rc == 0, err
    assert err == ""  # same code: no warning
    assert json.loads(out)["rerun_of"] == str(out_dir / "summary.json")
    rerun = json.loads((again / "summary.json").read_text())
    assert rerun["params"] == summary["params"] and rerun["metrics"] == summary["metrics"]
    first, second = io.read_history(out_dir / "history.h5"), io.read_history(again / "history.h5")
    assert first.keys() == second.keys()
    for key in first:
        np.testing.assert_array_equal(first[key], second[key], err_msg=key, strict=True)


def test_from_warns_when_the_code_differs_and_takes_set_overrides(no_simulate, capsys, tmp_path):
    recorded = {"scene": TGV, "params": {"nx": 16, "t_end": 0.02, "preset": "fast"}}
    recorded.update(version="0.0.1", commit="0123456789abcdef")
    (tmp_path / "summary.json").write_text(json.dumps(recorded))
    with pytest.raises(Reached):
        main(["run", "--from", str(tmp_path / "summary.json"), "--set", "re=70"])
    (scene,) = no_simulate
    assert scene.values["re"] == 70.0 and scene.values["precision"] == "float32"
    (line,) = capsys.readouterr().err.splitlines()
    assert line.startswith("jaxsph: warning: ") and "jaxsph 0.0.1 at commit 0123456789ab" in line
    assert f"this is jaxsph {io.code_version()['version']}" in line


@pytest.mark.parametrize(
    "case", ["no-summary", "not-json", "with-preset", "into-itself", "other-scene"]
)
def test_from_refuses_what_it_cannot_rerun(case, no_simulate, capsys, tmp_path):
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    summary = {"scene": TGV, "params": {"nx": 16}}
    (run_dir / "summary.json").write_text("{" if case == "not-json" else json.dumps(summary))
    argv = {
        "no-summary": ["run", "--from", str(tmp_path)],
        "not-json": ["run", "--from", str(run_dir)],
        "with-preset": ["run", "--from", str(run_dir), "--preset", "fast"],
        "into-itself": ["run", "--from", str(run_dir), "--out", str(run_dir)],
        "other-scene": ["run", "poiseuille", "--from", str(run_dir)],
    }[case]
    assert main(argv) == EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert no_simulate == [] and err.count("\n") == 1 and err.startswith("jaxsph: error: ")
    assert {
        "no-summary": "no summary.json",
        "not-json": "not a readable summary.json",
        "with-preset": "no --preset",
        "into-itself": "into another",
        "other-scene": "differ",
    }[case] in err


def test_resume_without_a_checkpoint_is_refused(no_simulate, capsys, tmp_path):
    (tmp_path / "summary.json").write_text("{}")
    before = sorted(tmp_path.rglob("*"))
    assert main(["run", TGV, *SMALL, "--resume", str(tmp_path)]) == EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert no_simulate == [] and err.count("\n") == 1
    assert f"--resume {str(tmp_path)!r}: no checkpoint there" in err
    assert sorted(tmp_path.rglob("*")) == before


@pytest.mark.integration
def test_ctrl_c_ends_a_run_with_a_line_a_summary_and_a_checkpoint_that_resumes(tmp_path):
    """SIGINT to ``jaxsph run`` once its first snapshot after the start is written: exit 130,
    one line on stderr, summary.json with status "interrupted" and the step reached, a
    checkpoint there; ``--resume`` then ends bit-identical to an uninterrupted run, history
    and snapshots included."""
    argv = ["run", TGV, "--set", "nx=16", "--set", "t_end=10", "--quiet"]  # 493 steps, 20 chunks
    out_dir = tmp_path / "stopped"
    # a suite started in the background inherits SIGINT ignored, and so would the run (which
    # then rightly keeps ignoring it): with a handler installed here the child starts with the
    # default disposition (exec resets caught signals, not ignored ones)
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        proc = subprocess.Popen(
            [sys.executable, "-m", "jaxsph", *argv, "--out", str(out_dir)],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
    finally:
        signal.signal(signal.SIGINT, previous)
    try:
        deadline = time.monotonic() + 120
        while not (out_dir / "snapshots" / "snap_000001.h5").exists():
            assert proc.poll() is None, f"the run ended before its second snapshot: {proc.stderr}"
            assert time.monotonic() < deadline, "no second snapshot within 120 s"
            time.sleep(0.005)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=120)
    finally:
        proc.kill()
        proc.wait()
    assert proc.returncode == EXIT_INTERRUPTED == 130, err
    assert out == ""
    (line,) = err.splitlines()
    summary = json.loads((out_dir / "summary.json").read_text())
    assert summary["status"] == "interrupted" and summary["metrics"] == {}
    step = summary["steps"]
    assert 0 < step < 493
    assert line == (
        f"jaxsph: interrupted at step {step} of 493, t = {summary['t_end']:.6g}; output kept "
        f"in {out_dir}; the same command with --resume {out_dir} continues"
    )
    assert (out_dir / "checkpoints" / f"checkpoint_{step:08d}.h5").is_file()
    assert len(io.read_history(out_dir / "history.h5")["time"]) == step

    reference = tmp_path / "reference"
    assert _run([*argv, "--out", str(reference)])[0] == 0
    rc, out, err = _run([*argv, "--resume", str(out_dir)])
    assert rc == 0, err
    assert json.loads(out)["resumed_from_step"] == step
    assert json.loads((out_dir / "summary.json").read_text())["status"] == "ok"
    first, second = (
        io.read_history(reference / "history.h5"),
        io.read_history(out_dir / "history.h5"),
    )
    for key in first:
        np.testing.assert_array_equal(first[key], second[key], err_msg=key, strict=True)
    snapshots = sorted((reference / "snapshots").glob("*.h5"))
    assert [p.name for p in snapshots] == sorted(
        p.name for p in (out_dir / "snapshots").glob("*.h5")
    )
    for path in snapshots:
        (a, meta_a), (b, meta_b) = (
            io.read_snapshot(path),
            io.read_snapshot(out_dir / "snapshots" / path.name),
        )
        assert meta_a == meta_b and a.keys() == b.keys()
        for key in a:
            np.testing.assert_array_equal(a[key], b[key], err_msg=f"{path.name} {key}", strict=True)
