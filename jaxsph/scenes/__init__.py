"""Scenes: initial conditions, static configuration and metrics of each test case.

Each scene module declares its ``SPEC`` (``spec.SceneSpec``: name, parameters, builder,
presets and, where it has them, differentiable outputs); ``SCENES`` collects them.
"""

from __future__ import annotations

from jaxsph.scenes import cavity, cylinder, poiseuille, taylor_green
from jaxsph.scenes.spec import (
    PRESETS,
    Parameter,
    ParameterError,
    Scene,
    SceneSpec,
    numerics_parameters,
)

SCENES: dict[str, SceneSpec] = {
    module.SPEC.name: module.SPEC for module in (taylor_green, poiseuille, cavity, cylinder)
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


__all__ = [
    "PRESETS",
    "SCENES",
    "Parameter",
    "ParameterError",
    "Scene",
    "SceneSpec",
    "build",
    "get",
    "numerics_parameters",
]
