"""Flow past a circular cylinder in a channel with inflow and outflow buffers (the seed paper).

Lengths in diameters D = 1, velocities in the mean inflow speed U = 1, Re = U D / nu. The fluid
fills x in [0, upstream + downstream], y in [0, width]; the cylinder centre is ``upstream``
from the inflow and ``center_offset`` above the channel's centreline. An inflow buffer before
x = 0 and an outflow buffer after the end recycle particle slots (``boundaries.ChannelBuffers``).
The cylinder is one kernel support of wall particles cut from the same lattice, inside the
exact circle (its signed distance gives the proper no-slip extrapolation). Channel sides are
free-slip walls, no-slip walls or periodic. ``kick`` turns the cylinder for ``kick_duration``
after the inflow ramp (``boundaries.RotationPulse``), so that shedding starts at once instead of
growing from round-off.

Outputs (``outputs``, jax.numpy, differentiable; the same numbers in the summary's metrics and
in ``jaxsph.sensitivity``): drag and lift coefficients (C = F / (rho U^2 D / 2), low-pass
filtered by a running mean of width ``force_filter``) and their window statistics, the pressure
and viscous parts of the drag, the Strouhal number of the lift
(``diagnostics.strouhal_number``) and the recirculation length L/D from the rear surface of
the centreline velocity averaged over the window (``wake_length``). Metrics (``metrics``) add,
host-side, the regime (St only when shedding, L/D only when steady), ``blockage``,
``wake_void_fraction``: the fraction of probe points in the box [rear, rear + 3D] x
[y_c - D, y_c + D] where the Shepard sum sum_j V_j W drops below 1/2, i.e. where the particles
have separated and left a void (the seed's Fig. 1a failure); ``cd_channel_balance``: the drag
implied by the channel's x-momentum balance between a section after the inflow and one before
the outflow (``channel_balance_drag``), a check on ``cd_mean``. ``lift_windows`` gives the lift
and drag per time window of a finished run and the growth of its shedding mode (``jaxsph lift``).
"""

from __future__ import annotations

import functools
import math
import warnings

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from jaxsph import diagnostics
from jaxsph.boundaries import ChannelBuffers, Disk, RotationPulse, SlabWalls
from jaxsph.scenes._build import initial_state, lattice_mass, wall_layers
from jaxsph.scenes.spec import (
    Parameter,
    ParameterError,
    Scene,
    SceneSpec,
    checked_capacity,
    make_config,
    numerics_parameters,
    scene_params,
    support_radius,
)
from jaxsph.state import Kind

SIDES = ("free_slip", "no_slip", "periodic")
VOID_SHEPARD = 0.5
# shedding if the filtered Cl amplitude exceeds this: above the force noise of coarse steady
# runs (measured 0.025-0.056 at D/dx 6, Re 5-40, blockage 0.125-0.25), below the shedding
# amplitudes (0.26 at D/dx 6, Re 50; 0.54 at D/dx 10, Re 100)
REGIME_THRESHOLD = 0.08
DIAMETER = 1.0
FORCE_SCALE = 0.5 * 1.0 * 1.0**2 * DIAMETER  # rho U^2 D / 2 with rho = U = 1
CONTROL_VOLUME = (2.0, 4.0)  # the control-volume force's ring in body radii, where it fits
SPEED_FACTOR = 1.5  # U_ref = 1.5 U for the advective time-step limit (speed-up past the body)
OUTPUTS = (
    "cd_mean",
    "cd_pressure_mean",
    "cd_viscous_mean",
    "cd_control_volume_mean",
    "cl_mean",
    "cl_rms",
    "cl_amplitude",
    "strouhal",
    "wake_length_over_d",
)
# The shared fast preset (float32, cfl 0.5, first-order shift transfer) stopped the cylinder at
# D/dx 5 and 6; float32 alone finished every run (docs/performance.md, "The speed-accuracy
# trade")
PRESETS = {"fast": {"precision": "float32"}}


def parameters() -> tuple[Parameter, ...]:
    """The scene's parameters: the shared numerical ones (``resolution`` in place of ``nx``)
    and the channel's geometry, inflow, averaging and kick."""
    shared = [
        p
        for p in numerics_parameters(
            nx=10,
            nx_min=4,
            re=40.0,
            t_end=40.0,
            shifting=True,
            no_slip=True,
            preconditioner="multigrid",
            # Xu's shift over-shoots at the default cfl and leaves St, Cd and L/D on dt; the
            # Fickian one does not (docs/validation/cylinder.md, "Order in time")
            shifting_model="fickian",
            # the second-order transfer removes the shifting anti-diffusion that lengthened the
            # steady wake at the default cfl (docs/validation/cylinder.md, "Tried and not kept")
            shifting_order=2,
        )
        if p.name != "nx"
    ]
    return (
        Parameter("resolution", 10, "particles per diameter D/dx", int, 4, 200),
        *shared,
        Parameter("upstream", 4.0, "inflow to cylinder centre [D]", float, 1.5, 100.0),
        Parameter("downstream", 8.0, "cylinder centre to outflow [D]", float, 2.0, 500.0),
        Parameter("width", 10.0, "channel width [D]", float, 2.0, 200.0),
        Parameter(
            "center_offset", 0.0, "cylinder centre above the centreline [D]", float, -50.0, 50.0
        ),
        Parameter(
            "inflow_profile",
            "uniform",
            "inflow velocity profile (mean U)",
            str,
            choices=("uniform", "parabolic"),
        ),
        Parameter("sides", "free_slip", "channel sides", str, choices=SIDES),
        Parameter("ramp_time", 2.0, "inflow ramp-up time [D/U]", float, 0.0, 1e4, low_open=True),
        Parameter(
            "average_window",
            10.0,
            "averaging window at the end [D/U]",
            float,
            0.0,
            1e6,
            low_open=True,
        ),
        Parameter(
            "force_filter", 1.0, "running-mean width applied to Cd, Cl [D/U]", float, 0.0, 100.0
        ),
        Parameter(
            "kick",
            0.0,
            "peak surface speed of a rotation pulse of the cylinder after the ramp that "
            "triggers shedding [U] (0: none)",
            float,
            -10.0,
            10.0,
        ),
        Parameter(
            "kick_duration",
            2.0,
            "length of the rotation pulse [D/U]",
            float,
            0.0,
            100.0,
            low_open=True,
        ),
        Parameter(
            "budget_relaxation",
            0.1,
            "fraction of the fluid count's deficit the PPE compresses back per step "
            "(boundaries.budget_source; 0: none)",
            float,
            0.0,
            1.0,
        ),
        Parameter(
            "fluid_tolerance",
            0.01,
            "largest relative change of the fluid count (averaged over 1 D/U), on top of one "
            "lattice column, before the run warns (0: no check)",
            float,
            0.0,
            1.0,
        ),
    )


def build(values: dict) -> Scene:
    """The channel, the cylinder's wall particles, the buffers and the wake probe."""
    dx = 1.0 / values["resolution"]
    radius = 0.5 * DIAMETER
    cutoff = support_radius(values, dx)
    length = values["upstream"] + values["downstream"]
    width = values["width"]
    yc = 0.5 * width + values["center_offset"]
    margin = radius + cutoff  # the body plus one kernel support of fluid to each wall
    if not width > 2 * margin:
        raise ParameterError(
            f"parameter 'width' must be more than {2 * margin:.6g} D for resolution "
            f"{values['resolution']} (the cylinder plus one kernel support to each wall); "
            f"got {width:g}"
        )
    if not (margin < yc < width - margin):
        raise _param_error("center_offset", f"|offset| < {0.5 * width - margin:.6g}")
    center = (values["upstream"], yc)
    n_buffer = wall_layers(cutoff, dx) + 1
    buffer = n_buffer * dx
    cols = round(length / dx)
    rows = round(width / dx)
    length, width = cols * dx, rows * dx  # snap to the lattice

    i = np.arange(-n_buffer, cols + n_buffer)
    j = np.arange(rows)
    gx, gy = np.meshgrid((i + 0.5) * dx, (j + 0.5) * dx, indexing="ij")
    pts = np.stack([gx.ravel(), gy.ravel()], axis=1)
    dist = np.hypot(pts[:, 0] - center[0], pts[:, 1] - center[1])
    in_body = dist < radius
    body = pts[in_body & (dist > radius - cutoff - 0.5 * dx)]
    outside = pts[~in_body]
    kind = np.where(
        outside[:, 0] < 0, Kind.INFLOW, np.where(outside[:, 0] >= length, Kind.OUTFLOW, Kind.FLUID)
    )
    solids = [Disk(center=center, radius=radius)]
    parts = [(outside, kind), (body, np.full(len(body), Kind.WALL))]
    periodic_y = values["sides"] == "periodic"
    lower_y, upper_y = 0.0, width
    if not periodic_y:
        layers = wall_layers(cutoff, dx)
        wy = np.concatenate(
            [(np.arange(layers) + 0.5) * -dx, width + (np.arange(layers) + 0.5) * dx]
        )
        wx, wy = np.meshgrid((i + 0.5) * dx, wy, indexing="ij")
        side = np.stack([wx.ravel(), wy.ravel()], axis=1)
        parts.append((side, np.full(len(side), Kind.WALL)))
        model = "free_slip" if values["sides"] == "free_slip" else None
        solids.append(SlabWalls(axis=1, lower=0.0, upper=width, model=model))
        lower_y, upper_y = -layers * dx, width + layers * dx
    position = np.concatenate([p for p, _ in parts])
    kinds = np.concatenate([k for _, k in parts])
    spare = (n_buffer + 2) * rows  # room for slots in transit between outflow and inflow

    margin = 2 * dx
    buffers = ChannelBuffers(
        inflow_start=-buffer,
        inflow_end=0.0,
        outflow_start=length,
        outflow_end=length + buffer,
        y_lower=0.0,
        y_upper=width,
        profile=values["inflow_profile"],
        ramp_time=values["ramp_time"],
        # up to 1 D inside the inflow and outflow ends, always clear of the body
        balance_sections=(
            min(1.0, 0.5 * (center[0] - radius)),
            length - min(1.0, 0.5 * (length - center[0] - radius)),
        ),
        fluid_particles=int(np.sum(kinds == Kind.FLUID)),
        budget_relaxation=values["budget_relaxation"],
    )
    viscosity = 1.0 / values["re"]
    peak = 1.5 if values["inflow_profile"] == "parabolic" else 1.0
    config = make_config(
        values,
        capacity=checked_capacity(values, len(position) + spare),
        dx=dx,
        u_ref=SPEED_FACTOR * peak,
        viscosity=viscosity,
        lower=(-buffer - margin, lower_y),
        upper=(length + buffer + margin, upper_y),
        periodic=(False, periodic_y),
        solids=tuple(solids),
        buffers=buffers,
        force_solid=0,
        force_volume=control_volume(center, radius, width, periodic_y, cutoff, dx),
        rotation_pulse=(
            RotationPulse(
                solid=0,
                center=center,
                radius=radius,
                surface_speed=values["kick"],
                start=values["ramp_time"],
                duration=values["kick_duration"],
            )
            if values["kick"] != 0
            else None
        ),
        wake_probe=diagnostics.LineProbe(
            x_start=center[0] + radius,
            y=yc,
            bin_width=dx,
            n_bins=int((length - cutoff - center[0] - radius) / dx),
            half_width=dx,
        ),
    )
    state = initial_state(
        config,
        position=position,
        velocity=np.zeros_like(position),
        kind=kinds,
        mass=lattice_mass(config, 1.0),
    )
    # a run shorter than one time step has no force history to measure: refused
    params, n_steps, limits = scene_params(
        values,
        config,
        viscosity=viscosity,
        u_ref=SPEED_FACTOR * peak,
        inflow_speed=1.0,
        whole_step=True,
    )
    geometry = {"center": center, "radius": radius, "length": length, "width": width}
    scene = Scene("cylinder", values, config, params, state, n_steps, limits, None, geometry)
    scene.metrics = functools.partial(metrics, scene=scene)
    return scene


def control_volume(center, radius, width, periodic_y, cutoff, dx):
    """The ring of the control-volume force (``diagnostics.ControlVolume``): ``CONTROL_VOLUME``
    body radii, its outer edge kept one kernel support clear of the side walls and the inflow
    buffer, its inner one a support clear of the surface; None where less than 4 dx of ramp
    would remain (a channel narrower than about 3 D)."""
    clearance = center[0] if periodic_y else min(center[0], center[1], width - center[1])
    outer = min(CONTROL_VOLUME[1] * radius, clearance - cutoff)
    inner = max(radius + cutoff, min(CONTROL_VOLUME[0] * radius, outer - 2 * radius))
    if outer - inner < 4 * dx:
        return None
    return diagnostics.ControlVolume(center=center, inner=inner, outer=outer)


def _param_error(name, allowed):
    return ParameterError(
        f"parameter '{name}' must satisfy {allowed} (cylinder inside the channel)"
    )


def force_smoother(force_filter: float, dt: float):
    """The centred running mean of width ``force_filter`` (in D/U) over samples ``dt`` apart
    that smooths every force series (``force_coefficients``); 0 leaves a series as it is."""
    half = max(1, round(0.5 * force_filter / dt)) if force_filter > 0 else 0
    return functools.partial(diagnostics.running_mean, half=half)


def force_coefficients(history: dict, *, dt: float, force_filter: float, scale: float):
    """(Cd pressure, Cd viscous, Cl) series from the per-step forces, filtered.

    C = F / (rho U^2 D / 2) (``scale`` is the denominator), smoothed by a centred running mean
    of width ``force_filter``. The SPH force on a body carries step-to-step noise as fluid
    particles slide past the wall particles (at the frequency U/dx, 10 per D/U at D/dx = 10).
    The default width, 1 D/U, removes it and scales a shedding oscillation of frequency f by
    sin(pi f w) / (pi f w): 0.96 at St = 0.165 (Re 100), which ``cl_rms`` and
    ``cl_amplitude`` include. jax.numpy throughout (``jaxsph.sensitivity`` differentiates it).
    """
    smooth = force_smoother(force_filter, dt)
    cd_p = smooth(jnp.asarray(history["force_pressure_x"]) / scale)
    cd_v = smooth(jnp.asarray(history["force_viscous_x"]) / scale)
    lift = jnp.asarray(history["force_pressure_y"]) + jnp.asarray(history["force_viscous_y"])
    return cd_p, cd_v, smooth(lift / scale)


def averaging_window(average_window: float, dt: float, n_samples: int) -> float | None:
    """The window of the outputs' time averages: the last ``average_window`` of a history of
    ``n_samples`` samples ``dt`` apart, or None (every sample) if it is that long or longer."""
    return average_window if average_window < dt * (n_samples - 1) else None


def outputs(scene: Scene, initial, final, history: dict, params) -> dict[str, jax.Array]:
    """The cylinder's outputs from a run's per-step history, as 0-d arrays.

    ``cd_mean``, ``cd_pressure_mean``, ``cd_viscous_mean``, ``cl_mean``, ``cl_rms`` and
    ``cl_amplitude`` are window statistics (``diagnostics.signal_stats``) of the filtered
    force coefficients (``force_coefficients``), ``strouhal`` the Strouhal number of the
    lift (``diagnostics.strouhal_number``, whatever its amplitude) and ``wake_length_over_d``
    the zero crossing of the window-averaged centreline velocity (``wake_length``; NaN without
    one). The window is the last ``average_window`` D/U (``averaging_window``).

    Args:
        scene: the built scene (its ``values`` and ``config``).
        initial: the first state (not used; the outputs signature of every scene).
        final: the last state (not used).
        history: the per-step series, keyed as ``driver.history_dict`` names them (numpy
            arrays of a finished run, or jax arrays inside a traced rollout).
        params: the run's ``Params``; ``params.dt``, the history's sampling step, must be a
            concrete number (it is not differentiated).

    jax.numpy throughout: ``jaxsph.sensitivity`` differentiates these, and ``metrics`` reports
    them.
    """
    values = scene.values
    dt = float(params.dt)
    time = history["time"]
    window = averaging_window(values["average_window"], dt, time.shape[0])
    cd_p, cd_v, cl = force_coefficients(
        history, dt=dt, force_filter=values["force_filter"], scale=FORCE_SCALE
    )
    cd = diagnostics.signal_stats(time, cd_p + cd_v, window=window)
    cl_stats = diagnostics.signal_stats(time, cl, window=window)
    out = {
        "cd_mean": cd["mean"],
        "cd_pressure_mean": diagnostics.signal_stats(time, cd_p, window=window)["mean"],
        "cd_viscous_mean": diagnostics.signal_stats(time, cd_v, window=window)["mean"],
        "cl_mean": cl_stats["mean"],
        "cl_rms": cl_stats["rms"],
        "cl_amplitude": cl_stats["amplitude"],
        "strouhal": diagnostics.strouhal_number(time, cl, window=window),
        "wake_length_over_d": wake_length(time, history, scene.config, window),
    }
    # no ring in a channel too narrow for one; histories recorded before it lack the series
    if scene.config.force_volume is not None and "force_control_volume_x" in history:
        smooth = force_smoother(values["force_filter"], dt)
        cd_cv = smooth(jnp.asarray(history["force_control_volume_x"]) / FORCE_SCALE)
        out["cd_control_volume_mean"] = diagnostics.signal_stats(time, cd_cv, window=window)["mean"]
    return out


def metrics(initial, final, history: dict, *, scene: Scene) -> dict:
    """The summary's metrics of a finished run: ``outputs`` and the regime, blockage, the
    wake-void fraction, the channel-balance drag, the fluid particle counts and the
    fluid-count check (``fluid_budget``: a warning where the count leaves ``fluid_tolerance``).

    The regime is "shedding" where the lift amplitude reaches ``REGIME_THRESHOLD`` and the
    window holds a period of its frequency (``diagnostics.regime``); ``strouhal`` is reported
    only then and ``wake_length_over_d`` only otherwise. The sampling step is that of the
    history (a resumed run keeps its first time step).
    """
    time = np.asarray(history["time"])
    params = scene.params
    if len(time) > 1:
        dt = jnp.asarray(time[1] - time[0], params.dt.dtype)
        params = eqx.tree_at(lambda p: p.dt, params, dt)
    out = {k: float(v) for k, v in outputs(scene, initial, final, history, params).items()}
    window = averaging_window(scene.values["average_window"], float(params.dt), len(time))
    span = float(time[-1] - time[0]) if window is None else window
    # the dominant frequency only where the lift fluctuates enough to shed (a flat lift has
    # none); with D = U = 1, St T is the number of its periods in the window
    shedding_amplitude = out["cl_amplitude"] >= REGIME_THRESHOLD
    periods = out["strouhal"] * span if shedding_amplitude else math.nan
    regime = diagnostics.regime(out["cl_amplitude"], periods, threshold=REGIME_THRESHOLD)
    note = diagnostics.window_note(out["cl_amplitude"], periods, span, threshold=REGIME_THRESHOLD)
    if note is not None:
        warnings.warn(note, diagnostics.MeasurementWarning, stacklevel=2)
    length = out["wake_length_over_d"]
    geometry = scene.geometry
    return {
        **{k: v for k, v in out.items() if k not in ("strouhal", "wake_length_over_d")},
        "strouhal": out["strouhal"] if regime == "shedding" else None,
        "strouhal_periods": None if math.isnan(periods) else periods,
        "wake_length_over_d": None if regime == "shedding" or math.isnan(length) else length,
        "regime": regime,
        "blockage": 2 * geometry["radius"] / geometry["width"],
        "wake_void_fraction": wake_void_fraction(final, geometry, scene.config),
        "cd_channel_balance": channel_balance_drag(time, history, window, scene.values),
        "fluid_particles_min": int(np.min(history["n_fluid"])),
        "fluid_particles_max": int(np.max(history["n_fluid"])),
        "fluid_particles_initial": int(np.sum(np.asarray(initial.kind) == Kind.FLUID)),
        "fluid_particles_final": int(np.sum(np.asarray(final.kind) == Kind.FLUID)),
        **fluid_budget(initial, final, history, scene),
    }


FLUID_BUDGET_WINDOW = 1.0  # D/U: the running mean that smooths the inflow's column arrivals


def fluid_budget(initial, final, history: dict, scene: Scene) -> dict:
    """The fluid-count check of a finished run: ``fluid_count_drift``, the relative change
    from the initial fluid count N0 of the count averaged over ``FLUID_BUDGET_WINDOW`` D/U
    (the one farthest from N0, signed), and ``fluid_count_warning``: None, or where the mean
    count leaves N0 by more than ``fluid_tolerance`` N0 plus one lattice column (0: no check)
    what happened, when and where, also issued as a ``MeasurementWarning``.

    The raw count steps by a whole lattice column (``width / dx`` particles) each time the
    uniform inflow brings one across x = 0, while the outflow releases particles one by one;
    the running mean over 1 D/U averages the steps out, but where it sits between them depends
    on the phase of the arrivals, and during the ramp a period is longer than the window: the
    band's extra column covers that, so the check sees fluid lost or gained, not the buffers'
    recycling. The diagnosis names the first step where the mean leaves the band, the count
    there, and the fluid of the final state in four x-sections of the channel (edges on the
    lattice) against the initial state's (a section that lost most points at a void there; a
    loss spread over several at particles spread apart).
    """
    count = np.asarray(history["n_fluid"], float)
    n0 = int(np.sum(np.asarray(initial.kind) == Kind.FLUID))
    time = np.asarray(history["time"])
    if count.size == 0 or n0 == 0:
        return {"fluid_count_drift": 0.0, "fluid_count_warning": None}
    dt = float(time[1] - time[0]) if len(time) > 1 else float(scene.params.dt)
    width = min(count.size, max(1, round(FLUID_BUDGET_WINDOW / dt)))
    mean = np.convolve(count, np.ones(width) / width, mode="valid")
    drift = mean / n0 - 1.0
    worst = int(np.argmax(np.abs(drift)))
    out = {"fluid_count_drift": float(drift[worst]), "fluid_count_warning": None}
    tolerance = scene.values.get("fluid_tolerance", 0.01)
    buffers, dx = scene.config.buffers, scene.config.dx
    column = round((buffers.y_upper - buffers.y_lower) / dx)
    band = tolerance * n0 + column
    outside = np.nonzero(np.abs(mean - n0) > band)[0] if tolerance > 0 else []
    if len(outside) == 0:
        return out
    first = int(outside[0]) + width - 1  # the last sample of the first window outside
    columns = round((buffers.outflow_start - buffers.inflow_end) / dx)
    edges = buffers.inflow_end + dx * np.round(np.linspace(0, columns, 5))

    def sections(state):
        fluid = np.asarray(state.kind) == Kind.FLUID
        return np.histogram(np.asarray(state.position)[fluid, 0], bins=edges)[0]

    before, after = sections(initial), sections(final)
    change = ", ".join(
        f"x in [{a:.3g}, {b:.3g}]: {n1 - n:+d} ({(n1 - n) / max(n, 1):+.1%})"
        for a, b, n, n1 in zip(edges[:-1], edges[1:], before, after, strict=True)
    )
    message = (
        f"the fluid count left {n0} +- {band:.6g} ({tolerance:g} x {n0} (fluid_tolerance) "
        f"+ one lattice column of {column}): its mean over "
        f"{FLUID_BUDGET_WINDOW:g} D/U reached {mean[outside[0]]:.6g} "
        f"({drift[outside[0]]:+.2%}) at step {first + 1} (t = {time[first]:.6g}) and "
        f"{mean[worst]:.6g} ({drift[worst]:+.2%}) at the most; final {int(count[-1])}; "
        f"fluid by section, final against initial: {change}"
    )
    warnings.warn(f"cylinder: {message}", diagnostics.MeasurementWarning, stacklevel=3)
    return out | {"fluid_count_warning": message}


def channel_balance_drag(time, history: dict, window: float | None, values: dict) -> float | None:
    """Cd implied by the channel's x-momentum balance over the averaging window.

    ``(<J_1 - J_2> - (M_end - M_start) / T) / (rho U^2 D / 2)`` from the per-step terms of
    ``boundaries.channel_balance``: what the channel loses between a section after the inflow
    and one before the outflow. It should equal ``cd_mean``; the difference measures how well
    the scheme conserves momentum and how good the momentum-exchange force is. The bulk
    pressure swings as lattice columns cross the buffer edges (std of J_1 ~ 1.3 rho U^2 D at
    Re 40, D/dx 10), so the window mean needs many samples. ``window`` None: the whole
    history. None with no-slip sides (their shear is not in the balance).
    """
    if values["sides"] == "no_slip" or len(time) < 2:
        return None
    flux = history["channel_flux_in"] - history["channel_flux_out"]
    inside = time >= (time[0] if window is None else time[-1] - window)
    t, momentum = time[inside], history["channel_momentum"][inside]
    span = float(t[-1] - t[0])
    if span <= 0:
        return None
    mean_flux = float(diagnostics.signal_stats(time, flux, window=window)["mean"])
    return (mean_flux - float(momentum[-1] - momentum[0]) / span) / FORCE_SCALE


def lift_and_envelope(history: dict, force_filter: float = 1.0):
    """Filtered Cl and Cd of a run's ``history`` (as ``outputs`` filters them), the Strouhal
    number of the record's second half and the lift's envelope A(t) at that frequency.

    Returns:
        ``(cl, cd, strouhal, envelope)``: numpy series over the history's samples and a float.
        St is taken from the second half, the saturated shedding of a run long enough to show
        its growth; the envelope is ``diagnostics.lift_envelope`` at it.
    """
    t = np.asarray(history["time"])
    cd_p, cd_v, cl = force_coefficients(
        history, dt=float(t[1] - t[0]), force_filter=force_filter, scale=FORCE_SCALE
    )
    cl = np.asarray(cl)
    half = t > 0.5 * (t[0] + t[-1])
    st = float(diagnostics.strouhal_number(t[half], cl[half]))
    return cl, np.asarray(cd_p + cd_v), st, np.asarray(diagnostics.lift_envelope(t, cl, st))


def lift_windows(history: dict, *, window: float, force_filter: float = 1.0) -> list[dict]:
    """Lift and drag per time window of a finished run: is the shedding saturated, is a weak
    oscillation growing or decaying?

    The record is cut into windows of length ``window`` [D/U] counted back from its end (the
    first one may be shorter). The forces are filtered as the run's metrics filter them
    (``force_filter``, the scene parameter of that name). Per window, from its samples: the
    mean, amplitude (max - min) / 2 and rms (population) of Cl, the Strouhal number of its
    lift (``diagnostics.strouhal_number``: does St drift while the amplitude grows?), the
    mean Cd, and the mean envelope A and growth rate d ln A / dt
    (``diagnostics.envelope_growth``) of the shedding mode (``lift_and_envelope``). Plain
    sample means, not trapezoidal ones; the growth rate is unreliable in the first and last
    window, where the envelope's mirror image joins.

    Returns:
        One dict per window, earliest first: ``t_start``, ``t_end``, ``samples``, ``cl_mean``,
        ``cl_amplitude``, ``cl_rms``, ``strouhal``, ``cd_mean``, ``envelope_mean``,
        ``growth_rate`` (St and the growth rate None for fewer than 3 samples).

    Raises:
        ValueError: ``window`` is not positive, or the history has fewer than 4 samples.
    """
    if not window > 0:
        raise ValueError(f"window must be positive, got {window}")
    t = np.asarray(history["time"], np.float64)
    if t.size < 4:
        raise ValueError(f"the history has {t.size} samples; lift windows need 4 or more")
    cl, cd, _, envelope = lift_and_envelope(history, force_filter)
    n = int(np.ceil((t[-1] - t[0]) / window - 1e-9))
    edges = np.maximum(t[-1] - window * np.arange(n, -1, -1), t[0] - (t[1] - t[0]))
    rows = []
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        sel = (t > lo) & (t <= hi)
        c = cl[sel]
        enough = sel.sum() >= 3
        rows.append(
            {
                "t_start": float(lo),
                "t_end": float(hi),
                "samples": int(sel.sum()),
                "cl_mean": float(c.mean()),
                "cl_amplitude": float((c.max() - c.min()) / 2),
                "cl_rms": float(c.std()),
                "strouhal": float(diagnostics.strouhal_number(t[sel], c)) if enough else None,
                "cd_mean": float(cd[sel].mean()),
                "envelope_mean": float(envelope[sel].mean()),
                "growth_rate": diagnostics.envelope_growth(t[sel], envelope[sel])
                if enough
                else None,
            }
        )
    return rows


def _fluid(state):
    fluid = np.asarray(state.kind) == Kind.FLUID
    x = np.asarray(state.position, dtype=np.float64)[fluid]
    u = np.asarray(state.velocity, dtype=np.float64)[fluid]
    volume = (np.asarray(state.mass) / np.asarray(state.density))[fluid]
    return x, u, volume


def wake_length(time, history: dict, config, window: float | None):
    """L/D from the rear surface of the centreline velocity averaged over the window.

    The centreline profile is the time average over the window of ``config.wake_probe``'s
    bins (width dx, strip |y - y_c| < dx: ``diagnostics.line_mean``) and L/D its zero crossing
    (``diagnostics.recirculation_length``). jax.numpy throughout (``jaxsph.sensitivity``
    differentiates it); NaN if the averaged flow does not recover within the probe.
    """
    probe = config.wake_probe
    profile = diagnostics.line_mean(
        time, history["wake_volume_velocity"], history["wake_volume"], window=window
    )
    return diagnostics.recirculation_length(probe.centres(), profile, x_rear=probe.x_start)


def wake_void_fraction(state, geometry, config) -> float:
    """Fraction of probe points behind the cylinder whose Shepard sum is below 1/2."""
    (xc, yc), r = geometry["center"], geometry["radius"]
    gx = np.arange(xc + r + 0.5 * config.dx, xc + r + 3.0, config.dx)
    gy = np.arange(yc - 1.0, yc + 1.0, config.dx) + 0.5 * config.dx
    probes = np.stack(np.meshgrid(gx, gy, indexing="ij"), -1).reshape(-1, 2)
    probes = probes[np.hypot(probes[:, 0] - xc, probes[:, 1] - yc) > r + config.dx]
    x, u, volume = _fluid(state)
    _, shepard = diagnostics.sph_interpolate(x, u, volume, probes, h=config.h, kernel=config.kernel)
    return float(np.mean(shepard < VOID_SHEPARD))


SPEC = SceneSpec(
    name="cylinder",
    doc="flow past a cylinder in a channel with inflow/outflow buffers (the seed paper)",
    parameters=parameters(),
    build=build,
    presets=PRESETS,
    outputs=outputs,
    output_names=OUTPUTS,
)
