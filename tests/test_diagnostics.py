"""Wake diagnostics: Strouhal number and lift spectrum on synthetic lift signals (accuracy,
windowing, non-uniform sampling, gradient against finite differences, smoothness in the
frequency), the lift envelope's growth rates (Stuart-Landau), signal statistics, the line
probe's time-averaged profile, recirculation length and the flow regime."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxsph  # noqa: F401  (enables float64)
from jaxsph.diagnostics import (
    MIN_PERIODS,
    ControlVolume,
    LineProbe,
    control_volume_force,
    lift_envelope,
    lift_spectrum,
    line_mean,
    line_sums,
    recirculation_length,
    regime,
    running_mean,
    signal_stats,
    strouhal_number,
    window_note,
)

DT = 0.03
TIME = np.arange(0.0, 200.0 + 1e-9, DT)


def _lift(t, f, *, amp=0.8, phase=0.3, noise=0.05, drift=0.002, seed=0):
    """Synthetic Cl(t): a sine of frequency f, white noise and a linear drift."""
    rng = np.random.default_rng(seed)
    return amp * np.sin(2 * np.pi * f * t + phase) + noise * rng.standard_normal(t.size) + drift * t


@pytest.mark.parametrize("f", [0.165, 0.2])
def test_strouhal_recovers_the_shedding_frequency(f):
    assert float(strouhal_number(TIME, _lift(TIME, f))) == pytest.approx(f, rel=3e-3)
    # St = f D / U: the same signal with D = 2, U = 4
    st = strouhal_number(TIME, _lift(TIME, f), diameter=2.0, speed=4.0)
    assert float(st) == pytest.approx(f / 2, rel=3e-3)


@pytest.mark.parametrize("f", [0.165, 0.2])
def test_strouhal_analyses_only_the_window(f):
    # an initial transient at another frequency is ignored with a short window (8 periods)
    lift = np.where(TIME < 120.0, _lift(TIME, 0.11, amp=2.0), _lift(TIME, f))
    assert float(strouhal_number(TIME, lift, window=50.0)) == pytest.approx(f, rel=3e-3)
    assert float(strouhal_number(TIME, lift)) == pytest.approx(0.11, rel=3e-3)


@pytest.mark.parametrize("f", [0.165, 0.2])
def test_strouhal_with_non_uniform_sampling(f):
    rng = np.random.default_rng(1)
    jittered = TIME + rng.uniform(-0.4, 0.4, TIME.size) * DT
    scattered = np.sort(rng.uniform(0.0, 200.0, TIME.size))
    for t in (jittered, scattered):
        assert float(strouhal_number(t, _lift(t, f))) == pytest.approx(f, rel=3e-3)


def test_strouhal_gradient_matches_central_differences():
    lift = _lift(TIME, 0.165, noise=0.0) + 0.1 * np.sin(2 * np.pi * 0.5 * TIME)
    st = jax.jit(lambda cl: strouhal_number(TIME, cl))
    grad = np.asarray(jax.jit(jax.grad(lambda cl: strouhal_number(TIME, cl)))(lift))
    assert np.all(np.isfinite(grad)) and np.any(grad != 0.0)
    rng = np.random.default_rng(2)
    directions = [rng.standard_normal(TIME.size) for _ in range(3)]
    directions.append(np.cos(2 * np.pi * 0.17 * TIME))  # pulls the peak towards 0.17
    eps = 1e-4
    for v in directions:
        fd = (float(st(lift + eps * v)) - float(st(lift - eps * v))) / (2 * eps)
        assert grad @ v == pytest.approx(fd, rel=1e-5)


def test_strouhal_varies_smoothly_with_the_frequency():
    # the sweep crosses several bins of the coarse peak search: a grid-snapping estimator
    # would step by ~1e-3 here, 20 times the sweep increment
    freqs = jnp.linspace(0.164, 0.166, 41)
    sweep = jax.jit(
        jax.vmap(
            lambda f: strouhal_number(TIME, 0.5 * jnp.sin(2 * jnp.pi * f * TIME) + 1e-3 * TIME)
        )
    )
    st = np.asarray(sweep(freqs))
    np.testing.assert_allclose(st, freqs, atol=1e-6)
    np.testing.assert_allclose(np.diff(st) / np.diff(np.asarray(freqs)), 1.0, atol=1e-3)


def test_lift_spectrum_grid_and_peak():
    amp, f = 0.8, 0.2
    freq, power = lift_spectrum(TIME, _lift(TIME, f, amp=amp), n_freq=4096)
    span = TIME[-1] - TIME[0]
    assert freq.shape == power.shape == (4096,)
    assert float(freq[0]) == pytest.approx(1 / span)
    assert float(freq[-1]) == pytest.approx((TIME.size - 1) / (2 * span))
    assert np.all(np.asarray(power) >= 0.0)
    peak = int(jnp.argmax(power))
    assert abs(float(freq[peak]) - f) <= float(freq[1] - freq[0])
    # normalised to amplitude^2 at the peak (the grid point is off-peak by <= half a step)
    assert float(jnp.max(power)) == pytest.approx(amp**2, rel=0.1)
    # the window restricts the analysed tail: the resolution becomes 1/window
    freq, _ = lift_spectrum(TIME, _lift(TIME, f), window=50.0, n_freq=8)
    assert float(freq[0]) == pytest.approx(1 / 50.0, rel=1e-3)


def test_window_must_be_positive():
    with pytest.raises(ValueError, match="window"):
        strouhal_number(TIME, _lift(TIME, 0.2), window=0.0)


def test_lift_envelope_recovers_the_stuart_landau_growth_and_saturation():
    """A(t) of dA/dt = sigma A - l A^3 (growth from noise level to saturation) and an
    exponential decay, each under a sine at the shedding frequency with white noise of 0.02:
    the regression of d ln A / dt on A^2 gives back sigma and l, the decay its rate."""
    sigma, a0, a_sat, f = 0.08, 0.01, 0.3, 0.15
    rng = np.random.default_rng(1)
    noise = 0.02 * rng.standard_normal(TIME.size)
    amp = a_sat / np.sqrt(1 + (a_sat**2 / a0**2 - 1) * np.exp(-2 * sigma * TIME))
    lift = 0.02 + amp * np.sin(2 * np.pi * f * TIME + 0.3) + noise
    env = np.asarray(lift_envelope(TIME, lift, f))
    inner = (TIME > 10) & (TIME < 190)
    assert np.abs(env - amp)[inner].max() < 0.02
    rate = np.gradient(np.log(env), TIME)
    sel = inner & (env > 0.03) & (env < 0.25)
    slope, intercept = np.polyfit(env[sel] ** 2, rate[sel], 1)
    assert intercept == pytest.approx(sigma, rel=0.05)
    assert -slope == pytest.approx(sigma / a_sat**2, rel=0.1)

    decay = 0.3 * np.exp(-0.05 * TIME) * np.sin(2 * np.pi * f * TIME) + noise
    env = np.asarray(lift_envelope(TIME, decay, f))
    early = (TIME > 10) & (TIME < 60)
    assert np.polyfit(TIME[early], np.log(env[early]), 1)[0] == pytest.approx(-0.05, rel=0.05)
    # a steady sine: a flat envelope at its amplitude, except within two smoothing times
    # (1 / (2 pi band f) = 5.3 here) of the record's ends, where the mirror image joins it
    env = np.asarray(lift_envelope(TIME, 0.5 * np.sin(2 * np.pi * f * TIME), f))
    np.testing.assert_allclose(env[(TIME > 20) & (TIME < 180)], 0.5, rtol=1e-3)
    with pytest.raises(ValueError, match="band"):
        lift_envelope(TIME, decay, f, band=1.5)
    with pytest.raises(ValueError, match="frequency"):
        lift_envelope(TIME, decay, 0.0)


def test_signal_stats_of_a_sine():
    amp, f, mean = 0.7, 0.2, 1.3
    t = np.linspace(0.0, 200.0, 6001)  # 40 whole periods
    stats = {
        k: float(v) for k, v in signal_stats(t, mean + amp * np.sin(2 * np.pi * f * t)).items()
    }
    assert stats["mean"] == pytest.approx(mean, abs=1e-12)
    assert stats["rms"] == pytest.approx(amp / np.sqrt(2), rel=1e-12)
    # the samples miss the crests by at most half a step
    assert amp * np.cos(np.pi * f * (t[1] - t[0])) <= stats["amplitude"] <= amp
    # only the window counts: a large start-up transient before t = 100 is ignored
    signal = np.where(t < 100.0, 5.0 * np.cos(t), mean + amp * np.sin(2 * np.pi * f * t))
    windowed = {k: float(v) for k, v in signal_stats(t, signal, window=50.0).items()}
    assert windowed == pytest.approx(stats, rel=1e-12)


def test_running_mean_removes_fast_noise_and_keeps_slow_signal():
    t = np.linspace(0.0, 50.0, 5001)  # dt = 0.01
    slow = np.sin(2 * np.pi * 0.2 * t)
    noisy = slow + 0.5 * np.sin(2 * np.pi * 10.0 * t)  # period 0.1 = 10 samples
    smooth = np.asarray(running_mean(noisy, half=5))  # width 11 samples = 0.11
    gain = np.sinc(0.2 * 0.11)  # sin(pi f w) / (pi f w) of the slow component
    inner = slice(10, -10)
    np.testing.assert_allclose(smooth[inner], gain * slow[inner], atol=0.06)
    assert np.abs(smooth[inner] - slow[inner]).max() < np.abs(noisy - slow).max() / 5
    np.testing.assert_array_equal(running_mean(noisy, half=0), noisy)


X_REAR = 0.5
X = np.arange(-2.0, 15.0, 0.02)


def _wake(deficit, length_scale=1.5):
    """u(x) = 1 - deficit exp(-(x - x_rear) / b) behind the body, an arbitrary 0.3 elsewhere:
    zero at x_rear + b log(deficit) when deficit > 1."""
    behind = np.exp(-(X - X_REAR) / length_scale)
    return np.where(X > X_REAR, 1.0 - deficit * behind, 0.3)


def test_recirculation_length_of_an_exponential_wake():
    length = recirculation_length(X, _wake(2.5), x_rear=X_REAR)
    assert float(length) == pytest.approx(1.5 * np.log(2.5), abs=1e-4)


def test_recirculation_length_without_recirculation_or_recovery():
    no_bubble = _wake(0.5)
    assert float(recirculation_length(X, no_bubble, x_rear=X_REAR)) == 0.0
    grad = jax.grad(lambda u: recirculation_length(X, u, x_rear=X_REAR))(no_bubble)
    np.testing.assert_array_equal(grad, 0.0)
    never = np.where(X > X_REAR, -0.2, 0.3)
    assert np.isnan(float(recirculation_length(X, never, x_rear=X_REAR)))
    beyond_samples = _wake(1e6)  # would recover at x ~ 21
    assert np.isnan(float(recirculation_length(X, beyond_samples, x_rear=X_REAR)))


def test_recirculation_length_gradient_matches_central_differences():
    u = _wake(2.5)
    length = jax.jit(lambda u: recirculation_length(X, u, x_rear=X_REAR))
    grad = np.asarray(jax.jit(jax.grad(lambda u: recirculation_length(X, u, x_rear=X_REAR)))(u))
    (support,) = np.nonzero(grad)
    assert support.size == 2 and support[1] == support[0] + 1
    assert u[support[0]] < 0.0 <= u[support[1]]
    rng = np.random.default_rng(3)
    eps = 1e-6
    for v in [*np.eye(X.size)[support], rng.standard_normal(X.size)]:
        fd = (float(length(u + eps * v)) - float(length(u - eps * v))) / (2 * eps)
        assert grad @ v == pytest.approx(fd, rel=1e-6)


def test_regime_needs_a_lift_amplitude_and_a_period_in_the_window():
    assert regime(0.0, 3.0) == "steady"
    assert regime(0.0199, 3.0) == "steady"
    assert regime(0.02, 3.0) == "shedding"
    assert regime(jnp.asarray(0.4), jnp.asarray(1.0)) == "shedding"
    assert regime(0.05, 3.0, threshold=0.1) == "steady"
    # a large but slow fluctuation, below the window's frequency resolution, is no shedding
    assert regime(0.4, 0.99) == "steady"
    assert regime(0.4, float("nan")) == "steady"


@pytest.mark.parametrize("periods, bound", [(1.5, 0.25), (2.0, 5e-3), (3.0, 1e-3)])
def test_strouhal_error_from_a_few_periods_in_the_window(periods, bound):
    """The bias that ``window_note``'s MIN_PERIODS guards against, over eight phases."""
    f = 0.16
    t = np.linspace(0.0, 100.0, 5001)
    errors = [
        float(strouhal_number(t, np.sin(2 * np.pi * f * t + phase), window=periods / f)) / f - 1
        for phase in np.linspace(0.0, np.pi, 8, endpoint=False)
    ]
    print(f"{periods} periods: St error {min(errors):+.4f} to {max(errors):+.4f}")
    assert max(abs(e) for e in errors) < bound
    if periods < MIN_PERIODS:
        assert min(errors) < -0.1 * bound


def test_a_lift_period_longer_than_the_window_is_flagged_and_counts_as_steady():
    t = np.linspace(0.0, 100.0, 5001)
    f, window = 0.12, 8.0  # under one period in the window
    periods = float(strouhal_number(t, 0.3 * np.sin(2 * np.pi * f * t), window=window)) * window
    assert periods < 1
    assert regime(0.3, periods, threshold=0.08) == "steady"
    assert "counts as steady" in window_note(0.3, periods, window, threshold=0.08)
    assert "biased low" in window_note(0.3, 1.5, window, threshold=0.08)
    assert window_note(0.3, MIN_PERIODS, window, threshold=0.08) is None
    assert window_note(0.05, 0.5, window, threshold=0.08) is None  # no fluctuation to resolve


def test_line_probe_bins_the_volume_weighted_velocity_of_the_strip():
    """u_x = a + b x + c (y - y0)^2 on a lattice: each bin of the strip |y - y0| < dx holds the
    rows y0 +- dx/2, whose volume-weighted mean is a + b x_centre + c dx^2 / 4 exactly."""
    dx, y0, a, b, c = 0.1, 2.0, -0.4, 0.3, 5.0
    gx, gy = np.meshgrid((np.arange(60) + 0.5) * dx, (np.arange(40) + 0.5) * dx, indexing="ij")
    position = np.stack([gx.ravel(), gy.ravel()], axis=1)
    u_x = a + b * position[:, 0] + c * (position[:, 1] - y0) ** 2
    fluid = np.ones(len(u_x), bool)
    # walls or free slots on the same places, with a velocity that would show if counted
    position = np.concatenate([position, position[::7]])
    u_x = np.concatenate([u_x, np.full(len(u_x[::7]), 100.0)])
    fluid = np.concatenate([fluid, np.zeros(len(u_x) - len(fluid), bool)])
    volume = np.full(len(u_x), dx**2)
    probe = LineProbe(x_start=1.0, y=y0, bin_width=2 * dx, n_bins=20, half_width=dx)
    flux, occupied = (np.asarray(v) for v in line_sums(probe, position, u_x, volume, fluid))
    centres = np.asarray(probe.centres())
    np.testing.assert_allclose(flux / occupied, a + b * centres + c * dx**2 / 4, rtol=1e-12)
    # two rows of two columns per bin; nothing outside the strip or the probe's x range
    np.testing.assert_allclose(occupied, 4 * dx**2, rtol=1e-12)


def test_line_mean_is_the_ratio_of_time_integrals_over_the_window():
    time = np.array([0.0, 1.0, 2.0, 3.0])
    flux = np.array([[9.0, 9.0], [1.0, 0.0], [3.0, 0.0], [2.0, 4.0]])
    occupied = np.array([[1.0, 1.0], [1.0, 0.0], [2.0, 0.0], [1.0, 2.0]])
    mean = np.asarray(line_mean(time, flux, occupied, window=2.0))
    # trapezoidal weights 1/2, 1, 1/2 on t = 1, 2, 3; sample t = 0 lies outside the window
    np.testing.assert_allclose(mean, [(0.5 + 3 + 1) / (0.5 + 2 + 0.5), 2.0 / 1.0])
    assert float(line_mean(time, flux, 0 * occupied, window=2.0)[0]) == 0.0


def _lattice_outside_disk(dx, radius=0.5, half=2.0):
    """Lattice points in [-half, half]^2 outside a disk at the origin, with their volumes."""
    axis = (np.arange(round(2 * half / dx)) + 0.5) * dx - half
    x, y = np.meshgrid(axis, axis, indexing="ij")
    pts = np.stack([x.ravel(), y.ravel()], axis=1)
    pts = pts[np.hypot(pts[:, 0], pts[:, 1]) > radius]
    return jnp.asarray(pts), jnp.full(len(pts), dx * dx)


@pytest.mark.parametrize("stokes", [False, True])
def test_control_volume_force_recovers_the_force_of_an_exact_field(stokes):
    """Around a disk of radius R: a linear pressure p = p0 + G . x at rest (Du/Dt = -G / rho)
    exerts -G A on it (A: the body's area, pi R^2 less the lattice's staircase) whatever p0;
    a uniform shear u = (g y, 0) at rest in the inertia
    (Du/Dt = 0, tau_xy = mu g) exerts none, since int tau . grad chi dV = -oint tau . n = 0 for
    a constant stress. The ring's quadrature on a lattice of spacing 0.02 holds both to 5e-4
    (measured 1.3e-4)."""
    radius, g, mu = 0.5, np.array([0.3, -0.7]), 0.05
    pos, vol = _lattice_outside_disk(0.02, radius)
    fluid = jnp.ones(len(pos), bool)
    ring = ControlVolume(center=(0.0, 0.0), inner=2 * radius, outer=3 * radius)
    if stokes:
        grad_u = jnp.zeros((len(pos), 2, 2)).at[:, 0, 1].set(1.7)  # du_x/dy
        accel, pressure, expected = jnp.zeros_like(pos), jnp.zeros(len(pos)), np.zeros(2)
    else:
        grad_u = jnp.zeros((len(pos), 2, 2))
        accel = jnp.broadcast_to(-jnp.asarray(g), pos.shape)  # rho = 1
        pressure = 5.0 + pos @ jnp.asarray(g)
        # the body the lattice leaves: the square's area less the particles' volume
        expected = -g * (4.0**2 - float(jnp.sum(vol)))
    force = control_volume_force(ring, pos, accel, pressure, grad_u, vol, vol, mu, fluid)
    scale = np.linalg.norm(g) * np.pi * radius**2
    assert np.abs(np.asarray(force) - expected).max() < 5e-4 * scale
