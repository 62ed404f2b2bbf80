"""Full-size validations of the ISPH core (opt in: ``pytest -m slow``): the Taylor-Green vortex
at Re 100 and its convergence, Poiseuille flow and the lid-driven cavity against Ghia et al.
(1982). The measured values are in docs/validation/core.md."""

import pytest

import jaxsph

pytestmark = pytest.mark.slow


def test_taylor_green_re100_nx50():
    m = jaxsph.run("taylor-green", nx=50, t_end=1.0).summary["metrics"]
    assert m["u_max_rel_error"] <= 0.01


def test_taylor_green_converges():
    errors = [
        jaxsph.run("taylor-green", nx=nx, t_end=1.0).summary["metrics"]["velocity_l2_rel_error"]
        for nx in (25, 100)
    ]
    assert errors[1] < errors[0] / 2


@pytest.mark.parametrize("t_end", [1.0, 10.0])
def test_poiseuille_proper_no_slip(t_end):
    m = jaxsph.run("poiseuille", nx=20, t_end=t_end).summary["metrics"]
    assert m["u_linf_error_over_umax"] <= 0.005  # 0.26 % and 0.29 % (docs/validation/core.md)


def test_poiseuille_steady_error_converges_at_second_order():
    """The tensor-renormalised Laplacian keeps the sheared rows' curvature, so the steady error
    falls at about order 2 (0.29 % -> 0.065 %); the trace factor stalled (0.76 -> 0.54 %)."""
    errors = [
        jaxsph.run("poiseuille", nx=nx).summary["metrics"]["u_linf_error_over_umax"]
        for nx in (20, 40)
    ]
    assert errors[0] / errors[1] > 2**1.5


def test_lid_driven_cavity_re100_nx50():
    m = jaxsph.run("lid-driven-cavity", nx=50).summary["metrics"]
    assert m["ghia_u_rms"] <= 0.03 and m["ghia_v_rms"] <= 0.03


def test_cylinder_steady_wake_converges_in_dt_with_the_residual_feedback():
    """With the divergence a projection leaves fed back over tau = residual_cfl h / U and the
    default Fickian shift (never capped), halving dt from the default cfl moves the D/dx 8,
    Re 40 wake by 0.8 % and its drag by 0.01 % (docs/validation/cylinder.md, "Feeding back
    what the projection leaves"); the classic step (residual_cfl 0) shortens it by 3-4 %."""
    values = {"resolution": 8, "re": 40, "t_end": 40.0, "average_window": 10.0}
    runs = {
        (cfl, tau): jaxsph.run("cylinder", **values, cfl=cfl, residual_cfl=tau).summary["metrics"]
        for cfl, tau in ((0.25, 0.25), (0.125, 0.25), (0.125, 0.0))
    }
    fed, half, classic = runs[0.25, 0.25], runs[0.125, 0.25], runs[0.125, 0.0]
    wake = half["wake_length_over_d"] / fed["wake_length_over_d"]
    assert abs(wake - 1) < 0.015
    assert abs(half["cd_mean"] / fed["cd_mean"] - 1) < 0.003
    assert classic["wake_length_over_d"] / fed["wake_length_over_d"] < 0.985
