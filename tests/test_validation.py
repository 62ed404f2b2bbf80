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
    falls at about order 2 (0.29 % -> 0.066 %); the trace factor stalled (0.77 -> 0.55 %)."""
    errors = [
        jaxsph.run("poiseuille", nx=nx).summary["metrics"]["u_linf_error_over_umax"]
        for nx in (20, 40)
    ]
    assert errors[0] / errors[1] > 2**1.5


def test_lid_driven_cavity_re100_nx50():
    m = jaxsph.run("lid-driven-cavity", nx=50).summary["metrics"]
    assert m["ghia_u_rms"] <= 0.03 and m["ghia_v_rms"] <= 0.03
