"""Smoothing kernels: normalisation, compact support, analytic derivative, monotonicity and
the discrete partition of unity on a square lattice."""

from fractions import Fraction

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxsph  # noqa: F401  (enables float64)
from jaxsph.kernels import KERNELS

# a round smoothing length, the one of dx = 0.05 at h/dx = 1.3, and an awkward one
H_VALUES = (1.0, 0.065, 0.37)

kernel_param = pytest.mark.parametrize("kernel", list(KERNELS.values()), ids=list(KERNELS))


def _first_r_outside(kernel, h: float) -> float:
    """Smallest float64 r with r >= support * h in exact arithmetic."""
    r = kernel.support * h
    if Fraction(r) < Fraction(kernel.support) * Fraction(h):
        r = float(np.nextafter(r, np.inf))
    return r


def test_every_kernel_is_float64_and_registered_by_name():
    assert set(KERNELS) == {"wendland_c2", "cubic_spline", "quintic_spline"}
    for name, kernel in KERNELS.items():
        assert kernel.name == name
        assert kernel.w(jnp.asarray(0.3), 1.0).dtype == jnp.float64


@kernel_param
@pytest.mark.parametrize("h", H_VALUES)
def test_integral_over_the_plane_is_one(kernel, h):
    # Gauss-Legendre on each unit interval of q: the kernels are piecewise polynomials with
    # breaks at integer q, so this quadrature is exact up to rounding.
    nodes, weights = np.polynomial.legendre.leggauss(64)
    segments = int(round(kernel.support))
    r_all, w_all = [], []
    for s in range(segments):
        a, b = s * h, (s + 1) * h
        r_all.append(0.5 * (b - a) * nodes + 0.5 * (a + b))
        w_all.append(0.5 * (b - a) * weights)
    r = np.concatenate(r_all)
    quad = np.concatenate(w_all)
    w = np.asarray(kernel.w(jnp.asarray(r), h))
    integral = 2.0 * np.pi * np.sum(quad * w * r)
    assert integral == pytest.approx(1.0, abs=1e-6)


@kernel_param
@pytest.mark.parametrize("h", H_VALUES)
def test_compact_support(kernel, h):
    edge = _first_r_outside(kernel, h)
    outside = jnp.asarray([edge, edge * (1 + 1e-12), 1.01 * edge, 2.0 * edge, 1e3 * edge])
    np.testing.assert_array_equal(np.asarray(kernel.w(outside, h)), 0.0)
    np.testing.assert_array_equal(np.asarray(kernel.dw_dr(outside, h)), 0.0)
    inside = jnp.asarray(kernel.support * h * (1 - 1e-6))
    assert float(kernel.w(inside, h)) > 0.0
    assert float(kernel.dw_dr(inside, h)) < 0.0


@kernel_param
@pytest.mark.parametrize("h", H_VALUES)
def test_dw_dr_matches_autodiff(kernel, h):
    r = jnp.linspace(0.0, kernel.support * h, 1001)[1:-1]
    auto = jax.vmap(jax.grad(lambda x: kernel.w(x, h)))(r)
    analytic = kernel.dw_dr(r, h)
    scale = float(jnp.max(jnp.abs(analytic)))
    np.testing.assert_allclose(
        np.asarray(analytic), np.asarray(auto), rtol=1e-10, atol=1e-13 * scale
    )


@kernel_param
@pytest.mark.parametrize("h", H_VALUES)
def test_monotone_and_smooth_at_origin(kernel, h):
    r = jnp.linspace(0.0, kernel.support * h, 4001)
    w = np.asarray(kernel.w(r, h))
    dw = np.asarray(kernel.dw_dr(r, h))
    assert np.all(np.isfinite(w)) and np.all(np.isfinite(dw))
    assert np.all(dw <= 0.0)
    assert np.all(np.diff(w) <= 0.0)
    assert np.all(dw[1:-1] < 0.0)  # strictly decreasing in the interior of the support
    w0 = float(kernel.w(jnp.asarray(0.0), h))
    assert np.isfinite(w0) and w0 > 0.0
    assert w0 == pytest.approx(float(w.max()))
    assert float(kernel.dw_dr(jnp.asarray(0.0), h)) == pytest.approx(0.0, abs=1e-12 / h**3)
    # W scales as 1 / h^2 at fixed q
    q = jnp.asarray([0.0, 0.5, 1.5])
    np.testing.assert_allclose(
        np.asarray(kernel.w(q * h, h)) * h**2, np.asarray(kernel.w(q, 1.0)), rtol=1e-12
    )


@kernel_param
@pytest.mark.parametrize("offset", [(0.0, 0.0), (0.3, 0.1), (0.5, 0.5)])
def test_lattice_sum_is_close_to_one(kernel, offset):
    dx = 0.05
    h = 1.3 * dx
    reach = int(np.ceil(kernel.support * h / dx)) + 2
    g = np.arange(-reach, reach + 1) * dx
    x, y = np.meshgrid(g, g, indexing="ij")
    r = np.hypot(x - offset[0] * dx, y - offset[1] * dx).ravel()
    total = float(jnp.sum(kernel.w(jnp.asarray(r), h))) * dx**2
    assert total == pytest.approx(1.0, abs=0.02)
