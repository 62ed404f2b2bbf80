"""Figures (the only module that imports matplotlib)."""

from __future__ import annotations

import csv
import importlib.resources
import pathlib

import numpy as np


def reference_rows(name: str) -> list[dict]:
    """Rows of a published reference table shipped in ``jaxsph/data`` (e.g.
    ``"wake_length.csv"``; sources in ``jaxsph/data/README.md``)."""
    with importlib.resources.files("jaxsph").joinpath(f"data/{name}").open() as f:
        return list(csv.DictReader(f))


CHANNEL = ("upstream", "downstream", "width")  # a cylinder run's channel, in D


def cylinder_validation(rows: list[dict], out: pathlib.Path) -> None:
    """Two panels: L/D vs Re (seed Fig. 3) and St vs Re (seed Fig. 4), with reference data.

    ``rows`` are cylinder runs (re, resolution, no_slip, wake_length_over_d, strouhal, and
    the channel's upstream, downstream and width and the ``shifting_model`` when known: one
    line per variant). The references are the package's ``wake_length.csv`` (measured and
    computed L/D) and the Williamson (1988) fit of ``strouhal_williamson.csv``, over the Re
    range it tabulates.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_l, ax_s) = plt.subplots(1, 2, figsize=(10, 4))
    points = [
        (float(r["Re"]), float(r["L_over_D"]))
        for r in reference_rows("wake_length.csv")
        if r["Re"] and r["L_over_D"]  # the file also lists entries without a value
    ]
    ax_l.plot(*zip(*points, strict=True), "kx", ms=6, ls="none", label="references")
    fit = [r for r in reference_rows("strouhal_williamson.csv") if r["formula_id"] == "W1988"]
    a, b, c = (float(fit[0][k]) for k in "ABC")  # St = A / Re + B + C Re
    re_w = np.linspace(min(float(r["Re"]) for r in fit), max(float(r["Re"]) for r in fit), 100)
    ax_s.plot(re_w, a / re_w + b + c * re_w, "k-", label="Williamson 1988")

    def variant(r):
        channel = tuple(r.get(k) for k in CHANNEL)
        return r["resolution"], r["no_slip"], channel, r.get("shifting_model") or None

    # colour: resolution; line: no-slip model; marker: channel and shift law (so the variants
    # read apart)
    resolutions = sorted({r["resolution"] for r in rows})
    markers = sorted({variant(r)[2:] for r in rows}, key=str)
    for key in sorted(set(map(variant, rows)), key=str):
        resolution, no_slip, (up, down, width), shift = key
        sel = sorted((r for r in rows if variant(r) == key), key=lambda r: r["re"])
        label = f"D/dx={resolution}, {no_slip}"
        if width is not None:
            label += f", {up:g}+{down:g} x {width:g} D"
        if shift is not None:
            label += f", {shift} shift"
        style = {
            "color": f"C{resolutions.index(resolution)}",
            "linestyle": "--" if no_slip == "pseudo" else "-",
            "marker": "osD^v"[markers.index(key[2:]) % 5],
            "mfc": "none" if no_slip == "pseudo" else None,
            "label": label,
        }
        steady = [(r["re"], r["wake_length_over_d"]) for r in sel if r["wake_length_over_d"]]
        shed = [(r["re"], r["strouhal"]) for r in sel if r["strouhal"]]
        if steady:
            ax_l.plot(*zip(*steady, strict=True), **style)
        if shed:
            ax_s.plot(*zip(*shed, strict=True), **style)
    ax_l.set(xlabel="Re", ylabel="L / D", title="twin-vortex length")
    ax_s.set(xlabel="Re", ylabel="St", title="Strouhal number")
    for ax in (ax_l, ax_s):
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:  # a panel can be empty (no steady run)
            ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)


def sweep_plot(rows: list[dict], varied: list[str], out: pathlib.Path) -> None:
    """One panel per numeric metric of a sweep, against the first varied parameter.

    Members that differ in the other varied parameters are separate lines; failed members
    (no metrics) are left out.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    x_name, others = varied[0], varied[1:]
    skip = {*varied, "status", "steps", "t_end", "fluid_particles"}
    metrics = sorted(
        {
            k
            for r in rows
            for k, v in r.items()
            if k not in skip and isinstance(v, int | float) and not isinstance(v, bool)
        }
    )
    if not metrics:
        return
    cols = min(3, len(metrics))
    n_rows = -(-len(metrics) // cols)
    fig, axes = plt.subplots(n_rows, cols, figsize=(4 * cols, 3 * n_rows), squeeze=False)
    lines: dict[tuple, list[dict]] = {}
    for r in rows:
        lines.setdefault(tuple(r[k] for k in others), []).append(r)
    for ax, metric in zip(axes.ravel(), metrics, strict=False):
        for key, members in lines.items():
            pts = sorted(
                (r[x_name], r[metric]) for r in members if isinstance(r.get(metric), int | float)
            )
            if pts:
                label = ", ".join(f"{k}={v}" for k, v in zip(others, key, strict=True)) or None
                ax.plot(*zip(*pts, strict=True), "o-", label=label)
        ax.set_xlabel(x_name)
        ax.set_title(metric, fontsize=9)
        if others:
            ax.legend(fontsize=7)
    for ax in axes.ravel()[len(metrics) :]:
        ax.axis("off")
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)


def onset_plot(
    members: list[dict], fits: list[dict], window: tuple[float, float], out: pathlib.Path
) -> None:
    """Two panels for ``experiments/validation/onset.py``: the lift envelope A(t) of each
    kicked member (log scale, the analysis ``window`` shaded) and the growth rate sigma against
    Re for each Stuart-Landau l, with the fitted lines and their Re_c."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_a, ax_s) = plt.subplots(1, 2, figsize=(10, 4))
    for m in members:
        ax_a.semilogy(m["_time"], m["_envelope"], label=f"Re {m['re']:g}")
    ax_a.axvspan(*window, color="0.9")
    ax_a.set(xlabel="t [D/U]", ylabel="lift envelope A", title="shedding mode")
    re = np.array([m["re"] for m in members])
    span = np.linspace(min(re.min(), *(f["re_c"] or re.min() for f in fits)), re.max(), 50)
    for i, f in enumerate(fits):
        sigma = [m["sigma"][f"{f['landau_l']:g}"] for m in members]
        label = f"l = {f['landau_l']:g}" + (f": Re_c {f['re_c']:.1f}" if f["re_c"] else "")
        ax_s.plot(re, sigma, "o", color=f"C{i}", label=label)
        if f["re_c"]:
            ax_s.plot(span, f["slope"] * (span - f["re_c"]), "-", color=f"C{i}", lw=0.8)
    ax_s.axhline(0, color="k", lw=0.8)
    ax_s.set(xlabel="Re", ylabel="sigma = d ln A / dt + l A^2 [U/D]", title="growth rate")
    for ax in (ax_a, ax_s):
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)
