"""Snapshot fields, particle ids in a recycling channel, and the trajectory export."""

import csv
import json

import h5py
import numpy as np
import pytest

from jaxsph import cli, export, io, scenes
from jaxsph.driver import simulate
from jaxsph.state import Kind

# a short channel whose buffers recycle slots within the run (inflow ramp 0.2 D/U)
CHANNEL = {
    "resolution": 4,
    "upstream": 1.5,
    "downstream": 2.0,
    "width": 3.0,
    "re": 20.0,
    "t_end": 3.0,
    "ramp_time": 0.2,
    "capacity": 1200,
    "snapshots": 6,
}


@pytest.fixture(scope="module")
def channel(tmp_path_factory):
    out = tmp_path_factory.mktemp("channel")
    result = simulate(scenes.build("cylinder", CHANNEL), out_dir=out)
    return out, result


@pytest.fixture(scope="module")
def exported(channel):
    out, _ = channel
    path = export.export_run(out, out / "export" / "channel.h5")
    return path, export.read_trajectories(path)[0]


def _snapshots(out):
    return [io.read_snapshot(p) for p in sorted((out / "snapshots").glob("snap_*.h5"))]


def test_snapshots_carry_the_fields_and_unique_ids(channel):
    out, result = channel
    snaps = _snapshots(out)
    assert len(snaps) >= 5
    for fields, _ in snaps:
        assert set(fields) == {
            "position",
            "velocity",
            "pressure",
            "density",
            "vorticity",
            "kind",
            "id",
        }
        n = len(fields["id"])
        assert all(len(v) == n for v in fields.values())
        assert fields["id"].dtype == np.int32 and fields["kind"].dtype == np.int32
        assert len(np.unique(fields["id"])) == n and fields["id"].min() >= 0
        assert (fields["kind"] != Kind.INACTIVE).all()
        assert np.isfinite(fields["vorticity"]).all()
    # slots were recycled: more ids were given than there were particles at the start
    first = len(snaps[0][0]["id"])
    assert int(result.final.next_id) > first
    assert np.concatenate([f["id"] for f, _ in snaps]).max() >= first


def test_xdmf_describes_every_snapshot_field(channel):
    out, _ = channel
    import xml.etree.ElementTree as ET

    grid = ET.parse(out / "snapshots.xmf").getroot().find("Domain/Grid/Grid")
    attrs = {a.get("Name"): a.find("DataItem") for a in grid.findall("Attribute")}
    assert set(attrs) == {"velocity", "pressure", "density", "vorticity", "kind", "id"}
    assert attrs["id"].get("NumberType") == "Int"
    assert attrs["vorticity"].get("NumberType") == "Float"


def test_export_round_trips_the_snapshots_by_id(channel, exported):
    out, _ = channel
    _, traj = exported
    snaps = _snapshots(out)
    assert traj["position"].shape == (len(snaps), len(traj["id"]), 2)
    assert (np.diff(traj["id"]) > 0).all()
    for t, (fields, attrs) in enumerate(snaps):
        column = np.searchsorted(traj["id"], fields["id"])
        np.testing.assert_array_equal(traj["id"][column], fields["id"])
        assert traj["mask"][t].sum() == len(fields["id"])
        assert traj["time"][t] == attrs["time"] and traj["step"][t] == attrs["step"]
        for name in ("position", "velocity", "pressure", "density", "vorticity", "kind"):
            np.testing.assert_array_equal(traj[name][t, column], fields[name])
        absent = ~traj["mask"][t]
        assert np.isnan(traj["position"][t, absent]).all()
        assert (traj["kind"][t, absent] == Kind.INACTIVE).all()
    np.testing.assert_array_equal(
        traj["history"]["time"], io.read_history(out / "history.h5")["time"]
    )


def test_export_metadata(channel, exported):
    out, result = channel
    path, traj = exported
    attrs = traj["attrs"]
    assert attrs["scene"] == "cylinder"
    assert attrs["params"] == json.loads(json.dumps(result.scene.values))
    assert attrs["dt"] == float(result.scene.params.dt)
    assert attrs["dx"] == result.scene.config.dx
    config = result.scene.config
    np.testing.assert_array_equal(attrs["bounds"], np.transpose([config.lower, config.upper]))
    assert attrs["n_frames"] == len(_snapshots(out)) == len(traj["time"])
    assert attrs["n_particles"] == len(traj["id"])
    with h5py.File(path, "r") as f:
        assert f.attrs["format"] == export.FORMAT and f.attrs["source"] == "run"
        assert json.loads(f.attrs["kinds"])["2"] == "inflow"


def test_an_id_is_one_particle_present_in_consecutive_frames(exported):
    _, traj = exported
    mask = traj["mask"]
    # present from its first frame to its last without a gap: an id is never reused
    first = np.argmax(mask, axis=0)
    last = len(mask) - 1 - np.argmax(mask[::-1], axis=0)
    assert (mask.sum(axis=0) == last - first + 1).all()
    # and it moves as a particle does: by no more than the fastest speed times the frame gap
    x = traj["position"]
    step = np.linalg.norm(np.diff(x, axis=0), axis=-1)
    gap = np.diff(traj["time"])[:, None]
    both = mask[1:] & mask[:-1]
    assert (step[both] <= 3.0 * gap.repeat(mask.shape[1], 1)[both]).all()
    # a spawned particle starts in the inflow buffer
    spawned = traj["id"] >= mask[0].sum()
    assert spawned.any() and (traj["particle_type"][spawned] == Kind.INFLOW).all()


def test_cli_export_writes_the_file_and_refuses_a_non_run_folder(channel, tmp_path, capsys):
    out, _ = channel
    target = tmp_path / "t.h5"
    assert cli.main(["export", str(out), "--out", str(target)]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["out"] == str(target) and report["trajectories"] == 1
    assert h5py.File(target, "r")["00000/position"].shape[0] == len(_snapshots(out))
    assert cli.main(["export", str(tmp_path)]) == 2
    assert "not a run or sweep folder" in capsys.readouterr().err
    assert cli.main(["export", str(out), "--out", str(tmp_path)]) == 2


def test_snapshots_without_ids_are_refused(tmp_path):
    (tmp_path / "summary.json").write_text(json.dumps({"scene": "x", "params": {}, "dt": 0.1}))
    io.write_snapshot(
        tmp_path / "snapshots",
        0,
        step=0,
        time=0.0,
        fields={"position": np.zeros((3, 2)), "kind": np.zeros(3, np.int32)},
    )
    with pytest.raises(export.ExportError, match="no particle ids"):
        export.export_run(tmp_path)


def test_a_sweep_exports_one_group_per_member_with_its_history(tmp_path):
    base = {"nx": 8, "t_end": 0.1}
    (tmp_path / "sweep.json").write_text(
        json.dumps({"scene": "taylor-green", "varied": ["re"], "params": base})
    )
    with (tmp_path / "sweep.csv").open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=["re", "status"])
        writer.writeheader()
        writer.writerows([{"re": 50.0, "status": "ok"}, {"re": 200.0, "status": "ok"}])
    for k in range(2):
        member = tmp_path / "members" / f"{k:03d}"
        member.mkdir(parents=True)
        io.write_history(member / "history.h5", {"time": np.arange(3.0) + k})
    with pytest.warns(UserWarning, match="2 of the 2 sweep members have no snapshots"):
        path = export.export_run(tmp_path)
    trajectories = export.read_trajectories(path)
    assert [t["attrs"]["params"]["re"] for t in trajectories] == [50.0, 200.0]
    assert trajectories[1]["history"]["time"].tolist() == [1.0, 2.0, 3.0]
    built = scenes.build("taylor-green", {**base, "re": 200.0})
    assert trajectories[1]["attrs"]["dt"] == float(built.params.dt)
    assert trajectories[0]["position"].shape == (0, 0, 2)
    with h5py.File(path, "r") as f:
        assert f.attrs["source"] == "sweep" and list(f) == ["00000", "00001"]


def test_taylor_green_snapshot_vorticity_matches_the_exact_field(tmp_path):
    scene = scenes.build("taylor-green", {"nx": 20, "t_end": 0.01, "snapshots": 1})
    simulate(scene, out_dir=tmp_path)
    fields, _ = io.read_snapshot(tmp_path / "snapshots" / "snap_000000.h5")
    x = fields["position"]
    exact = 4 * np.pi * np.cos(2 * np.pi * x[:, 0]) * np.cos(2 * np.pi * x[:, 1])
    error = np.max(np.abs(fields["vorticity"] - exact)) / (4 * np.pi)
    assert error < 0.05
    ids = fields["id"]
    assert sorted(ids.tolist()) == list(range(400))
