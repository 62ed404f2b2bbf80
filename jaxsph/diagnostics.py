"""Post-processing of flow-past-a-cylinder runs: Strouhal number and spectrum of the lift
coefficient, window statistics of a force coefficient, the envelope of the lift's oscillation
and its growth rate (``lift_envelope``, ``envelope_growth``, ``landau_fit``), the
time-averaged velocity on a line (``LineProbe``, recorded in each step), recirculation (wake)
length and the steady/shedding regime. Everything is non-dimensional (lengths in diameters D,
times in D/U) and, except the host-side growth fits and ``sph_interpolate``, written with
``jax.numpy``, so it takes numpy or jax arrays. The Strouhal estimator is built to be
smooth in the signal: the integer peak search on the spectrum only selects a frequency band, and
the frequency itself is a soft-argmax of the windowed Fourier power over that band, a smooth
function of the lift values whose band edges sit at the nulls of the Hann main lobe. Its
``jax.grad`` with respect to the lift history is therefore finite and meaningful, and St varies
continuously with the shedding frequency instead of snapping to a frequency grid.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float

_HALF_WIDTH = 2.0  # soft-argmax band half-width in units of 1/T: the Hann main lobe
_N_REFINE = 129  # frequencies in the soft-argmax band (spacing 1/(32 T))
_SHARPNESS = 4  # power exponent q of the soft-argmax
_ZERO_PAD = 4  # zero padding of the coarse FFT: its bins are <= 1/(4 T) apart
_CHUNK = 256  # frequencies per batch in lift_spectrum: memory ~ _CHUNK * n_samples
MIN_PERIODS = 2.0  # periods in the window below which the Strouhal estimate is flagged


class MeasurementWarning(UserWarning):
    """A run's measurement is not resolved by its settings (e.g. St from too short a window)."""


def _window(time: ArrayLike, window: float | None):
    """Samples with ``time >= time[-1] - window`` and their trapezoidal quadrature weights.

    Returns ``(inside, tau, weight)``: the in-window mask, the time since the first in-window
    sample (0 outside the window, ``tau[-1]`` is the window length T) and the trapezoidal weights
    of the in-window samples (0 outside, they sum to T), so sums are time integrals even for
    non-uniform sampling.
    """
    if window is not None and not window > 0:
        raise ValueError(f"window must be positive, got {window}")
    t = jnp.asarray(time)
    inside = t >= (t[0] if window is None else t[-1] - window)
    tau = jnp.where(inside, t - jnp.min(jnp.where(inside, t, t[-1])), 0.0)
    ends = jnp.concatenate([tau[:1], tau, tau[-1:]])
    return inside, tau, 0.5 * (ends[2:] - ends[:-2])


def _tapered(time: ArrayLike, signal: ArrayLike, window: float | None):
    """Mean-free, Hann-tapered signal on the window: ``(tau, y, weight, norm, n)``.

    ``y_k = h_k (x_k - <x>)`` with ``h = sin^2(pi tau / T)`` the Hann taper and
    ``<x> = sum(w x) / T`` the time mean (w: quadrature weights, returned as ``weight``);
    ``norm = sum(w h) / 2`` (~T/4) is the Fourier amplitude of a unit sine; n is the number of
    in-window samples.
    """
    inside, tau, weight = _window(time, window)
    x = jnp.where(inside, jnp.asarray(signal), 0.0)
    mean = jnp.sum(weight * x) / tau[-1]
    taper = jnp.sin(jnp.pi * tau / tau[-1]) ** 2
    return tau, taper * (x - mean), weight, 0.5 * jnp.sum(weight * taper), jnp.sum(inside)


def _power_at(tau, y, weight, norm, freq):
    """Fourier power ``|sum_k w_k y_k exp(-2 pi i f tau_k) / norm|^2`` at one frequency [U/D].

    A sine of amplitude A at frequency f gives ``P(f) ~= A^2``.
    """
    phase = 2.0 * jnp.pi * freq * tau
    wy = weight * y
    return (jnp.sum(wy * jnp.cos(phase)) ** 2 + jnp.sum(wy * jnp.sin(phase)) ** 2) / norm**2


def lift_spectrum(
    time: Float[ArrayLike, " n"],
    lift: Float[ArrayLike, " n"],
    *,
    window: float | None = None,
    n_freq: int = 2048,
) -> tuple[Float[Array, " n_freq"], Float[Array, " n_freq"]]:
    """Windowed Fourier power spectrum of the lift coefficient, for plots.

    On the samples with ``time >= time[-1] - window`` (all if ``window`` is None), of length T,
    the time mean is removed, a Hann taper ``sin^2(pi (t - t_0) / T)`` is applied and the
    discrete-time Fourier power ``P(f) = |sum_k w_k x_k exp(-2 pi i f t_k)|^2`` is evaluated
    directly (so non-uniform sampling is fine), with w_k the taper times the trapezoidal weight.
    P is normalised so that a sine of amplitude A has a peak of height ~A^2.

    Args:
        time: sample times [D/U], ascending.
        lift: lift coefficient Cl at those times.
        window: length of the analysed tail of the signal [D/U]; None for all of it.
        n_freq: number of frequencies, evenly spaced from 1/T to the Nyquist frequency
            ``(n - 1) / (2 T)`` of the n in-window samples.

    Returns:
        ``(freq, power)``: frequencies [U/D] and the power at them [Cl^2].
    """
    tau, y, weight, norm, n = _tapered(time, lift, window)
    freq = jnp.linspace(1.0 / tau[-1], (n - 1) / (2.0 * tau[-1]), n_freq)
    power = jax.lax.map(lambda f: _power_at(tau, y, weight, norm, f), freq, batch_size=_CHUNK)
    return freq, power


def strouhal_number(
    time: Float[ArrayLike, " n"],
    lift: Float[ArrayLike, " n"],
    *,
    diameter: float = 1.0,
    speed: float = 1.0,
    window: float | None = None,
) -> Float[Array, ""]:
    """Strouhal number ``St = f D / U`` of the dominant frequency f of the lift signal.

    The signal is windowed as in ``lift_spectrum`` (tail of length T, mean removed, Hann taper).
    The peak is located on a zero-padded FFT of the tapered signal resampled (linear
    interpolation) onto a uniform grid, with bins at most 1/(4T) apart, searched between 1/T and
    the Nyquist frequency. This integer search carries no gradient; it only places the band
    ``|f - f_peak| <= 2/T``, the Hann main lobe. The frequency is then the soft-argmax

        f* = sum_j f_j P(f_j)^4 / sum_j P(f_j)^4

    over 129 frequencies evenly spaced in that band, with P the direct (non-uniform) Fourier power
    of ``lift_spectrum``. For a sinusoid the main lobe is symmetric, so f* is its frequency, and
    P^4 vanishes at the lobe edges, so f* varies smoothly with the signal and is differentiable
    with respect to ``lift`` (the band moving with ``f_peak`` changes f* only negligibly).

    Args:
        time: sample times [D/U], ascending, uniform or not.
        lift: lift coefficient Cl at those times.
        diameter: cylinder diameter D, in the units of ``time * speed``.
        speed: free-stream speed U.
        window: length of the analysed tail of the signal [D/U]; None for all of it. The
            frequency resolution is 1/T, so the window should hold several shedding periods.

    Returns:
        St as a 0-d array, differentiable with respect to ``lift``.
    """
    tau, y, weight, norm, n = _tapered(time, lift, window)
    span = tau[-1]
    size = tau.shape[0]
    uniform = jnp.interp(jnp.linspace(0.0, span, size), tau, jax.lax.stop_gradient(y))
    n_fft = 1 << (_ZERO_PAD * size - 1).bit_length()
    coarse = jnp.abs(jnp.fft.rfft(uniform, n=n_fft))
    coarse_freq = jnp.fft.rfftfreq(n_fft, d=span / (size - 1))
    band = (coarse_freq >= 1.0 / span) & (coarse_freq <= (n - 1) / (2.0 * span))
    f_peak = coarse_freq[jnp.argmax(jnp.where(band, coarse, -1.0))]
    freq = f_peak + jnp.linspace(-_HALF_WIDTH, _HALF_WIDTH, _N_REFINE) / span
    power = jax.vmap(lambda f: _power_at(tau, y, weight, norm, f))(freq)
    sharp = (power / jax.lax.stop_gradient(jnp.max(power))) ** _SHARPNESS
    return jnp.sum(freq * sharp) / jnp.sum(sharp) * diameter / speed


def signal_stats(
    time: Float[ArrayLike, " n"], signal: Float[ArrayLike, " n"], *, window: float | None = None
) -> dict[str, Float[Array, ""]]:
    """Statistics of a signal (e.g. Cl or Cd) over ``time >= time[-1] - window``.

    Time averages use trapezoidal weights (``<g> = sum_k w_k g_k / T``), so non-uniform
    sampling is handled.

    Args:
        time: sample times [D/U], ascending.
        signal: signal values at those times.
        window: length of the analysed tail [D/U]; None for all of it.

    Returns:
        ``{"mean": <x>, "rms": sqrt(<(x - <x>)^2>), "amplitude": (max x - min x) / 2}`` as
        0-d arrays (differentiable with respect to ``signal``), in the units of ``signal``.
    """
    inside, tau, weight = _window(time, window)
    x = jnp.asarray(signal)
    mean = jnp.sum(weight * jnp.where(inside, x, 0.0)) / tau[-1]
    var = jnp.sum(weight * jnp.where(inside, x - mean, 0.0) ** 2) / tau[-1]
    high = jnp.max(jnp.where(inside, x, -jnp.inf))
    low = jnp.min(jnp.where(inside, x, jnp.inf))
    return {"mean": mean, "rms": jnp.sqrt(var), "amplitude": (high - low) / 2}


def lift_envelope(
    time: Float[ArrayLike, " n"],
    lift: Float[ArrayLike, " n"],
    frequency: float,
    *,
    band: float = 0.2,
) -> Float[Array, " n"]:
    """Envelope A(t) of the lift's oscillation at ``frequency`` [U/D], for growth rates.

    The modulus of the analytic signal (Gabor 1946) of the lift band-passed around
    ``frequency``: the FFT of the mean-free signal, extended by its mirror image (so the record
    has no jump where the FFT wraps it), weighted on the positive frequencies by the Gaussian
    ``2 exp(-(f' - f)^2 / (2 (band f)^2))``, zeroed on the negative ones, transformed back.
    For ``A(t) sin(2 pi f t + phi)`` it returns A(t) smoothed over about
    ``1 / (2 pi band f)`` in time, so ``d ln A / dt`` is the growth rate of the shedding mode
    (the Stuart-Landau amplitude equation's ``sigma - l A^2``: the linear rate sigma where A is
    small). The band keeps out the particle noise of the force away from the shedding
    frequency. Uniform sampling; within about two smoothing times of the record's ends, where
    the mirror image joins it, A is biased (a steady sine's by up to 6 %).
    """
    if not 0 < band < 1:
        raise ValueError(f"band must be in (0, 1), got {band}")
    if not frequency > 0:
        raise ValueError(f"frequency must be positive, got {frequency}")
    t = jnp.asarray(time)
    x = jnp.asarray(lift)
    n = x.shape[0]
    x = x - jnp.mean(x)
    spectrum = jnp.fft.fft(jnp.concatenate([x, x[::-1]]))
    f = jnp.fft.fftfreq(2 * n, (t[-1] - t[0]) / (n - 1))
    gain = jnp.where(f > 0, 2 * jnp.exp(-0.5 * ((f - frequency) / (band * frequency)) ** 2), 0)
    return jnp.abs(jnp.fft.ifft(gain * spectrum))[:n]


def envelope_growth(time: ArrayLike, envelope: ArrayLike) -> float:
    """Growth rate d ln A / dt of an envelope (``lift_envelope``): the least-squares slope of
    ln A against time (host-side float; NaN for fewer than 3 samples)."""
    import numpy as np

    t, a = np.asarray(time, np.float64), np.asarray(envelope, np.float64)
    if t.size < 3:
        return float("nan")
    return float(np.polyfit(t, np.log(a), 1)[0])


def landau_fit(time: ArrayLike, envelope: ArrayLike, a_lo: float, a_hi: float) -> dict:
    """Fit the Stuart-Landau amplitude equation d ln A / dt = sigma - l A^2 to a growth phase.

    The fit is the least-squares line of d ln A / dt (central differences) against A^2 over
    the samples with ``a_lo < A`` before A first exceeds ``a_hi``: sigma is the linear growth
    rate of the mode [U/D] and l its Landau constant. Host-side (numpy).

    Returns:
        ``{"sigma", "l", "t_start", "t_end", "samples"}`` (t: the fitted samples' range).

    Raises:
        ValueError: fewer than 3 samples in the growth phase.
    """
    import numpy as np

    t, a = np.asarray(time, np.float64), np.asarray(envelope, np.float64)
    above = a > a_hi
    growth = np.arange(t.size) < (np.argmax(above) if above.any() else t.size)
    sel = growth & (a > a_lo)
    if sel.sum() < 3:
        raise ValueError(f"fewer than 3 samples with {a_lo:g} < A before A > {a_hi:g}")
    slope, sigma = np.polyfit(a[sel] ** 2, np.gradient(np.log(a), t)[sel], 1)
    return {
        "sigma": float(sigma),
        "l": float(-slope),
        "t_start": float(t[sel].min()),
        "t_end": float(t[sel].max()),
        "samples": int(sel.sum()),
    }


@dataclasses.dataclass(frozen=True)
class LineProbe:
    """Bins of width ``bin_width`` along the line y = ``y`` from x = ``x_start``, over the strip
    |y_j - y| < ``half_width``.

    Each step records, per bin, ``sum_j V_j u_x,j`` and ``sum_j V_j`` over the fluid in it
    (``line_sums``); the time-averaged streamwise velocity of bin b is the ratio of their time
    integrals (``line_mean``): a volume-weighted average over all particles that passed through
    the bin, which needs no interpolation and has no void bias. The strip's half-width biases
    it by ~ u_yy half_width^2 / 6 (zero first moment: the strip is symmetric about the line).
    """

    x_start: float
    y: float
    bin_width: float
    n_bins: int
    half_width: float

    def centres(self):
        """x of the bin centres."""
        return self.x_start + (jnp.arange(self.n_bins) + 0.5) * self.bin_width


@jax.named_scope("diagnostics")
def line_sums(probe: LineProbe, position, u_x, volume, fluid):
    """Per-bin ``(sum V u_x, sum V)`` of the fluid particles in the probe's strip."""
    rel = (position[:, 0] - probe.x_start) / probe.bin_width
    inside = fluid & (rel >= 0) & (rel < probe.n_bins)
    inside = inside & (jnp.abs(position[:, 1] - probe.y) < probe.half_width)
    bin_index = jnp.where(inside, jnp.floor(rel), probe.n_bins).astype(jnp.int32)
    weight = jnp.where(inside, volume, 0.0)
    sums = jax.ops.segment_sum(
        jnp.stack([weight * u_x, weight], axis=1), bin_index, num_segments=probe.n_bins + 1
    )
    return sums[:-1, 0], sums[:-1, 1]


@dataclasses.dataclass(frozen=True)
class ControlVolume:
    """A ring around a body for the control-volume force: the weight chi(r) of the distance r
    from ``center`` is 1 inside r = ``inner``, 0 outside r = ``outer``, and the smoothstep
    1 - 3 s^2 + 2 s^3, s = (r - inner) / (outer - inner), between (continuous gradient)."""

    center: tuple[float, float]
    inner: float
    outer: float

    def weight(self, position):
        """chi and grad chi at ``position`` [N, 2]."""
        rel = position - jnp.asarray(self.center, position.dtype)[None, :]
        r2 = jnp.sum(rel**2, axis=-1)
        # double where: d sqrt / dx is infinite at the centre (no fluid there, but traced)
        r = jnp.sqrt(jnp.where(r2 > 0, r2, 1.0))
        s = jnp.clip((r - self.inner) / (self.outer - self.inner), 0.0, 1.0)
        chi = 1.0 - 3.0 * s**2 + 2.0 * s**3
        dchi_dr = -6.0 * s * (1.0 - s) / (self.outer - self.inner)
        return chi, (dchi_dr / r)[:, None] * rel


@jax.named_scope("diagnostics")
def control_volume_force(
    volume_spec: ControlVolume,
    position,
    acceleration,
    pressure,
    velocity_gradient,
    mass,
    volume,
    viscosity,
    fluid,
):
    """Force of the fluid on the body inside a ``ControlVolume`` from the momentum the step
    gives the fluid around it (the weighted control-volume form of the momentum balance,
    as in the volume-integral force estimators of immersed-boundary methods):

        F = -int chi rho Du/Dt dV + int (p - p_ring) grad chi - tau . grad chi dV,

    with the particles' accelerations of the step for Du/Dt (pressure and viscous, wall terms
    included), m_i for rho dV, V_i for dV, tau = mu (grad u + grad u^T) and p_ring the
    volume-weighted mean pressure where grad chi != 0 (int grad chi dV = 0 around a closed
    body, so the level of p drops out). Sums over the fluid particles; shape [2].
    """
    chi, grad_chi = volume_spec.weight(position)
    chi, grad_chi = jnp.where(fluid, chi, 0.0), jnp.where(fluid[:, None], grad_chi, 0.0)
    ring = jnp.where(jnp.any(grad_chi != 0, axis=-1), volume, 0.0)
    p_ring = jnp.sum(ring * pressure) / jnp.maximum(jnp.sum(ring), 1e-300)
    # mu = rho nu with the particle's own density m / V
    mu = viscosity * mass / volume
    strain = velocity_gradient + jnp.swapaxes(velocity_gradient, -1, -2)  # [N, 2, 2]
    tau_dot = mu[:, None] * jnp.einsum("nab,nb->na", strain, grad_chi)
    inertia = jnp.sum((chi * mass)[:, None] * acceleration, axis=0)
    surface = jnp.sum(volume[:, None] * ((pressure - p_ring)[:, None] * grad_chi - tau_dot), 0)
    return -inertia + surface


def line_mean(
    time: Float[ArrayLike, " n"],
    volume_velocity: Float[ArrayLike, "n b"],
    volume: Float[ArrayLike, "n b"],
    *,
    window: float | None = None,
) -> Float[Array, " b"]:
    """Time-averaged velocity per bin, ``int sum V u dt / int sum V dt`` over the window.

    Trapezoidal weights as in ``signal_stats``; 0 in a bin no particle entered.
    """
    inside, _, weight = _window(time, window)
    w = jnp.where(inside, weight, 0.0)[:, None]
    flux = jnp.sum(w * jnp.asarray(volume_velocity), axis=0)
    occupied = jnp.sum(w * jnp.asarray(volume), axis=0)
    return jnp.where(occupied > 0, flux / jnp.where(occupied > 0, occupied, 1.0), 0.0)


def running_mean(signal: Float[ArrayLike, " n"], *, half: int) -> Float[Array, " n"]:
    """Centred running mean over ``2 half + 1`` samples; the edges average the samples there.

    A running mean of width w scales an oscillation of frequency f by sin(pi f w) / (pi f w).
    """
    x = jnp.asarray(signal)
    if half <= 0 or x.shape[0] < 2:
        return x
    csum = jnp.concatenate([jnp.zeros(1, x.dtype), jnp.cumsum(x)])
    idx = jnp.arange(x.shape[0])
    lo, hi = jnp.maximum(idx - half, 0), jnp.minimum(idx + half + 1, x.shape[0])
    return (csum[hi] - csum[lo]) / (hi - lo)


def recirculation_length(
    x: Float[ArrayLike, " n"], u_mean: Float[ArrayLike, " n"], *, x_rear: float
) -> Float[Array, ""]:
    """Recirculation length L/D of the wake from the time-averaged centreline velocity.

    With ``i`` the first sample behind the body (``x_i > x_rear``) and ``j > i`` the first one
    with ``u_j >= 0``, the velocity crosses zero at

        x_0 = x_{j-1} - u_{j-1} (x_j - x_{j-1}) / (u_j - u_{j-1})

    (linear interpolation) and ``L = x_0 - x_rear``.

    Args:
        x: centreline positions [D], ascending.
        u_mean: time-averaged streamwise velocity there [U].
        x_rear: rear stagnation point of the body, ``x_c + D/2`` [D].

    Returns:
        L as a 0-d array [D]: 0.0 if ``u_i >= 0`` (no recirculation), NaN if u never
        recovers to >= 0 within the samples. Differentiable with respect to ``u_mean`` where a
        crossing exists.
    """
    x = jnp.asarray(x)
    u = jnp.asarray(u_mean)
    behind = x > x_rear
    first = jnp.argmax(behind)
    recovered = behind & (u >= 0.0) & (jnp.arange(x.shape[0]) > first)
    j = jnp.argmax(recovered)
    du = u[j] - u[j - 1]
    crossing = (u[first] < 0.0) & jnp.any(recovered)
    x0 = x[j - 1] - u[j - 1] * (x[j] - x[j - 1]) / jnp.where(crossing, du, 1.0)
    return jnp.where(crossing, x0 - x_rear, jnp.where(u[first] < 0.0, jnp.nan, 0.0))


def regime(
    cl_amplitude: Float[ArrayLike, ""], periods: Float[ArrayLike, ""], *, threshold: float = 0.02
) -> str:
    """Flow regime from the lift fluctuation amplitude ``(max Cl - min Cl) / 2`` and the number
    of periods of the lift's dominant frequency in the averaging window (St T for D = U = 1).

    A fluctuation whose dominant frequency lies below the window's resolution 1/T (under one
    period) is no oscillation the window resolves: measured at Re 40 in the 8 D channel,
    D/dx 5-6, irregular force bursts of amplitude 0.08-0.13 read as 0.017-0.048 U/D in a
    window of 10 D/U, well below the lowest shedding frequency (about 0.12 U/D at onset;
    Williamson 1988).

    Returns:
        ``"shedding"`` if ``cl_amplitude >= threshold`` and ``periods >= 1``, else
        ``"steady"`` (also for ``periods`` NaN: no frequency measured).
    """
    return "shedding" if float(cl_amplitude) >= threshold and float(periods) >= 1 else "steady"


def window_note(
    cl_amplitude: Float[ArrayLike, ""],
    periods: Float[ArrayLike, ""],
    window: float,
    *,
    threshold: float,
):
    """A warning's text when the lift fluctuates (``cl_amplitude >= threshold``) but the
    averaging window holds fewer than ``MIN_PERIODS`` periods of its dominant frequency, else
    None. ``strouhal_number`` on sinusoids (``tests/test_diagnostics.py``): within 0.5 % from
    2 periods, 0.1 % from 3; -2 to -24 % at 1.5 and -29 to -82 % at 1, by phase."""
    if float(cl_amplitude) < threshold or float(periods) >= MIN_PERIODS:
        return None
    verdict = "the run counts as steady" if float(periods) < 1 else "St is biased low"
    return (
        f"the lift fluctuates (amplitude {float(cl_amplitude):.3g}) with {float(periods):.2g} "
        f"periods of its dominant frequency in the averaging window of {window:g} D/U: "
        f"{verdict}; St needs {MIN_PERIODS:g} or more periods (a longer average_window, and "
        "t_end)"
    )


def sph_interpolate(x, values, volume, probes, *, h, kernel, block: int = 256):
    """Shepard-normalised SPH interpolation at probe points (numpy, brute force over blocks).

    f(p) = sum_j V_j f_j W(|p - x_j|) / sum_j V_j W(|p - x_j|); also returns the Shepard sum
    S(p) = sum_j V_j W, which is 1 inside well-filled fluid and drops in voids.

    Args:
        x: [n, 2] particle positions; values: [n, c] particle values; volume: [n] volumes.
        probes: [m, 2] points; h, kernel: smoothing length and kernel.

    Returns:
        (interpolated [m, c], shepard [m]); NaN where no particle is within the support.
    """
    import numpy as np

    x, values, volume = np.asarray(x), np.asarray(values), np.asarray(volume)
    out, shepard = [], []
    for start in range(0, len(probes), block):
        p = np.asarray(probes[start : start + block])
        r = np.linalg.norm(p[:, None, :] - x[None, :, :], axis=-1)
        w = np.asarray(kernel.w(r, h)) * volume[None, :]
        s = w.sum(axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            out.append((w @ values) / s[:, None])
        shepard.append(s)
    return np.concatenate(out), np.concatenate(shepard)
