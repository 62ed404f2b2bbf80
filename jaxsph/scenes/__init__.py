"""Scenes: initial conditions, static configuration and metrics of each test case."""

from __future__ import annotations

from jaxsph.scenes import cavity, cylinder, poiseuille, taylor_green
from jaxsph.scenes._spec import (
    PRESETS,
    Parameter,
    ParameterError,
    Scene,
    SceneSpec,
    numerics_parameters,
)

SCENES: dict[str, SceneSpec] = {
    "taylor-green": SceneSpec(
        name="taylor-green",
        doc="Taylor-Green vortex in the unit periodic box (U = 1); analytic decay",
        parameters=numerics_parameters(
            nx=50,
            nx_min=8,
            re=100.0,
            t_end=1.0,
            shifting=True,
            no_slip=False,
            preconditioner="auto",
        ),
        build=taylor_green.build,
    ),
    "poiseuille": SceneSpec(
        name="poiseuille",
        doc="body-force-driven channel between no-slip walls, from rest; series solution",
        parameters=numerics_parameters(
            nx=20, nx_min=6, re=10.0, t_end=10.0, shifting=False, no_slip=True
        ),
        build=poiseuille.build,
    ),
    "lid-driven-cavity": SceneSpec(
        name="lid-driven-cavity",
        doc="unit square cavity with a moving lid; Ghia et al. 1982 centreline data at Re 100",
        parameters=numerics_parameters(
            nx=50,
            nx_min=10,
            re=100.0,
            t_end=20.0,
            shifting=True,
            no_slip=True,
            preconditioner="multigrid",
        ),
        build=cavity.build,
    ),
    "cylinder": SceneSpec(
        name="cylinder",
        doc="flow past a cylinder in a channel with inflow/outflow buffers (the seed paper)",
        parameters=cylinder.parameters(),
        build=cylinder.build,
        # The shared fast (float32, cfl 0.5, first-order shift transfer) stopped the cylinder
        # at D/dx 5 (Re 40 and 100: a particle inside the body) and 6 (Re 100: CG short of its
        # tolerance); float32 alone finished every run of both trades, at 0.63x the cost per
        # step (Re 100, D/dx 8, interleaved), St within 3 % of the defaults' (docs/speed.md,
        # "The trade for the cylinder at Re 100")
        presets={"fast": {"precision": "float32"}},
    ),
}


def get(name: str) -> SceneSpec:
    """The scene called ``name``; unknown names are a ``ParameterError`` listing the scenes."""
    if name not in SCENES:
        raise ParameterError(f"unknown scene '{name}'; available: {', '.join(SCENES)}")
    return SCENES[name]


def build(name: str, overrides: dict | None = None) -> Scene:
    """Resolve and validate parameters, then build the scene (nothing is compiled yet)."""
    spec = get(name)
    return spec.build(spec.resolve(overrides))


__all__ = ["PRESETS", "SCENES", "Parameter", "ParameterError", "Scene", "SceneSpec", "build", "get"]
