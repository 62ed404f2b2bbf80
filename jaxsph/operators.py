"""SPH operators on masked [N, K] neighbour arrays.

Notation (per pair i, j): ``r_ij = x_i - x_j`` (minimum image), ``r = |r_ij|``,
``W_ij = W(r, h)``, ``grad W_ij = dW/dr r_ij / r`` (gradient with respect to x_i),
``V_j = m_j / rho_j`` the particle volume. Every pair quantity is zero in padded slots, so a
plain row sum over the K axis is the SPH sum over neighbours.

Implemented discretisations (2D):
* density summation ``rho_i = sum_j m_j W_ij`` (self term included);
* correction matrix (Oger et al. 2007; seed Eq. 4) ``L_i = (sum_j V_j grad W_ij (x) (x_j -
  x_i))^-1``, identity where the moment matrix is near-singular (|det| below a threshold);
* pressure-gradient models (seed Eqs. 2-4) and a blend of the sum and corrected models;
* divergence ``<div u>_i = sum_j V_j (u_j - u_i) . G_ij`` with G = grad W or L_i grad W;
* Morris et al. (1997) Laplacian ``<lap f>_i = sum_j V_j F_ij (f_i - f_j)`` with
  ``F_ij = 2 r_ij . grad W_ij / (r^2 + eta^2)``, optionally renormalised per pair by
  ``(kappa_i + kappa_j) / 2``, ``kappa_i = -4 / sum_j V_j F_ij r^2`` (the trace of the
  second moment exact on the current arrangement), or by ``e_ij . (K_i + K_j) / 2 .
  e_ij`` with the tensor K_i that makes the whole second moment exact; both symmetric, so
  the PPE stays SPD;
* the Laplacian's leading smoothing error ``beta_i lap^2 f`` and the fourth-order Laplacian
  that subtracts it (``fourth_order_laplacian``).
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Bool, Float, Int

from jaxsph.neighbors import Neighbors, displacement, materialize
from jaxsph.state import Config

ETA2_OVER_H2 = 1e-4  # eta^2 / h^2 regularisation of the Morris Laplacian
DET_MIN = 0.1  # moment matrices with |det| below this fall back to the identity
KAPPA_RANGE = (0.5, 2.0)  # bounds on the Laplacian renormalisation factor
KAPPA_SHEAR_MAX = 0.25  # |K_xy| bound: K stays positive definite within KAPPA_RANGE
TENSOR_DET_MIN = 1e-3  # scaled moment systems below this keep the isotropic factor


class Pairs(eqx.Module):
    """Geometry of every neighbour pair; zero in padded slots."""

    index: Int[Array, "n k"]
    mask: Bool[Array, "n k"]
    r_ij: Float[Array, "n k 2"]
    dist: Float[Array, "n k"]
    w: Float[Array, "n k"]
    dw_over_r: Float[Array, "n k"]

    @property
    def grad_w(self) -> Float[Array, "n k 2"]:
        """grad W_ij = (dW/dr / r) r_ij, formed where it is consumed (not stored: each
        consumer's loop recomputes it from r_ij instead of reading a stored [N, K, 2] array)."""
        return self.dw_over_r[..., None] * self.r_ij

    def gather(self, field: Array) -> Array:
        """Neighbour values field[j] (real data in padded slots: mask before summing)."""
        return materialize(field)[self.index]


def pair_geometry(config: Config, position: Float[Array, "n 2"], nbrs: Neighbors) -> Pairs:
    """Pair vectors, distances, kernel values and dW/dr / r for each neighbour pair."""
    x_j = position[nbrs.index]
    r_ij = displacement(config, position[:, None, :], x_j)
    r2 = jnp.sum(r_ij * r_ij, axis=-1)
    ok = nbrs.mask & (r2 > 0)
    # double where: sqrt and 1/r stay finite (and NaN-free in reverse mode) in padded slots
    safe_r2 = jnp.where(ok, r2, 1.0)
    dist = jnp.where(ok, jnp.sqrt(safe_r2), 0.0)
    safe_dist = jnp.where(ok, dist, 1.0)
    kernel, h = config.kernel, config.h
    w = jnp.where(ok, kernel.w(safe_dist, h), 0.0)
    dw_over_r = jnp.where(ok, kernel.dw_dr(safe_dist, h) / safe_dist, 0.0)
    r_ij = jnp.where(ok[..., None], r_ij, 0.0)
    return Pairs(index=nbrs.index, mask=ok, r_ij=r_ij, dist=dist, w=w, dw_over_r=dw_over_r)


def row_sum(values: Array) -> Array:
    """Sum over the neighbour axis (axis 1)."""
    return jnp.sum(values, axis=1)


def summation_density(
    config: Config, pairs: Pairs, mass: Float[Array, " n"], active: Bool[Array, " n"]
) -> Float[Array, " n"]:
    """rho_i = m_i W(0) + sum_j m_j W_ij (Monaghan 1992)."""
    w0 = config.kernel.w(jnp.zeros((), dtype=mass.dtype), config.h)
    rho = mass * w0 + row_sum(pairs.gather(mass) * pairs.w)
    return jnp.where(active, rho, 1.0)


def shepard_average(
    config: Config,
    pairs: Pairs,
    field: Float[Array, " n"],
    volume: Float[Array, " n"],
    include: Bool[Array, " n"],
    gradient: Float[Array, "n 2"] | None = None,
) -> Float[Array, " n"]:
    """<f>_i = f_i + sum_j V_j W_ij (f_j - f_i - g_i . x_ji) / (V_i W(0) + sum_j V_j W_ij) over
    the particles j in ``include`` (Shepard 1968 about the linear expansion with gradient
    g_i; g = 0 is the plain Shepard average): exact for linear fields where g_i is their
    gradient, also on one-sided supports, and it damps the modes at the particle scale."""
    w0 = config.kernel.w(jnp.zeros((), dtype=field.dtype), config.h) * volume
    weight = pairs.w * pairs.gather(jnp.where(include, volume, 0.0))
    deviation = pairs.gather(field) - field[:, None]
    if gradient is not None:  # r_ij = x_i - x_j
        deviation = deviation + jnp.einsum("nkd,nd->nk", pairs.r_ij, gradient)
    return field + row_sum(weight * deviation) / (w0 + row_sum(weight))


def correction_matrix(pairs: Pairs, volume: Float[Array, " n"]) -> Float[Array, "n 2 2"]:
    """Oger et al. (2007) correction L_i = (sum_j V_j grad W_ij (x) (x_j - x_i))^-1 (Eq. 4).

    Falls back to the identity where |det| < DET_MIN (too few or one-sided neighbours).
    """
    v_j = pairs.gather(volume)[..., None, None]
    moment = -jnp.sum(v_j * pairs.grad_w[..., :, None] * pairs.r_ij[..., None, :], axis=1)
    a, b = moment[:, 0, 0], moment[:, 0, 1]
    c, d = moment[:, 1, 0], moment[:, 1, 1]
    det = a * d - b * c
    ok = jnp.abs(det) > DET_MIN
    safe_det = jnp.where(ok, det, 1.0)
    inverse = jnp.stack([jnp.stack([d, -b], -1), jnp.stack([-c, a], -1)], -2)
    inverse = inverse / safe_det[:, None, None]
    eye = jnp.broadcast_to(jnp.eye(2, dtype=moment.dtype), moment.shape)
    return jnp.where(ok[:, None, None], inverse, eye)


def difference_gradient(
    pairs: Pairs,
    field: Float[Array, " n"] | Float[Array, "n c"],
    volume: Float[Array, " n"],
    correction: Float[Array, "n 2 2"] | None = None,
) -> Array:
    """<grad f>_i = sum_j V_j (f_j - f_i) G_ij (seed Eq. 3 without the 1/rho_i), with
    G_ij = grad W_ij, or the corrected L_i grad W_ij (Eq. 4) when ``correction`` is given.

    L_i does not depend on j, so it multiplies the plain sum once per particle instead of
    every pair: sum_j V_j df L_i grad W_ij = L_i sum_j V_j df grad W_ij. For a vector field
    [N, C] the result is the [N, C, 2] Jacobian d f_c / d x_a (corrected: J L_i^T), summed
    component by component: each component's [N, K] gather is then fused into its sums,
    where XLA would write an [N, K, C] gather to memory and read it back.
    """
    weighted = gradient_weights(pairs, volume)

    def plain_gradient(f):
        df = pairs.gather(f) - f[:, None]
        return jnp.stack([jnp.sum(df * wa, axis=1) for wa in weighted], axis=-1)

    if field.ndim == 1:
        plain = plain_gradient(field)
        return plain if correction is None else apply_correction(correction, plain)
    plain = jnp.stack([plain_gradient(field[:, c]) for c in range(field.shape[1])], axis=1)
    return plain if correction is None else apply_correction(correction[:, None], plain)


def gradient_weights(pairs: Pairs, volume: Float[Array, " n"]):
    """The pair weights ``V_j grad W_ij`` as their x and y [N, K] arrays (zero where unused)."""
    weight = pairs.gather(volume) * pairs.mask
    grad_w = pairs.grad_w
    return weight * grad_w[..., 0], weight * grad_w[..., 1]


def apply_correction(correction: Float[Array, "... 2 2"], vector: Float[Array, "... 2"]):
    """L v per particle, written out (a batched 2 x 2 dot_general is a slow XLA loop)."""
    return jnp.stack(corrected_components(correction, vector[..., 0], vector[..., 1]), axis=-1)


def corrected_components(correction: Float[Array, "... 2 2"], vx: Array, vy: Array):
    """The x and y components of L v for v = (vx, vy), broadcast like ``correction[..., 0, 0]``
    and ``vx``: kept apart, so that a pair loop that contracts them needs no stacked array."""
    return (
        correction[..., 0, 0] * vx + correction[..., 0, 1] * vy,
        correction[..., 1, 0] * vx + correction[..., 1, 1] * vy,
    )


def sum_pressure_pair_terms(
    pairs: Pairs, pressure: Float[Array, " n"], density: Float[Array, " n"], mass
) -> Float[Array, "n k 2"]:
    """-m_j (p_j / rho_j^2 + p_i / rho_i^2) grad W_ij (seed Eq. 2), antisymmetric in i, j."""
    p_over_rho2 = pressure / density**2
    coeff = pairs.gather(mass) * (pairs.gather(p_over_rho2) + p_over_rho2[:, None])
    return -(coeff * pairs.mask)[..., None] * pairs.grad_w


def pressure_acceleration(
    config: Config,
    pairs: Pairs,
    pressure: Float[Array, " n"],
    density: Float[Array, " n"],
    mass: Float[Array, " n"],
    correction: Float[Array, "n 2 2"] | None,
    blend: Float[ArrayLike, ""],
) -> Float[Array, "n 2"]:
    """-grad p / rho for the configured model, summed over the neighbours j of i:

    sum (seed Eq. 2):        -m_j (p_j / rho_j^2 + p_i / rho_i^2) grad W_ij
    difference (Eq. 3):      -V_j (p_j - p_i) grad W_ij / rho_i
    corrected (Eqs. 3 + 4):  -V_j (p_j - p_i) L_i grad W_ij / rho_i
    blend:                   (1 - b) sum + b corrected
    """
    model = config.gradient_model
    if model == "sum":
        return jnp.sum(sum_pressure_pair_terms(pairs, pressure, density, mass), axis=1)
    grad_p = difference_gradient(
        pairs, pressure, mass / density, None if model == "difference" else correction
    )
    diff = -grad_p / density[:, None]
    if model == "blend":
        summed = jnp.sum(sum_pressure_pair_terms(pairs, pressure, density, mass), axis=1)
        return (1.0 - blend) * summed + blend * diff
    return diff


def divergence(
    pairs: Pairs,
    velocity: Float[Array, "n 2"],
    volume: Float[Array, " n"],
    correction: Float[Array, "n 2 2"] | None = None,
) -> Float[Array, " n"]:
    """<div u>_i = sum_j V_j (u_j - u_i) . G_ij, the trace of ``difference_gradient``, as one
    sum over the pairs (G_ij = L_i grad W_ij formed per pair from the row's L_i) instead of
    the four sums of the Jacobian."""
    du = [pairs.gather(velocity[:, c]) - velocity[:, c, None] for c in range(2)]
    return pair_divergence(pairs, du[0], du[1], volume, correction)


def pair_divergence(
    pairs: Pairs,
    du_x: Float[Array, "n k"],
    du_y: Float[Array, "n k"],
    volume: Float[Array, " n"],
    correction: Float[Array, "n 2 2"] | None = None,
) -> Float[Array, " n"]:
    """sum_j V_j du_ij . G_ij for per-pair velocity differences du_ij (``divergence`` with
    du_ij = u_j - u_i)."""
    wx, wy = gradient_weights(pairs, volume)
    if correction is not None:
        wx, wy = corrected_components(correction[:, None], wx, wy)
    return jnp.sum(du_x * wx + du_y * wy, axis=1)


def laplacian_coefficients(
    config: Config, pairs: Pairs, volume: Float[Array, " n"]
) -> Float[Array, "n k"]:
    """Pair coefficients V_j F_ij of the Morris Laplacian, <lap f>_i = sum_j c_ij (f_i - f_j).

    A quadratic f is reproduced where -sum_j c_ij r_ij (x) r_ij = 2 I (and the first moment
    vanishes). With ``config.laplacian_renormalised`` the coefficient is scaled per pair:
    ``laplacian_moment="trace"`` by (kappa_i + kappa_j) / 2, which makes the trace of that
    moment exact; ``"tensor"`` by e_ij . (K_i + K_j) / 2 . e_ij (e_ij = r_ij / r), with the
    symmetric 2 x 2 K_i that makes the whole moment exact, so a sheared or disordered
    arrangement keeps the Laplacian's anisotropic part (docs/validation/core.md). Both keep
    c_ij V_i symmetric, so the PPE stays SPD. Non-positive on valid pairs (F_ij < 0 because
    dW/dr <= 0).
    """
    eta2 = ETA2_OVER_H2 * config.h**2
    r_dot_grad = pairs.dw_over_r * pairs.dist**2  # r_ij . grad W_ij
    f_ij = 2.0 * r_dot_grad / (pairs.dist**2 + eta2)
    v_j = pairs.gather(volume) * pairs.mask
    coefficient = v_j * f_ij
    if not config.laplacian_renormalised:
        return coefficient
    # -1/2 trace of sum_j c_ij r_ij (x) r_ij, with the regularised c_ij: -2 on a full support
    moment = 0.5 * jnp.sum(coefficient * pairs.dist**2, axis=1)
    safe = jnp.where(moment < 0, moment, -2.0)
    kappa = jnp.clip(-2.0 / safe, *KAPPA_RANGE)
    if config.laplacian_moment == "trace":
        return coefficient * 0.5 * (kappa[:, None] + pairs.gather(kappa))
    return coefficient * tensor_pair_factors(pairs, coefficient, kappa)


def smoothing_error_factor(pairs: Pairs, coefficient: Float[Array, "n k"]) -> Float[Array, " n"]:
    """beta_i = -1/64 sum_j c_ij |r_ij|^4, the leading smoothing error of the Laplacian:
    <lap f>_i = lap f + beta_i lap^2 f + O(h^4) where the support is isotropic.

    From the Taylor expansion of sum_j c_ij (f_i - f_j): with the second moment exact
    (-1/2 sum_j c_ij r_ij (x) r_ij = I) the next even term is -1/24 sum_j c_ij (r_ij . grad)^4 f,
    whose isotropic part is the fourth moment / 64 times the biharmonic. Positive (c_ij <= 0).
    """
    return -jnp.sum(coefficient * pairs.dist**4, axis=1) / 64.0


def fourth_order_laplacian(
    pairs: Pairs,
    coefficient: Float[Array, "n k"],
    laplacian: Float[Array, "n ..."],
    interior: Bool[Array, " n"],
) -> Float[Array, "n ..."]:
    """<lap f>_i - beta_i <lap <lap f>>_i: the Laplacian with its leading smoothing error
    removed (``smoothing_error_factor``; a defect correction, fourth order in h on an
    isotropic support), given ``laplacian`` = <lap f> at every particle. Applied where
    ``interior`` (the whole support has a valid <lap f>), the plain Laplacian elsewhere."""
    beta = smoothing_error_factor(pairs, coefficient)
    expand = (...,) + (None,) * (laplacian.ndim - 1)
    c = coefficient[expand]
    twice = jnp.sum(c * (laplacian[:, None] - pairs.gather(laplacian)), axis=1)
    return laplacian - jnp.where(interior, beta, 0.0)[expand] * twice


def _det3(m: Float[Array, "n 3 3"]) -> Float[Array, " n"]:
    """Determinants of a batch of 3 x 3 matrices."""
    return (
        m[:, 0, 0] * (m[:, 1, 1] * m[:, 2, 2] - m[:, 1, 2] * m[:, 2, 1])
        - m[:, 0, 1] * (m[:, 1, 0] * m[:, 2, 2] - m[:, 1, 2] * m[:, 2, 0])
        + m[:, 0, 2] * (m[:, 1, 0] * m[:, 2, 1] - m[:, 1, 1] * m[:, 2, 0])
    )


def tensor_pair_factors(
    pairs: Pairs, coefficient: Float[Array, "n k"], kappa: Float[Array, " n"]
) -> Float[Array, "n k"]:
    """e_ij . (K_i + K_j) / 2 . e_ij, with each particle's symmetric K_i solving
    -sum_j c_ij (e_ij . K_i . e_ij) r_ij (x) r_ij = 2 I.

    Three linear equations (the xx, xy and yy components) per particle, from five moments of
    the pair directions. Where they are near-singular the isotropic kappa I is kept; the
    diagonal is clipped to ``KAPPA_RANGE`` and |K_xy| to ``KAPPA_SHEAR_MAX``, so every pair
    factor stays positive.
    """
    safe = jnp.where(pairs.mask, pairs.dist**2, 1.0)
    rx, ry = pairs.r_ij[..., 0], pairs.r_ij[..., 1]
    xx, xy, yy = rx * rx / safe, rx * ry / safe, ry * ry / safe
    weight = coefficient * pairs.dist**2
    s40, s31, s22, s13, s04 = (
        jnp.sum(weight * a * b, axis=1)
        for a, b in ((xx, xx), (xx, xy), (xx, yy), (xy, yy), (yy, yy))
    )
    # rows: the xx, xy, yy components; columns: K_xx, K_xy, K_yy
    system = jnp.stack(
        [
            jnp.stack([s40, 2.0 * s31, s22], -1),
            jnp.stack([s31, 2.0 * s22, s13], -1),
            jnp.stack([s22, 2.0 * s13, s04], -1),
        ],
        -2,
    )
    scale = jnp.abs(s40) + jnp.abs(s04)
    scale = jnp.where(scale > 0, scale, 1.0)
    scaled = system / scale[:, None, None]
    det = _det3(scaled)
    solvable = jnp.abs(det) > TENSOR_DET_MIN
    safe_det = jnp.where(solvable, det, 1.0)
    target = jnp.stack([-2.0 / scale, jnp.zeros_like(scale), -2.0 / scale], -1)
    # Cramer's rule: a closed form, where a batched linear solve would add a solver primitive
    solved = [_det3(scaled.at[:, :, c].set(target)) / safe_det for c in range(3)]
    k_xx = jnp.clip(jnp.where(solvable, solved[0], kappa), *KAPPA_RANGE)
    k_xy = jnp.clip(jnp.where(solvable, solved[1], 0.0), -KAPPA_SHEAR_MAX, KAPPA_SHEAR_MAX)
    k_yy = jnp.clip(jnp.where(solvable, solved[2], kappa), *KAPPA_RANGE)
    k = jnp.stack([k_xx, k_xy, k_yy], -1)
    k_pair = 0.5 * (k[:, None, :] + pairs.gather(k))
    return xx * k_pair[..., 0] + 2.0 * xy * k_pair[..., 1] + yy * k_pair[..., 2]
