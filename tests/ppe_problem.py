"""A scene's PPE pieces on a jittered arrangement, shared by the pressure and multigrid tests."""

import types

import jax
import jax.numpy as jnp
import numpy as np

from jaxsph import operators, scenes
from jaxsph.integrate import particle_volume
from jaxsph.neighbors import find_neighbors


def jittered_ppe(name: str, values: dict, *, seed: int) -> types.SimpleNamespace:
    """Scene ``name`` with its fluid jittered by up to 0.15 dx: the scene, the jittered state,
    its neighbours, pairs, volumes and Laplacian coefficients (computed in one jitted call:
    op by op, the first such fixture compiled every primitive on its own, 10-18 s)."""
    scene = scenes.build(name, values)
    state, config = scene.state, scene.config
    rng = np.random.default_rng(seed)
    jitter = rng.uniform(-0.15, 0.15, state.position.shape) * config.dx
    x = jnp.where(state.is_fluid[:, None], state.position + jitter, state.position)
    state = state.__class__(**{**state.__dict__, "position": x})

    @jax.jit
    def pieces(state):
        nbrs = find_neighbors(config, state.position, state.active)
        pairs = operators.pair_geometry(config, state.position, nbrs)
        rho = operators.summation_density(config, pairs, state.mass, state.active)
        volume, _ = particle_volume(config, state, rho, scene.params)
        return nbrs, pairs, volume, operators.laplacian_coefficients(config, pairs, volume)

    nbrs, pairs, volume, coeff = pieces(state)
    return types.SimpleNamespace(
        scene=scene, state=state, nbrs=nbrs, pairs=pairs, volume=volume, coeff=coeff
    )
