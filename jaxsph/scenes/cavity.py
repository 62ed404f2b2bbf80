"""Lid-driven cavity: unit square, lid (top wall) moving at U = 1, Re = U L / nu.

Wall particles fill one kernel support outside the square on every side; those above the
square (y > 1, 0 < x < 1) carry the lid velocity. Scored against the Ghia, Ghia & Shin (1982)
centreline profiles for the run's Re where the paper tabulates it (``GHIA_RE``: 100, 400, 1000,
3200, 5000, 7500, 10000; data shipped in ``jaxsph/data``); at any other Re the metrics are null
with the reason, and a ``MeasurementWarning`` says so.
"""

from __future__ import annotations

import csv
import functools
import importlib.resources
import warnings

import numpy as np

from jaxsph.boundaries import BoxExterior
from jaxsph.diagnostics import MeasurementWarning, sph_interpolate
from jaxsph.scenes._build import initial_state, lattice_mass, wall_layers
from jaxsph.scenes.spec import (
    Parameter,
    Scene,
    SceneSpec,
    checked_capacity,
    lattice,
    make_config,
    numerics_parameters,
    scene_params,
    support_radius,
)
from jaxsph.state import Kind

# the Reynolds numbers of Ghia, Ghia & Shin (1982), Tables I and II
GHIA_RE = (100, 400, 1000, 3200, 5000, 7500, 10000)
GHIA_METRICS = ("ghia_u_rms", "ghia_u_max_abs", "ghia_v_rms", "ghia_v_max_abs")


def parameters() -> tuple[Parameter, ...]:
    """The scene's parameters: the shared numerical ones with this scene's defaults."""
    return numerics_parameters(
        nx=50,
        nx_min=10,
        re=100.0,
        t_end=20.0,
        shifting=True,
        no_slip=True,
        preconditioner="multigrid",
    )


def build(values: dict) -> Scene:
    """The fluid square at rest inside one support of wall particles, the top ones moving."""
    nx, re = values["nx"], values["re"]
    dx = 1.0 / nx
    layers = wall_layers(support_radius(values, dx), dx)
    outer = lattice(nx + 2 * layers, nx + 2 * layers, dx, origin=(-layers * dx, -layers * dx))
    inside = np.all((outer > 0) & (outer < 1), axis=1)
    fluid, walls = outer[inside], outer[~inside]
    # the lid spans 0 < x < 1; the corner blocks above it belong to the side walls (at rest)
    on_lid = (walls[:, 1] > 1.0) & (walls[:, 0] > 0.0) & (walls[:, 0] < 1.0)
    wall_velocity = np.where(on_lid[:, None], [[1.0, 0.0]], [[0.0, 0.0]])
    position = np.concatenate([fluid, walls])
    velocity = np.concatenate([np.zeros_like(fluid), wall_velocity])
    kind = np.concatenate([np.full(len(fluid), Kind.FLUID), np.full(len(walls), Kind.WALL)])
    viscosity = 1.0 / re
    config = make_config(
        values,
        capacity=checked_capacity(values, len(position)),
        dx=dx,
        u_ref=1.0,
        viscosity=viscosity,
        lower=(-layers * dx, -layers * dx),
        upper=(1.0 + layers * dx, 1.0 + layers * dx),
        periodic=(False, False),
        solids=(BoxExterior(lower=(0.0, 0.0), upper=(1.0, 1.0)),),
    )
    state = initial_state(
        config, position=position, velocity=velocity, kind=kind, mass=lattice_mass(config, 1.0)
    )
    params, n_steps, limits = scene_params(values, config, viscosity=viscosity, u_ref=1.0)
    score = functools.partial(metrics, h=config.h, kernel=config.kernel, re=re)
    return Scene("lid-driven-cavity", values, config, params, state, n_steps, limits, score)


def ghia_table(re: float | int) -> int | None:
    """The Re of the Ghia et al. (1982) table for a run at ``re``: ``re`` itself where the
    paper tabulates it (``GHIA_RE``), else None."""
    return int(re) if float(re) in GHIA_RE else None


def ghia_profiles(re: float | int = 100.0) -> dict[str, np.ndarray]:
    """Ghia et al. (1982) centreline data at Re ``re``: u(y) at x = 1/2 and v(x) at y = 1/2,
    sorted by the coordinate, without the entries marked as misprints (``jaxsph/data``).

    Raises:
        ValueError: if the paper has no table for ``re`` (``GHIA_RE``).
    """
    table = ghia_table(re)
    if table is None:
        raise ValueError(f"no Ghia et al. (1982) table for Re {re:g}; tables: {GHIA_RE}")
    out = {}
    for name, coord, value in (("u", "y", "u_over_Ulid"), ("v", "x", "v_over_Ulid")):
        text = importlib.resources.files("jaxsph").joinpath(f"data/ghia_re{table}_{name}.csv")
        with text.open() as f:
            rows = [r for r in csv.DictReader(f) if not r["status"].startswith("misprint")]
        pts = np.array([[float(r[coord]), float(r[value])] for r in rows])
        out[name] = pts[np.argsort(pts[:, 0])]
    return out


def metrics(initial, final, history: dict, *, h, kernel, re: float | int = 100.0) -> dict:
    """RMS and largest deviation from Ghia et al. (1982) along both centrelines (interior
    points only), against the table for ``re``, named in ``ghia_reference``. Where the paper has
    no table for ``re`` the four numbers are None, ``ghia_not_scored`` says why and a
    ``MeasurementWarning`` says so."""
    table = ghia_table(re)
    if table is None:
        reason = (
            f"not scored: Ghia et al. (1982) tabulate Re {', '.join(map(str, GHIA_RE))}, "
            f"not Re {re:g}"
        )
        warnings.warn(f"lid-driven-cavity: {reason}", MeasurementWarning, stacklevel=2)
        return {**dict.fromkeys(GHIA_METRICS), "ghia_reference": None, "ghia_not_scored": reason}
    fluid = np.asarray(final.kind) == Kind.FLUID
    x = np.asarray(final.position, dtype=np.float64)[fluid]
    u = np.asarray(final.velocity, dtype=np.float64)[fluid]
    volume = (np.asarray(final.mass) / np.asarray(final.density))[fluid]
    ref = ghia_profiles(table)
    out = {}
    for name, component in (("u", 0), ("v", 1)):
        coord, value = ref[name][1:-1, 0], ref[name][1:-1, 1]  # drop the wall points
        probes = np.stack([np.full_like(coord, 0.5), coord], 1)
        if name == "v":
            probes = probes[:, ::-1]
        sim = sph_interpolate(x, u, volume, probes, h=h, kernel=kernel)[0][:, component]
        out[f"ghia_{name}_rms"] = float(np.sqrt(np.mean((sim - value) ** 2)))
        out[f"ghia_{name}_max_abs"] = float(np.max(np.abs(sim - value)))
    out["ghia_reference"] = f"Ghia, Ghia & Shin 1982, Re {table}"
    return out


SPEC = SceneSpec(
    name="lid-driven-cavity",
    doc="unit square cavity with a moving lid; scored against Ghia et al. 1982 centreline data "
    "at Re 100, 400, 1000, 3200, 5000, 7500 or 10000",
    parameters=parameters(),
    build=build,
)
