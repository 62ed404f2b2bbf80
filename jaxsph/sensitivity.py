"""Differentiable outputs of a scene: functions from parameters to scalars, for jax.grad,
jax.jacfwd, jax.vmap and jax.jit.

``output_fn(scene, of)`` returns ``f(theta) -> value``, where ``theta`` is a dict of 0-d
arrays keyed by the names in ``PARAMETERS`` (a pytree; ``base_values(scene)`` gives the
scene's own values). ``f`` writes theta into the scene's ``Params``, rolls the scene out for its
``n_steps`` steps and computes the output from the final state and the per-step diagnostics
with jax.numpy. The time step and the number of steps are those of the built scene: they are
fixed numbers of the program, not functions of theta (a different Re would otherwise change
the step count, a discrete event), so finite differences of ``f`` compare like with like.

Reverse mode runs through ``integrate.rollout_checkpointed`` by default (two-level
checkpointing: memory ~ 2 sqrt(n_steps) states plus one PPE solution per step, about one
extra forward pass of compute without a PPE solve). The PPE is solved by CG; its gradient is
a second CG solve with the transposed (same, symmetric) operator, exact to the CG tolerance.
A checkpointed step keeps its PPE solution, so the step recomputed in reverse mode does not
solve the PPE again. Neighbour lists, shifting caps and buffer transitions are piecewise
constant in theta: the gradient is the derivative of the smooth branch the run is on, and it
agrees with finite differences only while a perturbation of theta does not change those
discrete events (short horizons; see experiments/studies/gradient_horizon.py for long ones).

Outputs (``OUTPUTS``): every scene has ``kinetic_energy`` (final fluid kinetic energy,
sum m |u|^2 / 2, summed in float64: ``scenes.taylor_green.kinetic_energy``). A scene whose
``SceneSpec`` has an ``outputs`` function adds its outputs, the function that also gives its
summary's metrics: taylor-green ``kinetic_energy_decay`` and ``kinetic_energy_rel_error``
(``scenes.taylor_green.outputs``); cylinder the drag and lift statistics, ``strouhal`` (the
soft-argmax estimator of ``diagnostics.strouhal_number``, smooth in the lift signal) and
``wake_length_over_d`` (smooth in the velocities while the crossing stays between the same
two bins, NaN without one; ``scenes.cylinder.outputs``).
"""

from __future__ import annotations

import functools
from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from jaxsph import ensemble, scenes
from jaxsph.integrate import rollout, rollout_checkpointed
from jaxsph.scenes import ParameterError, Scene
from jaxsph.scenes.taylor_green import kinetic_energy
from jaxsph.state import Params

PARAMETERS = {
    "re": "Reynolds number; sets viscosity = nu0 re0 / re (nu0, re0: the scene's values)",
    "viscosity": "kinematic viscosity nu",
    "inflow_speed": "mean inflow speed U of a channel with buffers (cylinder)",
    "alpha": "density-relaxation coefficient of the PPE (seed Eq. 1)",
    "shift_coefficient": "Xu et al. 2009 shifting coefficient C (needs shifting=true)",
    "gradient_blend": "pressure-gradient blend b, 0 = sum, 1 = corrected (needs "
    "gradient_model=blend)",
}
# the Params field each parameter writes (``apply``); two parameters that write one field
# cannot be differentiated together (the last one written would win, the other's gradient 0)
FIELDS = {
    "re": "viscosity",
    "viscosity": "viscosity",
    "inflow_speed": "inflow_speed",
    "alpha": "alpha",
    "shift_coefficient": "shift_coefficient",
    "gradient_blend": "gradient_blend",
}
CHECKPOINT_MODES = ("nested", "nested-lean", "step", "none")


OUTPUTS = {name: ("kinetic_energy", *spec.output_names) for name, spec in scenes.SCENES.items()}


def check_names(names) -> None:
    """Raise ``ParameterError`` for names that are unknown, repeated, or that write the same
    ``Params`` field as another name (``FIELDS``: re and viscosity both set the viscosity)."""
    writer = {}
    for name in names:
        if name not in PARAMETERS:
            raise ParameterError(
                f"cannot differentiate with respect to '{name}'; differentiable parameters: "
                f"{', '.join(PARAMETERS)}"
            )
        if name in writer.values():
            raise ParameterError(f"parameter '{name}' is listed twice")
        field = FIELDS[name]
        if field in writer:
            raise ParameterError(
                f"parameters '{writer[field]}' and '{name}' cannot be differentiated together: "
                f"both set the {field}; choose one of them"
            )
        writer[field] = name


def check_parameters(scene: Scene, names) -> None:
    """Raise ``ParameterError`` for names that are unknown, repeated, write the same field as
    another name (``check_names``) or have no effect in ``scene``."""
    check_names(names)
    config = scene.config
    inert = {
        "shift_coefficient": (not config.shifting, "shifting=true"),
        "gradient_blend": (config.gradient_model != "blend", "gradient_model=blend"),
        "inflow_speed": (config.buffers is None, "a scene with inflow (cylinder)"),
    }
    for name in names:
        if name in inert and inert[name][0]:
            raise ParameterError(
                f"parameter '{name}' has no effect in this configuration; it needs {inert[name][1]}"
            )


def check_output(scene: Scene, of: str) -> None:
    """Raise ``ParameterError`` unless ``of`` is one of the outputs of ``scene`` (``OUTPUTS``)."""
    allowed = OUTPUTS.get(scene.name, ("kinetic_energy",))
    if of not in allowed:
        raise ParameterError(
            f"output '{of}' is not available for scene '{scene.name}'; one of {', '.join(allowed)}"
        )


def base_values(scene: Scene, names=tuple(PARAMETERS)) -> dict[str, jax.Array]:
    """The scene's own values of the differentiable parameters ``names``."""
    p = scene.params
    table = {
        "re": jnp.asarray(scene.values["re"], dtype=p.viscosity.dtype),
        "viscosity": p.viscosity,
        "inflow_speed": p.inflow_speed,
        "alpha": p.alpha,
        "shift_coefficient": p.shift_coefficient,
        "gradient_blend": p.gradient_blend,
    }
    return {name: table[name] for name in names}


def apply(scene: Scene, theta: dict) -> Params:
    """The scene's Params with the values in ``theta`` substituted (differentiably)."""
    params = scene.params
    for name, value in theta.items():
        value = jnp.asarray(value, dtype=params.viscosity.dtype)
        if name == "re":
            value = scene.params.viscosity * scene.values["re"] / value
        params = eqx.tree_at(lambda q, n=FIELDS[name]: getattr(q, n), params, value)
    return params


def outputs_fn(
    scene: Scene, names, *, checkpoint: str = "nested"
) -> Callable[[dict], tuple[dict, jax.Array]]:
    """``f(theta) -> ({output: value}, status)`` for the outputs ``names`` of ``scene``.

    ``checkpoint`` (reverse mode; ``integrate.rollout_checkpointed``): "nested" (two-level:
    about 2 sqrt(n) states and one PPE solution per step), "nested-lean" (two-level, O(sqrt n)
    memory: the replay of each segment solves its PPEs again), "step" (one state per step) or
    "none" (every intermediate is kept; fastest for short runs).
    """
    for of in names:
        check_output(scene, of)
    if checkpoint not in CHECKPOINT_MODES:
        raise ParameterError(f"checkpoint must be one of {', '.join(CHECKPOINT_MODES)}")
    extra = scenes.get(scene.name).outputs if scene.name in scenes.SCENES else None

    def f(theta: dict):
        params = apply(scene, theta)
        run = (scene.config, scene.state, params, scene.n_steps)
        if checkpoint.startswith("nested"):
            final, diags, _ = rollout_checkpointed(*run, keep_solutions=checkpoint == "nested")
        else:
            final, diags, _ = rollout(*run, checkpoint=checkpoint == "step")
        out = {"kinetic_energy": kinetic_energy(final)}
        if extra is not None:
            out.update(extra(scene, scene.state, final, diags.series(), params))
        return {k: out[k] for k in names}, final.status

    return f


def output_fn(scene: Scene, of: str, *, checkpoint: str = "nested") -> Callable[[dict], jax.Array]:
    """``f(theta) -> value`` of one output: the function to pass to ``jax.grad``."""
    f = outputs_fn(scene, (of,), checkpoint=checkpoint)
    return lambda theta: f(theta)[0][of]


# a derivative is refused as exploded where it is not finite or its elasticity |p/J dJ/dp|
# exceeds this (physical elasticities of the scenes' outputs are O(0.01-10)), and as wrong where
# it differs from the finite difference by more than MAX_REL_DIFF
MAX_ELASTICITY = 1e6
MAX_REL_DIFF = 0.1


def gradient(
    scene: Scene,
    of: str,
    wrt,
    *,
    fd_check: bool = False,
    fd_step: float = 1e-4,
    fd_points: int = 2,
    checkpoint: str = "nested",
    max_rel_diff: float = MAX_REL_DIFF,
) -> dict:
    """Value of ``of`` and its gradient with respect to ``wrt``, optionally checked by FD.

    The finite difference is the least-squares slope of f over ``fd_points`` equally spaced
    values in [x - e, x + e], ``e = fd_step |x|`` (``fd_step`` if x = 0), one parameter at a
    time (``ensemble.slope_fit``, its members vmapped). Two points give the central difference
    ``(f(x + e) - f(x - e)) / 2e``; more give the slope's standard error ``fd_stderr``, for
    outputs whose round-off-seeded scatter swamps a two-point difference at a small step
    (docs/validation/gradients.md, "Gradient checks"). Each derivative gets a verdict,
    ``usable``: False where it is not finite, where its elasticity ``|x/J dJ/dx|`` exceeds
    ``MAX_ELASTICITY`` (an exploded tangent: the run is past the horizon of a plain derivative,
    ``jaxsph.lyapunov``), or, with ``fd_check``, where ``|autodiff - fd|`` exceeds
    ``max_rel_diff |fd| + 3 fd_stderr``; ``reason`` says which.

    Returns:
        ``{"of", "value", "status", "wrt": {name: {"autodiff", "fd", "fd_stderr", "rel_diff",
        "usable", "reason"}}}``, with ``rel_diff = |autodiff - fd| / max(|fd|, tiny)`` (None
        without ``fd_check``; ``fd_stderr`` None with two points).
    """
    wrt = list(wrt)
    if not (isinstance(fd_points, int) and fd_points >= 2):
        raise ParameterError(f"fd_points must be an integer >= 2; got {fd_points!r}")
    check_parameters(scene, wrt)
    check_output(scene, of)
    theta = base_values(scene, wrt)
    f = outputs_fn(scene, (of,), checkpoint=checkpoint)

    def scalar(th):
        out, status = f(th)
        return out[of], status

    (value, status), grads = jax.jit(jax.value_and_grad(scalar, has_aux=True))(theta)
    result = {"of": of, "value": float(value), "status": int(status), "wrt": {}}
    # one program for every parameter's members: theta keeps its structure, one leaf varies
    batched = jax.jit(jax.vmap(lambda th: scalar(th)[0]))
    for name in wrt:
        entry = {"autodiff": float(grads[name]), "fd": None, "fd_stderr": None, "rel_diff": None}
        if fd_check:
            entry.update(finite_difference(batched, theta, name, fd_step, fd_points))
            tiny = np.finfo(np.float64).tiny
            entry["rel_diff"] = abs(entry["autodiff"] - entry["fd"]) / max(abs(entry["fd"]), tiny)
        entry.update(verdict(entry, float(theta[name]), result["value"], max_rel_diff))
        result["wrt"][name] = entry
    return result


def verdict(entry: dict, x: float, value: float, max_rel_diff: float = MAX_REL_DIFF) -> dict:
    """``{"usable", "reason"}`` of one derivative ``entry`` (see ``gradient``) at parameter
    value ``x`` and output value ``value``."""
    d = entry["autodiff"]
    if not np.isfinite(d):
        return {"usable": False, "reason": "not finite"}
    elasticity = abs(d * x / value) if x != 0 and value != 0 else 0.0
    if elasticity > MAX_ELASTICITY:
        return {"usable": False, "reason": f"exploded: elasticity |x/J dJ/dx| = {elasticity:.2g}"}
    if entry.get("rel_diff") is not None:
        fd, stderr = entry["fd"], entry.get("fd_stderr") or 0.0
        if abs(d - fd) > max_rel_diff * abs(fd) + 3.0 * stderr:
            allowed = f"more than {max_rel_diff:g}" + (
                f" plus 3 standard errors of the FD slope ({stderr:.2g})" if stderr else ""
            )
            return {
                "usable": False,
                "reason": f"differs from the finite difference by {entry['rel_diff']:.2g} "
                f"(relative; {allowed})",
            }
    return {"usable": True, "reason": None}


def finite_difference(batched, theta: dict, name: str, step: float, points: int) -> dict:
    """``{"fd", "fd_stderr"}``: the least-squares slope of the output over ``points`` values of
    ``theta[name]`` spread evenly over x +- e, ``e = step |x|`` (``step`` at x = 0), the others
    held; ``batched`` maps a batch of thetas to the outputs (one vmapped program). Two points:
    the central difference, no error."""
    x = float(theta[name])
    e = step * abs(x) if x != 0 else step
    values = np.linspace(x - e, x + e, points)
    batch = {k: jnp.broadcast_to(v, (points, *jnp.shape(v))) for k, v in theta.items()}
    batch[name] = jnp.asarray(values, theta[name].dtype)
    f = np.asarray(batched(batch), dtype=np.float64)
    if points == 2:
        return {"fd": float(f[1] - f[0]) / (2 * e), "fd_stderr": None}
    fit = ensemble.slope_fit(values, f)
    return {"fd": fit["derivative"], "fd_stderr": fit["stderr"]}


def calibrate(
    scene: Scene,
    of: str,
    target: float,
    wrt,
    *,
    start: dict | None = None,
    learning_rate: float | None = None,
    iterations: int = 50,
    tolerance: float = 1e-4,
    checkpoint: str = "nested",
) -> dict:
    """Find parameters ``wrt`` for which output ``of`` equals ``target`` (optax L-BFGS).

    Minimises ``(f(theta) / target - 1)^2`` over ``log theta`` (the parameters stay positive
    and the step is relative) with L-BFGS and its zoom line search (Nocedal & Wright 2006,
    Algs. 7.5, 3.5 and 3.6), from ``start`` (default: the scene's values), until the relative
    mismatch is below ``tolerance`` or after ``iterations`` iterations (each one gradient
    and a few line-search evaluations, all compiled together). ``learning_rate``: a fixed
    step scale in place of the line search (None: the line search).

    Returns:
        ``{"theta": {name: value}, "value", "iterations", "history": [{"theta", "value"}]}``.
    """
    import optax

    wrt = list(wrt)
    check_parameters(scene, wrt)
    check_output(scene, of)
    theta = base_values(scene, wrt) | {k: jnp.asarray(v) for k, v in (start or {}).items()}
    for name, value in theta.items():
        if not float(value) > 0:
            raise ParameterError(f"calibrate needs a positive start for '{name}'; got {value}")
    f = output_fn(scene, of, checkpoint=checkpoint)

    def loss(log_theta):
        value = f({k: jnp.exp(v) for k, v in log_theta.items()})
        return (value / target - 1.0) ** 2, value

    def mismatch(log_theta):
        return loss(log_theta)[0]

    optimizer = optax.lbfgs(learning_rate=learning_rate)

    @jax.jit
    def step(log_theta, state):
        (squared, value), grads = jax.value_and_grad(loss, has_aux=True)(log_theta)
        updates, state = optimizer.update(
            grads, state, log_theta, value=squared, grad=grads, value_fn=mismatch
        )
        return optax.apply_updates(log_theta, updates), state, value

    # strongly typed carry: optax's state holds weakly typed scalars that the first updates
    # make strong, and each change of type compiled ``step`` again (3 compilations, 19 s each,
    # for the 16 x 16 TGV of the tests)
    strong = functools.partial(jax.tree.map, lambda x: jnp.asarray(x, dtype=x.dtype))
    log_theta = strong({k: jnp.log(v) for k, v in theta.items()})
    state = strong(optimizer.init(log_theta))
    history = []
    for _ in range(iterations + 1):
        new_theta, new_state, value = step(log_theta, state)
        history.append(
            {"theta": {k: float(jnp.exp(v)) for k, v in log_theta.items()}, "value": float(value)}
        )
        if abs(float(value) / target - 1.0) < tolerance:
            break
        log_theta, state = new_theta, new_state
    return {
        "theta": history[-1]["theta"],
        "value": history[-1]["value"],
        "iterations": len(history) - 1,
        "history": history,
    }
