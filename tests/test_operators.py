"""Consistency of the SPH operators on disordered particles (validation ladder rung 1)."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxsph import operators, shifting
from jaxsph.boundaries import Disk
from jaxsph.neighbors import find_neighbors
from jaxsph.scenes._build import lattice_mass
from jaxsph.scenes.spec import lattice
from jaxsph.state import Config

NX = 24


@pytest.fixture(scope="module")
def jittered():
    """Particles on a periodic unit square jittered by 20 % of dx; geometry and volumes."""
    dx = 1.0 / NX
    config = Config(
        capacity=NX * NX, dx=dx, lower=(0.0, 0.0), upper=(1.0, 1.0), periodic=(True, True)
    )
    rng = np.random.default_rng(0)
    x = lattice(NX, NX, dx) + rng.uniform(-0.2, 0.2, (NX * NX, 2)) * dx
    x = jnp.asarray(np.mod(x, 1.0))
    mass = jnp.full(NX * NX, lattice_mass(config, 1.0))
    status, pairs, rho = geometry(config, x, mass)
    assert int(status) == 0
    return config, x, pairs, mass, rho, mass / rho


def geometry(config, x, mass):
    """(neighbour status, pairs, summation density) of all of x in one jitted call (op by
    op, each primitive compiled on its own: 10-18 s for these few hundred particles)."""

    @jax.jit
    def run(x, mass):
        active = jnp.ones(x.shape[0], dtype=bool)
        nbrs = find_neighbors(config, x, active)
        pairs = operators.pair_geometry(config, x, nbrs)
        return nbrs.status, pairs, operators.summation_density(config, pairs, mass, active)

    return run(x, mass)


def test_corrected_gradient_is_exact_for_linear_fields(jittered):
    config, x, pairs, mass, rho, volume = jittered
    g = jnp.array([0.7, -1.3])
    # a global linear field jumps across the periodic seam: judge particles away from it
    interior = np.all(np.abs(np.asarray(x) - 0.5) < 0.5 - 2 * config.cutoff, axis=1)
    correction = operators.correction_matrix(pairs, volume)
    f = x @ g
    corrected = operators.difference_gradient(pairs, f, volume, correction)[interior]
    plain = operators.difference_gradient(pairs, f, volume)[interior]
    err_corrected = float(
        jnp.max(jnp.linalg.norm(corrected - g[None], axis=1)) / jnp.linalg.norm(g)
    )
    err_plain = float(jnp.max(jnp.linalg.norm(plain - g[None], axis=1)) / jnp.linalg.norm(g))
    print(f"linear-field gradient error: corrected {err_corrected:.2e}, difference {err_plain:.2e}")
    assert err_corrected < 1e-10
    assert err_plain > 1e-3  # the uncorrected estimate is not exact on disordered particles


def test_gradient_models_on_a_linear_pressure(jittered):
    """Eq. 3+4 exact; Eq. 2 (sum) and Eq. 3 (difference) are not. Uses a global linear
    pressure on a non-periodic patch (interior particles only)."""
    config, x, pairs, mass, rho, volume = jittered
    g = jnp.array([1.0, 2.0])
    # a linear pressure centred in the box; only particles far from the periodic seam count
    p = jnp.sum((x - 0.5) * g[None, :], axis=1)
    interior = np.all(np.abs(np.asarray(x) - 0.5) < 0.5 - 2 * config.cutoff, axis=1)
    correction = operators.correction_matrix(pairs, volume)
    results = {}
    for model in ("sum", "difference", "corrected"):
        cfg = Config(**{**config.__dict__, "gradient_model": model})
        acc = operators.pressure_acceleration(cfg, pairs, p, rho, mass, correction, 1.0)
        grad = -np.asarray(acc * rho[:, None])[interior]
        results[model] = float(np.max(np.linalg.norm(grad - np.asarray(g)[None], axis=1)))
    print("max |grad p error| / |g| on 20 % jitter:", {k: v / 2.236 for k, v in results.items()})
    assert results["corrected"] < 1e-10
    assert results["difference"] > 1e-3 and results["sum"] > 1e-3


def test_blend_interpolates_between_sum_and_corrected(jittered):
    config, x, pairs, mass, rho, volume = jittered
    p = jnp.sin(2 * jnp.pi * x[:, 0]) * jnp.cos(2 * jnp.pi * x[:, 1])
    correction = operators.correction_matrix(pairs, volume)

    def acc(model, b):
        cfg = Config(**{**config.__dict__, "gradient_model": model})
        return operators.pressure_acceleration(cfg, pairs, p, rho, mass, correction, b)

    np.testing.assert_allclose(acc("blend", 0.0), acc("sum", 1.0), atol=1e-13)
    np.testing.assert_allclose(acc("blend", 1.0), acc("corrected", 1.0), atol=1e-13)
    mid = 0.5 * (acc("sum", 1.0) + acc("corrected", 1.0))
    np.testing.assert_allclose(acc("blend", 0.5), mid, atol=1e-13)


def test_renormalised_laplacian_is_exact_for_quadratics_on_lattice():
    """Morris Laplacian of |x - x_i|^2 is 2 d = 4; the renormalised one hits it exactly."""
    dx = 1.0 / NX
    config = Config(
        capacity=NX * NX, dx=dx, lower=(0.0, 0.0), upper=(1.0, 1.0), periodic=(True, True)
    )
    _, pairs, _ = geometry(config, jnp.asarray(lattice(NX, NX, dx)), jnp.ones(NX * NX))
    volume = jnp.full(NX * NX, dx * dx / 1.0)
    for renorm, tol in ((True, 1e-3), (False, 0.1)):
        renormalised = dataclasses.replace(config, laplacian_renormalised=renorm)
        coeff = operators.laplacian_coefficients(renormalised, pairs, volume)
        # f_j - f_i = |x_j - x_i|^2 around each particle
        lap = jnp.sum(coeff * (0.0 - pairs.dist**2), axis=1)
        error = float(jnp.max(jnp.abs(lap - 4.0)) / 4.0)
        print(f"renormalised={renorm}: Laplacian of quadratic rel. error {error:.2e}")
        assert error < tol
        if not renorm:
            assert error > 1e-2  # the plain Morris form is biased on this lattice (h = 1.3 dx)


def test_tensor_renormalised_laplacian_keeps_anisotropic_quadratics_on_sheared_rows():
    """On rows sheared against each other (as a channel flow leaves them; 3/8 dx per row, so
    the periodic wrap is sheared alike) the trace
    renormalisation gets lap(y^2) = 2 and lap(xy) = 0 wrong; the tensor one is exact."""
    dx = 1.0 / NX
    config = Config(
        capacity=NX * NX, dx=dx, lower=(0.0, 0.0), upper=(1.0, 1.0), periodic=(True, True)
    )
    x = lattice(NX, NX, dx)
    x[:, 0] = np.mod(x[:, 0] + 0.375 * dx * np.round(x[:, 1] / dx - 0.5), 1.0)
    _, pairs, _ = geometry(config, jnp.asarray(x), jnp.ones(NX * NX))
    volume = jnp.full(NX * NX, dx * dx)
    rx, ry = pairs.r_ij[..., 0], pairs.r_ij[..., 1]
    errors = {}
    for moment in ("trace", "tensor"):
        coeff = operators.laplacian_coefficients(
            dataclasses.replace(config, laplacian_moment=moment), pairs, volume
        )
        # f_j - f_i for f = (y - y_i)^2 and f = (x - x_i)(y - y_i)
        lap_yy = jnp.sum(coeff * (0.0 - ry * ry), axis=1)
        lap_xy = jnp.sum(coeff * (0.0 - rx * ry), axis=1)
        errors[moment] = max(
            float(jnp.max(jnp.abs(lap_yy - 2.0))) / 2.0, float(jnp.max(jnp.abs(lap_xy))) / 2.0
        )
        print(f"laplacian_moment={moment}: worst relative error {errors[moment]:.2e}")
    assert errors["trace"] > 3e-3
    assert errors["tensor"] < 1e-10


def test_tensor_renormalised_laplacian_is_symmetric_and_closer_on_disorder(jittered):
    """On 20 %-jittered particles the tensor factors bring the second moment
    -sum_j c_ij r_ij (x) r_ij closer to 2 I than the trace factor does (the pair mean
    (K_i + K_j) / 2 is not K_i, so not exactly), and the PPE's pair couplings V_i c_ij stay
    symmetric."""
    config, x, pairs, mass, rho, volume = jittered
    error = {}
    for moment in ("trace", "tensor"):
        cfg = dataclasses.replace(config, laplacian_moment=moment)
        coeff = operators.laplacian_coefficients(cfg, pairs, volume)
        second = -jnp.einsum("nk,nka,nkb->nab", coeff, pairs.r_ij, pairs.r_ij)
        worst = jnp.max(jnp.abs(second - 2.0 * jnp.eye(2)[None]), axis=(1, 2))
        error[moment] = float(jnp.sqrt(jnp.mean(worst**2)))
        print(f"laplacian_moment={moment}: rms second-moment error {error[moment]:.3e}")
    assert error["tensor"] < 0.8 * error["trace"]  # 0.083 against 0.114 (NX 24, seed 0)
    coupling = np.asarray(volume[:, None] * coeff)
    index, mask = np.asarray(pairs.index), np.asarray(pairs.mask)
    dense = np.zeros((len(x), len(x)))
    rows = np.repeat(np.arange(len(x)), index.shape[1]).reshape(index.shape)
    dense[rows[mask], index[mask]] = coupling[mask]
    np.testing.assert_allclose(dense, dense.T, atol=1e-12 * np.abs(dense).max())


def test_summation_density_of_full_lattice_is_rest_density():
    dx = 1.0 / NX
    config = Config(
        capacity=NX * NX, dx=dx, lower=(0.0, 0.0), upper=(1.0, 1.0), periodic=(True, True)
    )
    x = jnp.asarray(lattice(NX, NX, dx))
    _, _, rho = geometry(config, x, jnp.full(NX * NX, lattice_mass(config, 1.7)))
    np.testing.assert_allclose(rho, 1.7, rtol=1e-12)


def test_divergence_of_linear_velocity_with_correction(jittered):
    """div of u = A x (trace A) is exact with the corrected kernel gradient."""
    config, x, pairs, mass, rho, volume = jittered
    a = jnp.array([[0.3, -0.8], [1.1, 0.5]])
    interior = np.all(np.abs(np.asarray(x) - 0.5) < 0.5 - 2 * config.cutoff, axis=1)
    u = x @ a.T
    correction = operators.correction_matrix(pairs, volume)
    div = operators.divergence(pairs, u, volume, correction)[interior]
    np.testing.assert_allclose(div, float(jnp.trace(a)), rtol=1e-10)
    jac = operators.difference_gradient(pairs, u, volume, correction)[interior]
    np.testing.assert_allclose(jac, np.broadcast_to(a, jac.shape), atol=1e-10)
    plain = operators.divergence(pairs, u, volume)[interior]
    assert float(jnp.max(jnp.abs(plain - jnp.trace(a)))) > 1e-3  # uncorrected: not exact
    # the one-sum divergence is the trace of the corrected Jacobian for any field
    wavy = jnp.stack([jnp.sin(7 * x[:, 1]) * x[:, 0], jnp.cos(5 * x[:, 0] * x[:, 1])], axis=1)
    for corr in (correction, None):
        trace = jnp.trace(
            operators.difference_gradient(pairs, wavy, volume, corr), axis1=1, axis2=2
        )
        div = operators.divergence(pairs, wavy, volume, corr)
        np.testing.assert_allclose(div, trace, rtol=0, atol=1e-12 * float(jnp.max(jnp.abs(trace))))


def test_correction_falls_back_to_identity_without_neighbours():
    config = Config(capacity=3, dx=0.1, lower=(0.0, 0.0), upper=(1.0, 1.0), periodic=(False,) * 2)
    x = jnp.array([[0.1, 0.1], [0.5, 0.5], [0.9, 0.9]])  # isolated particles
    _, pairs, _ = geometry(config, x, jnp.full(3, 1e-2))
    correction = operators.correction_matrix(pairs, jnp.full(3, 0.01))
    np.testing.assert_array_equal(correction, np.broadcast_to(np.eye(2), (3, 2, 2)))


def test_second_order_shift_transfer_restores_the_dropped_curvature_term(jittered):
    """Carrying u to positions shifted by dr (random directions, |dr| = 0.2 dx) to first
    order drops 1/2 dr.H.dr, whose mean is |dr|^2/4 lap u (a negative viscosity over many
    steps): the first-order error regresses onto |dr|^2/4 lap u with slope -1, the
    second-order transfer's with slope ~0."""
    config, x, pairs, mass, rho, volume = jittered
    k = 2 * np.pi

    def field(y):
        return jnp.stack(
            [
                jnp.sin(k * y[:, 0]) * jnp.cos(k * y[:, 1]),
                -jnp.cos(k * y[:, 0]) * jnp.sin(k * y[:, 1]),
            ],
            axis=1,
        )

    u = field(x)
    angle = np.random.default_rng(1).uniform(0, 2 * np.pi, x.shape[0])
    dr = jnp.asarray(0.2 * config.dx * np.stack([np.cos(angle), np.sin(angle)], axis=1))
    correction = operators.correction_matrix(pairs, volume)
    jac = operators.difference_gradient(pairs, u, volume, correction)
    first = u + jnp.einsum("nca,na->nc", jac, dr)
    terms = operators.laplacian_coefficients(config, pairs, volume)[..., None] * (
        u[:, None, :] - pairs.gather(u)
    )
    second = first + shifting.second_order_transfer(pairs, terms, dr)
    curvature = np.asarray(0.25 * jnp.sum(dr**2, axis=1)[:, None] * (-2 * k * k) * u).ravel()
    exact = field(x + dr)
    slopes = []
    for transfer in (first, second):
        error = np.asarray(transfer - exact).ravel()
        slopes.append(error @ curvature / (curvature @ curvature))
    print(
        f"slope of the transfer error on |dr|^2/4 lap u: first {slopes[0]:+.3f}, "
        f"second {slopes[1]:+.3f}"
    )
    assert -1.2 < slopes[0] < -0.8
    assert abs(slopes[1]) < 0.15


def test_shifts_stop_at_a_solid_surface_and_keep_their_other_part():
    """``stop_at_surfaces`` on random shifts of points around a disk: none that starts in the
    fluid ends inside it (the disk is convex, so cutting the normal part to the gap suffices),
    the tangential part and shifts away from the disk are kept, and points already inside
    move no deeper."""
    disk = Disk(center=(0.0, 0.0), radius=1.0)
    rng = np.random.default_rng(2)
    angle, radius = rng.uniform(0, 2 * np.pi, 4000), rng.uniform(0.9, 1.3, 4000)
    x = jnp.asarray(np.stack([radius * np.cos(angle), radius * np.sin(angle)], axis=1))
    shift = jnp.asarray(rng.normal(0.0, 0.1, (4000, 2)))
    normal = -jax.vmap(jax.grad(disk.sdf))(x)  # into the fluid
    gap = -disk.sdf(x)
    limited = shifting.stop_at_surfaces(shift, gap, normal)
    along, along_limited = (jnp.sum(s * normal, axis=1) for s in (shift, limited))
    tangent = jnp.stack([-normal[:, 1], normal[:, 0]], axis=1)
    outside, cut = gap >= 0, along < -jnp.maximum(gap, 0.0)
    assert int(jnp.sum(cut & outside)) > 200 and int(jnp.sum(cut & ~outside)) > 200
    assert float(jnp.max(jnp.where(outside, disk.sdf(x + limited), -1.0))) < 1e-12
    np.testing.assert_allclose(
        jnp.sum(limited * tangent, axis=1), jnp.sum(shift * tangent, axis=1), atol=1e-14
    )
    np.testing.assert_array_equal(limited[~cut], shift[~cut])
    np.testing.assert_allclose(along_limited[cut], -jnp.maximum(gap[cut], 0.0), atol=1e-14)


def _lattice_mode_deficits(nx: int, moment: str) -> tuple[float, float]:
    """1 - <L f, f> / <lap f, f> for f = sin(2 pi x) cos(2 pi y) on a periodic nx^2 lattice:
    the plain Laplacian's and the fourth-order one's (``fourth_order_laplacian``)."""
    dx = 1.0 / nx
    config = Config(
        capacity=nx * nx,
        dx=dx,
        lower=(0.0, 0.0),
        upper=(1.0, 1.0),
        periodic=(True, True),
        laplacian_moment=moment,
    )
    x = jnp.asarray(lattice(nx, nx, dx))
    _, pairs, _ = geometry(config, x, jnp.ones(nx * nx))
    coeff = operators.laplacian_coefficients(config, pairs, jnp.full(nx * nx, dx * dx))
    f = jnp.sin(2 * np.pi * x[:, 0]) * jnp.cos(2 * np.pi * x[:, 1])
    plain = jnp.sum(coeff * (f[:, None] - pairs.gather(f)), axis=1)
    fourth = operators.fourth_order_laplacian(pairs, coeff, plain, jnp.ones(nx * nx, bool))
    exact = -8 * np.pi**2 * f
    return tuple(float(1 - jnp.sum(lap * f) / jnp.sum(exact * f)) for lap in (plain, fourth))


def test_fourth_order_laplacian_converges_at_fourth_order_on_the_lattice():
    """The smoothing error of the Morris Laplacian on a Fourier mode falls as h^2; with
    beta_i <lap <lap f>> subtracted it falls as h^4 or faster (tensor renormalisation, NX 12
    and 24: plain 6.2e-2 and 1.6e-2, fourth order 5.1e-3 and 2.9e-4; measured)."""
    errors = {nx: _lattice_mode_deficits(nx, "tensor") for nx in (12, 24)}
    print({nx: f"plain {a:.2e}, fourth {b:.2e}" for nx, (a, b) in errors.items()})
    plain_order = np.log2(errors[12][0] / errors[24][0])
    fourth_order = np.log2(abs(errors[12][1]) / abs(errors[24][1]))
    assert errors[12][0] > 0 and 1.7 < plain_order < 2.4  # too weak, second order
    assert fourth_order > 3.5
    assert abs(errors[24][1]) < 0.05 * errors[24][0]


def test_fourth_order_laplacian_keeps_the_plain_one_outside_the_interior(jittered):
    """Where ``interior`` is False (a support with walls or buffers) the particle keeps the
    plain Laplacian exactly; elsewhere the correction acts."""
    config, x, pairs, mass, rho, volume = jittered
    coeff = operators.laplacian_coefficients(config, pairs, volume)
    f = jnp.stack([jnp.sin(2 * np.pi * x[:, 0]), jnp.cos(2 * np.pi * x[:, 1])], -1)
    plain = jnp.sum(coeff[..., None] * (f[:, None] - pairs.gather(f)), axis=1)
    interior = jnp.arange(len(x)) % 2 == 0
    fourth = operators.fourth_order_laplacian(pairs, coeff, plain, interior)
    np.testing.assert_array_equal(fourth[~interior], plain[~interior])
    assert float(jnp.min(jnp.abs(fourth[interior] - plain[interior]))) > 0


def test_fickian_shift_is_continuous_where_a_neighbour_crosses_the_support(jittered):
    """A neighbour moved from just inside the support of particle 0 to just outside (1e-7 dx
    apart): Xu's unweighted shift of particle 0 jumps (rbar and the sum lose a term), the
    Fickian shift, built on grad W (zero with its derivative at the support's edge), moves by
    a round-off amount."""
    config, x, pairs, mass, rho, volume = jittered
    x = np.asarray(x)
    d = x - x[0]
    d -= np.round(d)  # minimum image on the unit box
    r = np.linalg.norm(d, axis=1)
    k = int(np.argmin(np.abs(r - config.cutoff) + (r == 0)))
    fluid = jnp.ones(len(x), bool)
    args = (jnp.asarray(1.0), jnp.asarray(0.25 * config.h), jnp.asarray(0.2))
    shifts = {"xu": [], "fickian": []}
    for side in (-1.0, 1.0):
        moved = x.copy()
        moved[k] = x[0] + d[k] / r[k] * (config.cutoff + side * 1e-7 * config.dx)
        _, pairs_k, _ = geometry(config, jnp.asarray(np.mod(moved, 1.0)), mass)
        shifts["xu"].append(shifting.shifting_displacement(pairs_k, fluid, *args, config.dx)[0][0])
        shifts["fickian"].append(
            shifting.fickian_displacement(pairs_k, fluid, *args, config.h, config.dx)[0][0]
        )
    jump = {m: float(jnp.linalg.norm(a - b) / jnp.linalg.norm(a)) for m, (a, b) in shifts.items()}
    print("relative change of particle 0's shift across the support:", jump)
    assert jump["xu"] > 1e-2
    assert jump["fickian"] < 1e-6


def test_fickian_shift_pushes_a_displaced_particle_back():
    """On a lattice with one particle moved 0.2 dx towards a neighbour, its Fickian shift
    points back (against the displacement) and its neighbours' shifts are much smaller."""
    dx = 1.0 / NX
    config = Config(
        capacity=NX * NX, dx=dx, lower=(0.0, 0.0), upper=(1.0, 1.0), periodic=(True, True)
    )
    x = lattice(NX, NX, dx)
    i = NX * NX // 2 + NX // 2
    x[i, 0] += 0.2 * dx
    _, pairs, _ = geometry(config, jnp.asarray(x), jnp.ones(NX * NX))
    args = (jnp.asarray(1.0), jnp.asarray(0.25 * config.h), jnp.asarray(0.2))
    shift, capped = shifting.fickian_displacement(
        pairs, jnp.ones(NX * NX, bool), *args, config.h, dx
    )
    norms = np.linalg.norm(np.asarray(shift), axis=1)
    assert float(shift[i, 0]) < 0 and abs(float(shift[i, 1])) < 1e-12 * dx
    assert norms[i] == norms.max() and not bool(jnp.any(capped))


def test_fickian_anti_clumping_term_pushes_a_close_pair_harder():
    """Lind et al.'s (2012) term 1 + R (W_ij / W(dx))^4 weights the pairs closer than dx
    up: a particle moved 0.2 dx towards a neighbour is pushed back harder, in the same
    direction; on the undisturbed lattice the shift stays zero."""
    dx = 1.0 / NX
    config = Config(
        capacity=NX * NX, dx=dx, lower=(0.0, 0.0), upper=(1.0, 1.0), periodic=(True, True)
    )
    lattice_x = lattice(NX, NX, dx)
    x = lattice_x.copy()
    i = NX * NX // 2 + NX // 2
    x[i, 0] += 0.2 * dx
    fluid = jnp.ones(NX * NX, bool)
    args = (jnp.asarray(1.0), jnp.asarray(0.25 * config.h), jnp.asarray(0.2), config.h, dx)
    w_dx = float(config.kernel.w(dx, config.h))
    shifts = {}
    for name, points in (("disturbed", x), ("lattice", lattice_x)):
        _, pairs, _ = geometry(config, jnp.asarray(points), jnp.ones(NX * NX))
        for r in (0.0, 0.05):
            shift, capped = shifting.fickian_displacement(
                pairs, fluid, *args, clumping=r, w_spacing=w_dx
            )
            assert not bool(jnp.any(capped))
            shifts[name, r] = np.asarray(shift)
    plain, clumped = shifts["disturbed", 0.0][i], shifts["disturbed", 0.05][i]
    print(f"push back: plain {plain[0] / dx:.4f} dx, R 0.05 {clumped[0] / dx:.4f} dx")
    assert clumped[0] < 1.2 * plain[0] < 0 and abs(clumped[1]) < 1e-12 * dx
    assert np.max(np.abs(shifts["lattice", 0.05])) < 1e-12 * dx


def test_anti_clumping_term_is_refused_with_xu_shift_or_out_of_range():
    base = dict(capacity=16, dx=0.25, lower=(0.0, 0.0), upper=(1.0, 1.0), periodic=(False, False))
    Config(**base, shifting_model="fickian", shifting_clumping=0.2)  # accepted
    with pytest.raises(ValueError, match="shifting_clumping.*fickian"):
        Config(**base, shifting_model="xu", shifting_clumping=0.2)
    with pytest.raises(ValueError, match="shifting_clumping.*0, 1"):
        Config(**base, shifting_model="fickian", shifting_clumping=1.5)


def test_shepard_average_about_the_gradient_keeps_linear_fields_on_one_sided_supports(jittered):
    """The incremental projection's filter of the old pressure: averaged about the corrected
    linear expansion it is exact for a linear field even where only half the support is
    included (a wall's edge); the plain average is off by O(h |grad f|) there."""
    config, x, pairs, mass, rho, volume = jittered
    g = jnp.array([0.7, -1.3])
    x_np = np.asarray(x)
    away = np.all(np.abs(x_np - 0.5) < 0.5 - 2 * config.cutoff, axis=1)  # the periodic seam
    include = jnp.asarray(x_np[:, 0] < 0.5)
    edge = away & (np.abs(x_np[:, 0] - 0.5) < 0.5 * config.cutoff) & np.asarray(include)
    f = x @ g
    correction = operators.correction_matrix(pairs, volume)
    gradient = operators.difference_gradient(pairs, f, volume, correction)
    about = operators.shepard_average(config, pairs, f, volume, include, gradient)
    plain = operators.shepard_average(config, pairs, f, volume, include)
    err_about = float(jnp.max(jnp.abs(about - f)[edge]))
    err_plain = float(jnp.max(jnp.abs(plain - f)[edge]))
    print(
        f"one-sided edge: about the gradient {err_about:.1e}, plain {err_plain:.1e} "
        f"(dx {config.dx:.3g})"
    )
    assert edge.sum() > 10
    assert err_about < 1e-12
    assert err_plain > 0.1 * config.dx * float(jnp.abs(g[0]))


def test_shepard_average_damps_the_particle_scale_mode(jittered):
    """The lattice's checkerboard (-1)^(i + j), the mode the approximate projection's
    corrected gradient hardly sees, loses most of its amplitude in one average."""
    config, x, pairs, mass, rho, volume = jittered
    index = np.arange(NX * NX)
    mode = jnp.asarray((-1.0) ** (index // NX + index % NX))
    everyone = jnp.ones(NX * NX, dtype=bool)
    correction = operators.correction_matrix(pairs, volume)
    gradient = operators.difference_gradient(pairs, mode, volume, correction)
    averaged = operators.shepard_average(config, pairs, mode, volume, everyone, gradient)
    ratio = float(jnp.sqrt(jnp.mean(averaged**2)))
    print(f"checkerboard rms after one average: {ratio:.3f}")
    assert ratio < 0.5
