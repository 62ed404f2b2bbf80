"""Health of a run: the step's status bits and the host-side diagnosis of a failure.

Every step ORs bits of ``state.Status`` into ``State.status``; a step is taken only while the
status is 0, so an unhealthy state stays frozen at its failing step. After each chunk the
driver reads the status and, on a failure, ``failure_message`` says what happened, at which
step and time, and where. The bits:

- ``NONFINITE``: a fluid particle's new position or velocity is NaN or Inf (``health_bits``).
  Diagnosis: the first such particle, its position and velocity.
- ``NEIGHBOR_OVERFLOW``: a particle has more neighbours than ``max_neighbors``
  (``neighbors.find_neighbors``). Left automatic (parameter 0), the capacity grows instead
  (``raised_capacities``); set by the user, the run stops.
- ``CELL_OVERFLOW``: a cell of the cell list holds more than ``cell_capacity`` particles
  (``neighbors.find_neighbors``); grows like ``max_neighbors``. Diagnosis: the fullest cell,
  its centre and what it holds (``_fullest_cell``).
- ``CG_NOT_CONVERGED``: the true residual of the pressure solve is above ``CG_FAIL_FACTOR``
  times ``cg_tol``, or not finite (``health_bits``). Diagnosis: step and time.
- ``OUT_OF_DOMAIN``: a fluid particle left the fluid region: beyond a non-periodic side of the
  box, or more than ``ESCAPE_DEPTH`` dx inside a solid (``escaped``, which ``health_bits``
  and the diagnosis share). Diagnosis: the first such particle and where it is.
- ``CAPACITY_OVERFLOW``: an inflow buffer found no free slot for a new particle
  (``boundaries.buffer_transitions``). Diagnosis: step and time.
- ``DENSITY_ERROR``: with ``max_density_error`` > 0, a fluid particle's summation density left
  rho0 by more than it (``health_bits``). Diagnosis: the first such particle.

``state.describe_status`` gives the advice printed for each bit.
"""

from __future__ import annotations

import dataclasses
import math
import re
from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array

from jaxsph.neighbors import cell_coordinates, find_neighbors
from jaxsph.state import Config, Kind, State, Status, describe_status

if TYPE_CHECKING:
    from jaxsph.scenes import Scene

CG_FAIL_FACTOR = 10.0  # flag CG_NOT_CONVERGED when the true residual exceeds this x cg_tol
ESCAPE_DEPTH = 0.5  # dx: how deep inside a solid a fluid particle may sit before it escaped
CAPACITY_LIMIT = 512  # the largest automatic max_neighbors and cell_capacity


def escaped(config: Config, x: Array, fluid: Array):
    """Where fluid particles have left the fluid region: (beyond [n, 2], the bounded axes on
    which x lies outside the box; inside [n, S], deeper than ``ESCAPE_DEPTH`` dx in solid s;
    depth [n, S] in dx, the solids' signed distances, positive inside; S = 0 without walls).
    jax.numpy throughout: the step's health check and the failure diagnosis share it."""
    bounded = jnp.asarray([[not p for p in config.periodic]])
    lower, upper = (jnp.asarray([bound], x.dtype) for bound in (config.lower, config.upper))
    beyond = fluid[:, None] & bounded & ((x < lower) | (x > upper))
    sdfs = [s.sdf(x) for s in (config.solids if config.has_walls else ())]
    sdf = jnp.stack(sdfs, axis=1) if sdfs else jnp.zeros((x.shape[0], 0), x.dtype)
    return beyond, fluid[:, None] & (sdf > ESCAPE_DEPTH * config.dx), sdf / config.dx


@jax.named_scope("diagnostics")
def health_bits(config: Config, state: State, x_new, u_new, residual, density_error) -> Array:
    """Status bits for non-finite values, escaped particles (``escaped``), an unconverged PPE
    and (when ``config.max_density_error`` > 0) a density error above it."""
    fluid = state.is_fluid
    finite = jnp.all(jnp.where(fluid[:, None], jnp.isfinite(x_new) & jnp.isfinite(u_new), True))
    beyond, inside, _ = escaped(config, x_new, fluid)
    outside = jnp.any(beyond) | jnp.any(inside)
    cg_failed = ~(residual <= CG_FAIL_FACTOR * config.cg_tol)  # NaN residual counts as failed
    bits = (
        jnp.where(finite, 0, Status.NONFINITE)
        | jnp.where(outside, Status.OUT_OF_DOMAIN, 0)
        | jnp.where(cg_failed, Status.CG_NOT_CONVERGED, 0)
    )
    if config.max_density_error > 0:
        too_far = density_error > config.max_density_error
        bits = bits | jnp.where(too_far, Status.DENSITY_ERROR, 0)
    return bits.astype(jnp.int32)


def raised_capacities(scene: Scene, state: State) -> list[tuple[str, int]]:
    """(name, new value) of each automatic capacity that ``state``, stopped on a neighbour or
    cell overflow, needs raised: ``max_neighbors`` to 1.15x the state's largest neighbour
    count, ``cell_capacity`` to 1.25x its fullest cell (multiples of 4 and of 1, at most
    ``CAPACITY_LIMIT``). Other failures of the same step are ignored: with incomplete
    neighbour lists they may be its consequences (a CG solve that fails on them), and the
    rerun shows the real ones.

    The counts come from ``find_neighbors`` with doubled capacities (doubled again while those
    overflow too). Empty when the run must stop instead: no overflow, or an overflowing
    capacity that the user set (nonzero parameter) or that is already at the limit.
    """
    status = int(state.status)
    config, limit = scene.config, CAPACITY_LIMIT
    bits = {"max_neighbors": Status.NEIGHBOR_OVERFLOW, "cell_capacity": Status.CELL_OVERFLOW}
    wanted = [name for name, bit in bits.items() if status & bit]
    user_set = [name for name in wanted if scene.values.get(name)]
    if not wanted or user_set or any(getattr(config, name) >= limit for name in wanted):
        return []
    roomy = config
    while True:
        roomy = dataclasses.replace(
            roomy,
            max_neighbors=min(limit, 2 * roomy.max_neighbors),
            cell_capacity=min(limit, 2 * roomy.cell_capacity),
        )
        neighbors = find_neighbors(roomy, state.position, state.active)
        if not int(neighbors.status) or roomy.max_neighbors == roomy.cell_capacity == limit:
            break
    active = np.asarray(state.active)
    largest = int(np.asarray(neighbors.mask).sum(axis=1).max())
    fullest = int(np.bincount(np.asarray(neighbors.cell)[active]).max())
    target = {
        "max_neighbors": 4 * math.ceil(1.15 * largest / 4),
        "cell_capacity": math.ceil(1.25 * fullest),
    }
    least = {"max_neighbors": config.max_neighbors + 4, "cell_capacity": config.cell_capacity + 1}
    return [(name, min(limit, max(target[name], least[name]))) for name in wanted]


def status_message(scene: Scene, state: State, history: dict[str, np.ndarray]) -> str:
    """ "ok" for a healthy final state, else ``failure_message`` for it."""
    if int(state.status) == 0:
        return "ok"
    return failure_message(scene.config, state, history, rest_density=float(scene.params.density))


def failure_message(
    config: Config, state: State, history: dict[str, np.ndarray], *, rest_density: float = 1.0
) -> str:
    """What went wrong, at which step and time, and where (particle index and position)."""
    bad = np.nonzero(history["status"] != 0)[0]
    first = int(bad[0]) if bad.size else len(history["status"]) - 1
    step = first + 1
    t = float(history["time"][first])
    status = int(state.status)
    parts = [f"run stopped at step {step} (t = {t:.6g}): " + "; ".join(describe_status(status))]
    where = _offending_particle(config, state, status, rest_density)
    if where:
        parts.append(where)
    return ". ".join(parts)


def stopped_at(status: str) -> tuple[int, float] | None:
    """(step, time) of a stopped run's status (``failure_message``, also cut short), or None
    for another status."""
    stop = re.match(r"run stopped at step (\d+) \(t = ([0-9.eE+-]+)\)", status)
    return (int(stop[1]), float(stop[2])) if stop else None


def _offending_particle(config: Config, state: State, status: int, rest_density: float) -> str:
    """The first particle that set the failing bit (non-finite, escaped, density error, in
    this order), or the fullest cell on a cell overflow; empty for the other bits."""
    fluid = np.asarray(state.kind) == Kind.FLUID
    x = np.asarray(state.position)
    u = np.asarray(state.velocity)
    bad = np.zeros_like(fluid)
    tests = ()  # escaped's, for an escaped particle
    if status & Status.NONFINITE:
        bad = fluid & ~(np.isfinite(x).all(1) & np.isfinite(u).all(1))
    elif status & Status.OUT_OF_DOMAIN:
        # the step checks the fluid before its buffer transitions: a fluid particle that
        # escaped past the outflow's start is an outflow particle in the returned state
        for candidates in (fluid, np.asarray(state.moving)):
            tests = tuple(map(np.asarray, escaped(config, jnp.asarray(x), jnp.asarray(candidates))))
            bad = tests[0].any(1) | tests[1].any(1)
            if bad.any():
                break
    elif status & Status.DENSITY_ERROR:
        error = np.abs(np.asarray(state.density) / rest_density - 1.0)
        bad = fluid & (error > config.max_density_error)
    elif status & Status.CELL_OVERFLOW:
        return _fullest_cell(config, state)
    if not bad.any():
        return ""
    i = int(np.argmax(bad))
    kind = "" if fluid[i] else f", an {Kind(int(state.kind[i])).name.lower()} particle"
    return (
        f"offending particle: index {i} (1 of {int(bad.sum())}{kind}) at position "
        f"{np.round(x[i], 6).tolist()} with velocity {np.round(u[i], 6).tolist()}"
        + (f", {_where_escaped(config, *tests, i)}" if tests else "")
    )


def _where_escaped(config: Config, beyond, inside, depth, i: int) -> str:
    """Where escaped particle i is (``escaped``'s tests): beyond which side of the box, or how
    deep inside which solid."""
    if beyond[i].any():
        a = int(np.argmax(beyond[i]))
        return f"beyond the box's {'xy'[a]} range [{config.lower[a]:.6g}, {config.upper[a]:.6g}]"
    k = int(np.argmax(inside[i]))
    return f"{depth[i, k]:.3g} dx inside solid {k} ({config.solids[k]})"


def _fullest_cell(config: Config, state: State) -> str:
    """Where the cell list overflowed: the fullest cell, its centre and what it holds."""
    active = np.asarray(state.active)
    cells = np.asarray(cell_coordinates(config, jnp.asarray(state.position)))[active]
    ny = config.cells_per_axis[1]
    ids = cells[:, 0] * ny + cells[:, 1]
    counts = np.bincount(ids)
    fullest = int(np.argmax(counts))
    side = np.asarray(config.box_length) / np.asarray(config.cells_per_axis)
    centre = np.asarray(config.lower) + (np.asarray(divmod(fullest, ny)) + 0.5) * side
    kinds = np.asarray(state.kind)[active][ids == fullest]
    held = ", ".join(
        f"{int(np.sum(kinds == k))} {k.name.lower()}" for k in Kind if np.any(kinds == k)
    )
    return (
        f"fullest cell: {int(counts[fullest])} particles (cell_capacity "
        f"{config.cell_capacity}) centred at {np.round(centre, 4).tolist()} ({held})"
    )
