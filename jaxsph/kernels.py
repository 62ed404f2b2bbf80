"""SPH smoothing kernels in two dimensions.

A kernel is a radial function ``W(r, h) = sigma / h**2 * f(r / h)`` with compact support
``r < support * h``. Every kernel here is normalised so that its integral over the plane is 1,
and ``dw_dr`` is the analytic radial derivative (tests check it against autodiff). Kernels are
hashable, stateless Python objects: they are part of the static configuration, so changing the
kernel recompiles the step.

Conventions: ``h`` is the smoothing length; the support radius is ``support * h`` (2h for the
Wendland C2 and cubic spline, 3h for the quintic spline). Units are those of ``r`` and ``h``.
"""

from __future__ import annotations

import abc
import dataclasses
import math

import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float


class AbstractKernel(abc.ABC):
    """A normalised, compactly supported radial kernel in 2D."""

    name: str
    support: float  # support radius in units of h

    @abc.abstractmethod
    def shape(self, q: Float[Array, ...]) -> Float[Array, ...]:
        """Dimensionless profile f(q), q = r/h, zero for q >= support (unnormalised)."""

    @abc.abstractmethod
    def shape_derivative(self, q: Float[Array, ...]) -> Float[Array, ...]:
        """df/dq, zero for q >= support."""

    @property
    @abc.abstractmethod
    def sigma(self) -> float:
        """2D normalisation constant: W = sigma / h**2 * f(r/h)."""

    def w(self, r: Float[ArrayLike, ...], h: float) -> Float[Array, ...]:
        """Kernel value W(r, h) [1/length**2]."""
        q = jnp.asarray(r) / h
        return self.sigma / h**2 * jnp.where(q < self.support, self.shape(q), 0.0)

    def dw_dr(self, r: Float[ArrayLike, ...], h: float) -> Float[Array, ...]:
        """Radial derivative dW/dr [1/length**3]; non-positive on the support."""
        q = jnp.asarray(r) / h
        return self.sigma / h**3 * jnp.where(q < self.support, self.shape_derivative(q), 0.0)


@dataclasses.dataclass(frozen=True)
class WendlandC2(AbstractKernel):
    """Wendland C2 kernel (Wendland 1995; Dehnen & Aly 2012), support 2h.

    f(q) = (1 - q/2)^4 (1 + 2q), sigma = 7 / (4 pi).
    """

    name: str = "wendland_c2"
    support: float = 2.0

    def shape(self, q):
        s = jnp.clip(1.0 - 0.5 * q, 0.0, None)
        return s**4 * (1.0 + 2.0 * q)

    def shape_derivative(self, q):
        s = jnp.clip(1.0 - 0.5 * q, 0.0, None)
        return -5.0 * q * s**3

    @property
    def sigma(self) -> float:
        return 7.0 / (4.0 * math.pi)


@dataclasses.dataclass(frozen=True)
class CubicSpline(AbstractKernel):
    """Cubic B-spline kernel (Monaghan & Lattanzio 1985), support 2h.

    f(q) = 1 - 3/2 q^2 + 3/4 q^3 (q < 1), 1/4 (2 - q)^3 (1 <= q < 2); sigma = 10 / (7 pi).
    """

    name: str = "cubic_spline"
    support: float = 2.0

    def shape(self, q):
        a = jnp.clip(2.0 - q, 0.0, None)
        b = jnp.clip(1.0 - q, 0.0, None)
        return 0.25 * a**3 - b**3

    def shape_derivative(self, q):
        a = jnp.clip(2.0 - q, 0.0, None)
        b = jnp.clip(1.0 - q, 0.0, None)
        return -0.75 * a**2 + 3.0 * b**2

    @property
    def sigma(self) -> float:
        return 10.0 / (7.0 * math.pi)


@dataclasses.dataclass(frozen=True)
class QuinticSpline(AbstractKernel):
    """Quintic spline kernel (Morris, Fox & Zhu 1997), support 3h.

    f(q) = (3-q)^5 - 6 (2-q)^5 + 15 (1-q)^5 with each term cut at zero; sigma = 7 / (478 pi).
    """

    name: str = "quintic_spline"
    support: float = 3.0

    def shape(self, q):
        a = jnp.clip(3.0 - q, 0.0, None)
        b = jnp.clip(2.0 - q, 0.0, None)
        c = jnp.clip(1.0 - q, 0.0, None)
        return a**5 - 6.0 * b**5 + 15.0 * c**5

    def shape_derivative(self, q):
        a = jnp.clip(3.0 - q, 0.0, None)
        b = jnp.clip(2.0 - q, 0.0, None)
        c = jnp.clip(1.0 - q, 0.0, None)
        return -5.0 * a**4 + 30.0 * b**4 - 75.0 * c**4

    @property
    def sigma(self) -> float:
        return 7.0 / (478.0 * math.pi)


KERNELS: dict[str, AbstractKernel] = {
    k.name: k for k in (WendlandC2(), CubicSpline(), QuinticSpline())
}
