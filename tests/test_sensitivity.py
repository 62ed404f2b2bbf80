"""Gradients through the whole simulator: autodiff vs central finite differences (float64) on
short Taylor-Green and cylinder runs, reverse vs forward mode, vmap of grad vs a loop, the
two-level checkpointed rollout vs the plain one, and clear errors for parameters that cannot
or need not be differentiated."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxsph import driver, scenes, sensitivity
from jaxsph.integrate import rollout, rollout_checkpointed

# 10 steps of a 16 x 16 TGV with every differentiable numerical parameter active; tapered
# shifting, the continuous variant: Xu's jumps (last test) would put finite differences at
# the mercy of a neighbour crossing the support within the FD step (measured: 5e-6 for the
# shift coefficient with Xu's weights, 5e-9 tapered)
TGV = {
    "nx": 16,
    "t_end": 0.2,
    "cg_tol": 1e-12,
    "gradient_model": "blend",
    "gradient_blend": 0.7,
    "alpha": 0.05,
    "shifting_taper": True,
}
# a small cylinder over the start of the inflow ramp: no buffer transition happens yet
CYLINDER = {
    "resolution": 5,
    "t_end": 0.5,
    "upstream": 2.0,
    "downstream": 3.0,
    "width": 4.0,
    "cg_tol": 1e-12,
}
FD_TOLERANCE = 1e-6  # measured 3e-9 .. 3e-8


@pytest.fixture(scope="module")
def tgv():
    return scenes.build("taylor-green", TGV)


@pytest.fixture(scope="module")
def tgv_grad(tgv):
    f = sensitivity.output_fn(tgv, "kinetic_energy_decay")
    return f, jax.jit(jax.grad(f))


def test_tgv_gradients_match_finite_differences(tgv):
    wrt = ["re", "alpha", "shift_coefficient", "gradient_blend"]
    result = sensitivity.gradient(tgv, "kinetic_energy_decay", wrt, fd_check=True)
    assert result["status"] == 0
    for name in wrt:
        entry = result["wrt"][name]
        print(name, entry)
        assert entry["rel_diff"] < FD_TOLERANCE, name
    # physics sign: a higher Re (less viscosity) keeps more kinetic energy
    assert result["wrt"]["re"]["autodiff"] > 0


def test_fit_finite_difference_agrees_and_carries_its_error(tgv):
    """The 5-point least-squares FD equals the central one on a smooth run, with a standard
    error far below the derivative; and 2 points reproduce the central difference."""
    central = sensitivity.gradient(tgv, "kinetic_energy_decay", ["re"], fd_check=True)
    fit = sensitivity.gradient(tgv, "kinetic_energy_decay", ["re"], fd_check=True, fd_points=5)
    c, f = central["wrt"]["re"], fit["wrt"]["re"]
    assert c["fd_stderr"] is None and f["fd_stderr"] is not None
    assert f["rel_diff"] < FD_TOLERANCE and f["usable"]
    assert f["fd_stderr"] < 1e-4 * abs(f["fd"])
    assert abs(f["fd"] - c["fd"]) < 1e-6 * abs(c["fd"])


def test_cylinder_gradients_match_finite_differences():
    scene = scenes.build("cylinder", CYLINDER)
    wrt = ["re", "inflow_speed", "alpha"]
    result = sensitivity.gradient(scene, "cd_mean", wrt, fd_check=True)
    assert result["status"] == 0
    for name in wrt:
        entry = result["wrt"][name]
        print(name, entry)
        assert entry["rel_diff"] < FD_TOLERANCE, name


@pytest.mark.integration
def test_cylinder_outputs_equal_the_summary_metrics():
    """The traced outputs (``scenes.cylinder.outputs`` on the rollout's diagnostics) are the
    summary's numbers (the same function on the host history) for the same (unrelabelled)
    rollout. A ``jaxsph run`` relabels its slots between chunks, which changes the pair sums'
    order and so the round-off-level cl_rms of this symmetric flow."""
    scene = scenes.build("cylinder", {**CYLINDER, "re": 30.0, "t_end": 3.0, "ramp_time": 1.0})
    names = ("cd_mean", "cd_viscous_mean", "cl_rms", "cl_amplitude", "wake_length_over_d")
    values, status = jax.jit(sensitivity.outputs_fn(scene, names, checkpoint="none"))(
        sensitivity.base_values(scene, ("re",))
    )
    final, diags, _ = jax.jit(lambda s, p: rollout(scene.config, s, p, scene.n_steps))(
        scene.state, scene.params
    )
    metrics = scene.metrics(scene.state, final, driver.history_dict(diags))
    assert int(status) == 0
    print({k: (float(values[k]), metrics[k]) for k in names})
    for name in names:
        assert float(values[name]) == pytest.approx(float(metrics[name]), rel=1e-9, abs=1e-12), name


def test_tgv_outputs_equal_the_summary_metrics(tgv):
    """Each traced output is the summary metric of the same name."""
    names = ("kinetic_energy_rel_error", "kinetic_energy_decay")
    f = jax.jit(sensitivity.outputs_fn(tgv, names, checkpoint="none"))
    values, status = f(sensitivity.base_values(tgv, ("re",)))
    final, diags, _ = jax.jit(lambda s, p: rollout(tgv.config, s, p, tgv.n_steps))(
        tgv.state, tgv.params
    )
    metrics = tgv.metrics(tgv.state, final, driver.history_dict(diags))
    assert int(status) == 0
    for name in names:
        assert float(values[name]) == pytest.approx(metrics[name], rel=1e-9), name


@pytest.mark.integration
def test_reverse_mode_equals_forward_mode(tgv, tgv_grad):
    f, grad = tgv_grad
    theta = sensitivity.base_values(tgv, ["re", "alpha"])
    reverse = grad(theta)
    forward = jax.jit(jax.jacfwd(f))(theta)
    for name in theta:
        np.testing.assert_allclose(reverse[name], forward[name], rtol=1e-9)


@pytest.mark.integration
def test_lean_nested_checkpoints_give_the_same_gradient(tgv, tgv_grad):
    """Keeping the PPE solutions in the segments changes what is recomputed, not the result."""
    _, grad = tgv_grad
    theta = sensitivity.base_values(tgv, ["re", "alpha"])
    f = sensitivity.output_fn(tgv, "kinetic_energy_decay", checkpoint="nested-lean")
    lean = jax.jit(jax.grad(f))(theta)
    for name, value in grad(theta).items():
        np.testing.assert_allclose(lean[name], value, rtol=1e-9)


@pytest.mark.integration
def test_vmap_of_grad_equals_a_loop_of_grad(tgv_grad):
    _, grad = tgv_grad
    batch = {"re": jnp.asarray([80.0, 120.0]), "alpha": jnp.asarray([0.05, 0.1])}
    batched = jax.jit(jax.vmap(grad))(batch)
    for i in range(2):
        single = grad({k: v[i] for k, v in batch.items()})
        for name in batch:
            np.testing.assert_allclose(batched[name][i], single[name], rtol=1e-9)
    assert not np.isclose(batched["re"][0], batched["re"][1], rtol=1e-3)


@pytest.mark.integration
def test_checkpointed_rollout_equals_plain_rollout(tgv):
    n = tgv.n_steps
    plain, plain_diags, _ = rollout(tgv.config, tgv.state, tgv.params, n)
    nested, nested_diags, taken = rollout_checkpointed(
        tgv.config, tgv.state, tgv.params, n, segment=3
    )  # 4 segments of 3: the last two steps are skipped
    assert taken.shape == (n,) and bool(jnp.all(taken))
    np.testing.assert_array_equal(plain.position, nested.position)
    np.testing.assert_array_equal(plain_diags.kinetic_energy, nested_diags.kinetic_energy)
    assert int(nested.step) == n


def linear_solves(jaxpr) -> int:
    """The ``custom_linear_solve`` equations of a jaxpr and its sub-jaxprs (not those inside a
    solve: ``jsl.cg`` wraps its own)."""
    count = 0
    for eqn in jaxpr.eqns:
        if eqn.primitive.name == "custom_linear_solve":
            count += 1
            continue
        for value in eqn.params.values():
            for sub in value if isinstance(value, (tuple, list)) else (value,):
                sub = getattr(sub, "jaxpr", sub)
                if hasattr(sub, "eqns"):
                    count += linear_solves(sub)
    return count


@pytest.mark.parametrize(
    ("checkpoint", "solves"), [("none", 2), ("step", 2), ("nested", 2), ("nested-lean", 3)]
)
def test_reverse_mode_recomputes_no_ppe_solve_of_a_checkpointed_step(tgv, checkpoint, solves):
    """The gradient of a run solves the PPE of each step forward and adjoint; a checkpointed
    step keeps its solution (``pressure.keep_solutions``), so its recomputation in reverse
    mode solves nothing (3 and 4 solves per step before), and so do the nested mode's
    segments, whose replay then solves nothing either; "nested-lean" keeps no solution in
    its segments, whose replay solves again."""
    f = sensitivity.output_fn(tgv, "kinetic_energy", checkpoint=checkpoint)
    theta = sensitivity.base_values(tgv, ["re"])
    assert linear_solves(jax.make_jaxpr(f)(theta).jaxpr) == 1
    assert linear_solves(jax.make_jaxpr(jax.grad(f))(theta).jaxpr) == solves


@pytest.mark.parametrize(
    ("options", "wrt", "message"),
    [
        ({}, "density", "cannot differentiate with respect to 'density'"),
        ({}, "gradient_blend", "needs gradient_model=blend"),
        ({"shifting": False}, "shift_coefficient", "needs shifting=true"),
        ({}, "inflow_speed", "needs a scene with inflow"),
    ],
)
def test_parameters_without_effect_are_refused(options, wrt, message):
    scene = scenes.build("taylor-green", {"nx": 16, "t_end": 0.02, **options})
    with pytest.raises(scenes.ParameterError, match=message):
        sensitivity.gradient(scene, "kinetic_energy", [wrt])


@pytest.mark.parametrize(
    ("wrt", "message"),
    [
        (["viscosity", "re"], "'viscosity' and 're' cannot be differentiated together: both set"),
        (["re", "alpha", "viscosity"], "'re' and 'viscosity' cannot be differentiated together"),
        (["alpha", "alpha"], "parameter 'alpha' is listed twice"),
    ],
)
def test_parameters_that_write_one_field_are_refused(wrt, message):
    scene = scenes.build("taylor-green", {"nx": 16, "t_end": 0.02})
    with pytest.raises(scenes.ParameterError, match=message):
        sensitivity.gradient(scene, "kinetic_energy_decay", wrt)
    with pytest.raises(scenes.ParameterError, match=message):
        sensitivity.check_parameters(scene, wrt)


def test_every_pair_of_parameters_that_share_a_field_is_refused():
    """``FIELDS`` names the Params field ``apply`` writes for each parameter; every pair that
    shares one is refused, and every other pair is accepted."""
    assert set(sensitivity.FIELDS) == set(sensitivity.PARAMETERS)
    scene = scenes.build("taylor-green", {"nx": 16, "t_end": 0.02})
    theta = sensitivity.base_values(scene)
    for name, field in sensitivity.FIELDS.items():  # apply writes the field FIELDS names
        changed = sensitivity.apply(scene, {name: theta[name] + 1})
        assert float(getattr(changed, field)) != float(getattr(scene.params, field)), name
    names = list(sensitivity.PARAMETERS)
    for i, a in enumerate(names):
        for b in names[i + 1 :]:
            if sensitivity.FIELDS[a] == sensitivity.FIELDS[b]:
                with pytest.raises(scenes.ParameterError, match="cannot be differentiated"):
                    sensitivity.check_names([a, b])
            else:
                sensitivity.check_names([a, b])


def test_unknown_output_is_refused(tgv):
    with pytest.raises(scenes.ParameterError, match="output 'cd_mean' is not available"):
        sensitivity.output_fn(tgv, "cd_mean")


@pytest.mark.integration
def test_calibration_recovers_the_reynolds_number_of_a_target_decay(caplog):
    """Inverse problem: the KE decay of Re 80 is the target; start at Re 120. L-BFGS with its
    line search: measured 5-6 iterations (Adam at a fixed rate oscillated about Re 80 and met
    the tolerance only when it happened to cross it: 34 or more than 50 iterations). Its
    iteration is compiled once (optax's weakly typed state compiled it three times). The scene
    is notebook 04's at its tiny size, whose compiled programs the test run's cache then holds."""
    scene = scenes.build(
        "taylor-green", {"nx": 16, "t_end": 0.2, "cg_tol": 1e-12, "shifting_taper": True}
    )
    f = jax.jit(sensitivity.output_fn(scene, "kinetic_energy_decay"))
    target = float(f({"re": jnp.asarray(80.0)}))
    with jax.log_compiles(True):
        result = sensitivity.calibrate(
            scene, "kinetic_energy_decay", target, ["re"], start={"re": 120.0}
        )
    print("calibration:", result["iterations"], "iterations, Re =", result["theta"]["re"])
    compiled = [r for r in caplog.records if r.getMessage().startswith("Compiling jit(step)")]
    assert len(compiled) == 1
    assert abs(result["value"] / target - 1) < 1e-4
    assert result["theta"]["re"] == pytest.approx(80.0, rel=1e-3)
    assert result["iterations"] <= 12


@pytest.mark.integration
def test_tapered_shifting_keeps_the_run_differentiable_where_xu_shifting_jumps():
    """Xu shifting jumps when a neighbour enters the support, so a run's output is a
    piecewise-smooth function of the parameters: over 41 values of Re in [99, 101], a 23-step
    TGV's KE decay changes between neighbouring samples by up to 3.7-7.2 times its mean change,
    and 11-12 of the 40 differences depart from it by over 10 %. The tapered weights make it
    smooth (the differences vary by 1.5 %, the curvature) and autodiff matches finite
    differences."""
    res = jnp.linspace(99.0, 101.0, 41)
    departure, built = {}, {}
    for taper in (False, True):
        built[taper] = scenes.build(
            "taylor-green",
            {"nx": 24, "t_end": 0.3, "cg_tol": 1e-12, "shifting_taper": taper},
        )
        f = sensitivity.output_fn(built[taper], "kinetic_energy_decay")
        decay = np.asarray(jax.jit(jax.vmap(lambda re, f=f: f({"re": re})))(res))
        change = np.diff(decay)
        departure[taper] = np.abs(change / np.median(change) - 1)
    print("largest departure: Xu", departure[False].max(), "tapered", departure[True].max())
    assert departure[False].max() > 1.0
    assert np.sum(departure[False] > 0.1) >= 3
    assert departure[True].max() < 0.05
    result = sensitivity.gradient(
        built[True], "kinetic_energy_decay", ["re"], fd_check=True, checkpoint="step"
    )
    assert result["wrt"]["re"]["rel_diff"] < FD_TOLERANCE


@pytest.mark.parametrize(
    "entry, x, value, usable, reason",
    [
        ({"autodiff": 0.3, "rel_diff": None}, 100.0, 0.19, True, None),
        ({"autodiff": float("nan"), "rel_diff": None}, 100.0, 0.19, False, "not finite"),
        ({"autodiff": 1.1e215, "rel_diff": None}, 100.0, 2.0, False, "exploded"),
        ({"autodiff": 0.0031, "fd": -0.00067, "rel_diff": 5.6}, 100.0, 1.4, False, "finite"),
        ({"autodiff": -0.0027, "fd": -0.0027, "rel_diff": 5e-7}, 100.0, 1.4, True, None),
        # a fitted FD's own error widens the band: 0.0033 against 0.0030 +- 0.0002 passes,
        # 0.0034 against 0.0030 +- 0 does not, and the reason names the error it allowed for
        (
            {"autodiff": 0.0033, "fd": 0.0030, "fd_stderr": 2e-4, "rel_diff": 0.1},
            100.0,
            0.2,
            True,
            None,
        ),
        (
            {"autodiff": 0.0034, "fd": 0.0030, "fd_stderr": 0.0, "rel_diff": 0.13},
            100.0,
            0.2,
            False,
            "more than 0.1)",
        ),
        (
            {"autodiff": 0.004, "fd": 0.0030, "fd_stderr": 1e-5, "rel_diff": 0.33},
            100.0,
            0.2,
            False,
            "3 standard",
        ),
        ({"autodiff": 1e9, "rel_diff": None}, 0.0, 1.0, True, None),  # x = 0: no elasticity
    ],
)
def test_verdict_refuses_exploded_and_disagreeing_derivatives(entry, x, value, usable, reason):
    got = sensitivity.verdict(entry, x, value)
    assert got["usable"] is usable
    assert (got["reason"] is None) if reason is None else (reason in got["reason"])
