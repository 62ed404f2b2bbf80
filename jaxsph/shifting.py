"""Particle shifting (Xu, Stansby & Laurence 2009; or Fickian, ``fickian_displacement``) with
a Taylor correction of the fields.

Fluid particles are displaced away from close neighbours,

    dr_i = C * U_max * dt * sum_j (rbar_i^2 / r_ij^2) n_ij,    n_ij = r_ij / |r_ij|,

with ``rbar_i`` the mean distance to the neighbours of i, ``C`` the shifting coefficient
(0.01-0.1 in Xu et al. 2009) and ``U_max`` the largest fluid speed. The magnitude is capped at
``MAX_SHIFT_OVER_DX * dx`` as a guard against clumped particles. Velocity and pressure are
carried to the shifted position to first order (Xu et al. 2009, Sec. 3.3),
``phi_i' = phi_i + dr_i . <grad phi>_i``, with the corrected difference gradient; the
velocity optionally to second order (``second_order_transfer``).

Why the second order matters: the first-order transfer drops ``1/2 dr . H . dr`` (H the
Hessian of u) every step. Over shifts of varying direction its mean is ``<|dr|^2>/4 lap u``, so
the dropped term acts as a negative viscosity ``-<|dr|^2> / (4 dt)``; as dr is a fixed fraction
of dx per step at fixed cfl (``C U_max dt``, up to the cap), it is a first-order time-step error.
At cfl 0.25 the second order removes most of the time-step error of the cylinder's steady
wake (docs/validation/cylinder.md, "Tried and not kept"); on the Taylor-Green vortex (nx 32,
t = 2) it adds the diffusion back and over-shoots, the decay turning from too slow to too fast
(``tests/test_integrate.py``), and at cfl 0.5 it over-damps the vortex, where the first
order's anti-diffusion happens to offset the explicit viscous step (docs/validation/core.md).
So ``Config`` and the scenes default to order 1, except the cylinder scene (cfl 0.25), whose
default is 2 (its ``fast`` preset, cfl 0.5, sets 1).

The shift is an explicit step of size ``C U_max dt``: past a size (on the cylinder, C x cfl
between 0.025 and 0.05) each step over-corrects the disorder it answers, and only the cap holds
the particles. The results then depend on C x cfl, so on dt at fixed C; runs report the
fraction of capped shifts and warn above ``CAPPED_WARN_FRACTION`` (docs/validation/
cylinder.md, "The term: the size of one shift step").
"""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, Bool, Float

from jaxsph.operators import Pairs, difference_gradient

MAX_SHIFT_OVER_DX = 0.2
# A of the Fickian law per unit shift coefficient: the default C 0.2 is Skillen et al.'s A = 2
FICKIAN_A_PER_C = 10.0
# a run whose shifts hit the cap more often than this (fraction of fluid particle-steps) is
# warned: the explicit shift then over-shoots, held by the cap, and the results depend on its
# step size (the default cylinder, cfl 0.25, sits at 0.20: docs/validation/cylinder.md)
CAPPED_WARN_FRACTION = 0.25


def shifting_displacement(
    pairs: Pairs,
    fluid: Bool[Array, " n"],
    speed_scale: Float[Array, ""],
    dt: Float[Array, ""],
    coefficient: Float[Array, ""],
    dx: float,
    *,
    taper_radius: float | None = None,
) -> tuple[Float[Array, "n 2"], Bool[Array, " n"]]:
    """Xu et al. (2009) shifting vector dr_i for fluid particles (zero for others), and which
    fluid particles' shifts were cut to ``MAX_SHIFT_OVER_DX * dx``.

    With ``taper_radius`` = r_c, every pair is weighted by t_ij = (1 - (r_ij / r_c)^2)^2, also
    in the mean distance rbar_i = sum t r / sum t: the displacement is then a continuous
    (and differentiable) function of the positions. Xu's original sums over the neighbours
    within the support without weights, so a neighbour entering the support makes rbar and
    dr_i jump; finite differences of a run then see those jumps and disagree with autodiff
    (docs/validation/gradients.md, "Gradient checks").
    """
    if taper_radius is None:
        taper = pairs.mask.astype(pairs.dist.dtype)
    else:
        taper = jnp.where(pairs.mask, (1.0 - (pairs.dist / taper_radius) ** 2) ** 2, 0.0)
    total = jnp.sum(taper, axis=1)
    rbar = jnp.sum(taper * pairs.dist, axis=1) / jnp.where(total > 0, total, 1.0)
    safe_dist = jnp.where(pairs.mask, pairs.dist, 1.0)
    weight = taper * rbar[:, None] ** 2 / safe_dist**3  # t (rbar/r)^2 / r
    direction_sum = jnp.sum(weight[..., None] * pairs.r_ij, axis=1)
    return capped_shift(coefficient * speed_scale * dt * direction_sum, fluid, dx)


def fickian_displacement(
    pairs: Pairs,
    fluid: Bool[Array, " n"],
    speed_scale: Float[Array, ""],
    dt: Float[Array, ""],
    coefficient: Float[Array, ""],
    h: float,
    dx: float,
    *,
    clumping: float = 0.0,
    w_spacing: float | Float[Array, ""] = 1.0,
) -> tuple[Float[Array, "n 2"], Bool[Array, " n"]]:
    """Fickian shifting (Lind et al. 2012) with the diffusion coefficient of Skillen et al.
    (2013), D = A h U_max dt:

        dr_i = -A h U_max dt grad C_i,    grad C_i = dx^2 sum_j (1 + R (W_ij / W(dx))^4) grad W_ij,

    A = FICKIAN_A_PER_C C, for fluid particles, capped as Xu's (returns the shift and which
    fluid shifts were cut). R = ``clumping`` is Lind et al.'s anti-clumping term (their R 0.2,
    n 4; ``w_spacing`` = W(dx)): it strengthens the push between pairs closer than dx. The
    displacement is as smooth as grad W (C1 for Wendland C2 at the support's edge), so a run is
    differentiable in its parameters where no shift is capped; with R = 0, grad W vanishes as
    r -> 0, so unlike Xu's (rbar/r)^2 it does not push hardest on the closest pairs
    (docs/validation/cylinder.md, "A shift that does not over-shoot").
    """
    weight = pairs.dw_over_r
    if clumping:
        weight = weight * (1.0 + clumping * (pairs.w / w_spacing) ** 4)
    grad_c = dx * dx * jnp.sum(weight[..., None] * pairs.r_ij, axis=1)
    shift = -FICKIAN_A_PER_C * coefficient * h * speed_scale * dt * grad_c
    return capped_shift(shift, fluid, dx)


def capped_shift(
    shift: Float[Array, "n 2"], fluid: Bool[Array, " n"], dx: float
) -> tuple[Float[Array, "n 2"], Bool[Array, " n"]]:
    """``shift`` cut to ``MAX_SHIFT_OVER_DX * dx`` in length and zero outside the fluid, with
    which fluid particles' shifts were cut."""
    cap = MAX_SHIFT_OVER_DX * dx
    norm2 = jnp.sum(shift**2, axis=-1)
    big = norm2 > cap**2
    safe_norm = jnp.sqrt(jnp.where(big, norm2, 1.0))
    shift = jnp.where(big[:, None], shift * (cap / safe_norm)[:, None], shift)
    return jnp.where(fluid[:, None], shift, 0.0), big & fluid


def stop_at_surfaces(
    shift: Float[Array, "n 2"], gap: Float[Array, " n"], normal: Float[Array, "n 2"]
) -> Float[Array, "n 2"]:
    """Limit each shift so that it does not carry a particle across a solid surface.

    With g_i the particle's distance to the surface (minus the solid's signed distance: > 0 in
    the fluid) and n_i the unit normal into the fluid, the component of dr_i into the solid,
    a_i = max(-dr_i . n_i, 0), is cut to min(a_i, max(g_i, 0)); the rest of dr_i is kept.
    Xu's shift sees the wall particles only as neighbours, and a solid cut from the lattice
    has gaps between them: at D/dx 5 the particles packed against a cylinder's front
    stagnation point were shifted into those gaps at the 0.2 dx cap, step after step, until one
    lay more than dx / 2 inside the body (docs/validation/reliability.md, "Shifting at solid
    surfaces").
    """
    into = jnp.maximum(-jnp.sum(shift * normal, axis=-1), 0.0)
    allowed = jnp.minimum(into, jnp.maximum(gap, 0.0))
    return shift + (into - allowed)[:, None] * normal


def taylor_correct(
    pairs: Pairs,
    correction: Float[Array, "n 2 2"],
    volume: Float[Array, " n"],
    shift: Float[Array, "n 2"],
    velocity: Float[Array, "n 2"],
    pressure: Float[Array, " n"],
) -> tuple[Float[Array, "n 2"], Float[Array, " n"]]:
    """First-order Taylor transfer of velocity and pressure to the shifted positions."""
    fields = jnp.concatenate([velocity, pressure[:, None]], axis=1)  # one pass over the pairs
    jac = difference_gradient(pairs, fields, volume, correction)  # [n, 3, 2]
    jac_u, grad_p = jac[:, :2], jac[:, 2]
    velocity = velocity + jnp.einsum("nca,na->nc", jac_u, shift)
    pressure = pressure + jnp.sum(grad_p * shift, axis=-1)
    return velocity, pressure


def second_order_transfer(
    pairs: Pairs,
    laplacian_terms: Float[Array, "n k 2"],
    shift: Float[Array, "n 2"],
) -> Float[Array, "n 2"]:
    """The second-order Taylor term of the velocity transfer, ``1/2 dr_i . H_i . dr_i``.

    From the Morris Laplacian's pair terms t_ij = c_ij (u_i - u_j) (sum_j t_ij = <lap u>_i):
    for a radial kernel, ``sum_j t_ij n_ij n_ij^T -> (lap u I + 2 H) / 4`` (n_ij = r_ij / r_ij;
    fourth moment of an isotropic support, 2D), so

        1/2 dr . H . dr = sum_j t_ij ((dr . n_ij)^2 - |dr|^2 / 4).

    The pair terms carry the wall model of the viscous term, so the walls enter as they do
    there. Exact for a quadratic u up to the support's departure from isotropy.
    """
    dist2 = jnp.where(pairs.mask, pairs.dist**2, 1.0)
    along2 = jnp.sum(shift[:, None, :] * pairs.r_ij, axis=-1) ** 2 / dist2  # (dr . n_ij)^2
    weight = along2 - 0.25 * jnp.sum(shift**2, axis=-1)[:, None]
    return jnp.sum(laplacian_terms * weight[..., None], axis=1)
