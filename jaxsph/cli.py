"""Command-line interface: ``jaxsph run SCENE --set k=v ... --out DIR``, ``jaxsph scenes``,
``jaxsph grad SCENE --of OUTPUT --wrt PARAM,... [--fd-check]``,
``jaxsph sweep SCENE --vary PARAM=v1,v2,...``, ``jaxsph bench [--n N ...]`` and
``jaxsph lift RUN_DIR [--window W] [--landau A_LO A_HI]``.

Errors in the input are one line on stderr naming the parameter and its allowed range, with
exit code 2 and no traceback; a run that stops unhealthy prints its diagnostic and exits 3
after writing the output it has. A reader that closes stdout early (``jaxsph scenes | head``)
ends the command quietly with the shell's code for a broken pipe, 141.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import sys
import warnings
from pathlib import Path

from jaxsph import scenes, sensitivity
from jaxsph.scenes import ParameterError

EXIT_BAD_INPUT = 2
EXIT_UNHEALTHY = 3
EXIT_BROKEN_PIPE = 128 + signal.SIGPIPE


def overrides_of(args) -> dict[str, str]:
    """``--set`` assignments plus ``--preset``."""
    out = parse_assignments(args.set)
    if getattr(args, "preset", None):
        out["preset"] = args.preset
    return out


def parse_assignments(items: list[str]) -> dict[str, str]:
    """``["a=1", "b=x"]`` -> ``{"a": "1", "b": "x"}``; malformed items are errors."""
    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ParameterError(f"--set expects key=value; got {item!r}")
        out[key.strip()] = value.strip()
    return out


def check_out(folder: str, option: str = "--out") -> str:
    """Refuse an output folder that cannot hold the output: an existing file, or a folder that
    cannot be created (a missing or read-only parent, ``/proc/x``). Creates no folder: the ones
    made to test it are removed again. Returns ``folder``."""
    path = Path(folder)
    if path.exists():
        if not path.is_dir():
            raise ParameterError(f"{option} {folder!r} is a file; it must name a folder")
        if not os.access(path, os.W_OK | os.X_OK):
            raise ParameterError(f"{option} {folder!r} is a folder that cannot be written to")
        return folder
    missing = []
    for parent in (path, *path.parents):
        if parent.exists():
            break
        missing.append(parent)
    try:
        path.mkdir(parents=True)
    except OSError as err:
        for made in missing:  # what mkdir made before it failed
            if made.is_dir():
                made.rmdir()
        reason = err.strerror or type(err).__name__
        raise ParameterError(f"{option} {folder!r} cannot be created: {reason}") from None
    for made in missing:
        made.rmdir()
    return folder


def cmd_scenes(args) -> int:
    """``jaxsph scenes``: print the presets, then each scene with its parameters (default,
    allowed values, meaning)."""
    print("presets (--preset NAME, applied before --set):")

    def shown(values):
        return ", ".join(f"{k}={v}" for k, v in values.items()) or "the defaults"

    for name, values in scenes.PRESETS.items():
        own = [
            f"{s}: {shown(spec.presets[name])}"
            for s, spec in scenes.SCENES.items()
            if name in spec.presets
        ]
        print(f"    {name}: {shown(values)}" + (f" ({'; '.join(own)})" if own else ""))
    print()
    for name, spec in scenes.SCENES.items():
        print(f"{name}: {spec.doc}")
        for p in spec.parameters:
            print(f"    {p.name} = {p.default!r:<14} {p.allowed:<34} {p.doc}")
        print()
    return 0


@contextlib.contextmanager
def one_line_warnings():
    """Checkpoint warnings (a corrupt file skipped on resume), capacity raises and unresolved
    measurements, each one line on stderr, every time."""
    from jaxsph.checkpoint import CheckpointWarning
    from jaxsph.diagnostics import MeasurementWarning
    from jaxsph.driver import CapacityWarning

    with warnings.catch_warnings():
        for category in (CheckpointWarning, CapacityWarning, MeasurementWarning):
            warnings.simplefilter("always", category)
        warnings.showwarning = lambda message, *_: print(
            f"jaxsph: warning: {message}", file=sys.stderr
        )
        yield


def cmd_run(args) -> int:
    """``jaxsph run``: build the scene, run it (resuming from a checkpoint with ``--resume``),
    write its output folder and print the summary's status and metrics as one JSON line.
    Exit 3 if the run stops unhealthy."""
    from jaxsph.driver import SimulationError, simulate

    every = args.checkpoint_every
    if not (every.isascii() and every.isdigit()):
        raise ParameterError(f"--checkpoint-every must be an integer >= 0 (0: off); got {every!r}")
    if args.resume and args.out and Path(args.out).resolve() != Path(args.resume).resolve():
        raise ParameterError(
            f"--out {args.out!r} and --resume {args.resume!r} name different folders; "
            "--resume DIR continues the run in DIR"
        )
    out = check_out(
        args.resume or args.out or f"runs/{args.scene}", "--resume" if args.resume else "--out"
    )
    scene = scenes.build(args.scene, overrides_of(args))
    try:
        with one_line_warnings():
            result = simulate(
                scene,
                out_dir=out,
                progress=not args.quiet,
                throw=True,
                checkpoint_every=int(every),
                resume=args.resume is not None,
            )
    except SimulationError as err:
        print(f"jaxsph: {err}", file=sys.stderr)
        print(f"jaxsph: output so far is in {out}", file=sys.stderr)
        return EXIT_UNHEALTHY
    summary = result.summary
    report = {"out": out, "status": summary["status"], "metrics": summary["metrics"]}
    if result.resumed_from_step is not None:
        report["resumed_from_step"] = result.resumed_from_step
    print(json.dumps(report))
    return 0


def cmd_grad(args) -> int:
    """``jaxsph grad``: the value of an output and its gradient with respect to ``--wrt`` by
    autodiff (``sensitivity.gradient``), optionally checked by central finite differences;
    writes ``gradient.json`` and prints a JSON line. Exit 3 if the run stops unhealthy."""
    import pathlib
    import time

    from jaxsph import io
    from jaxsph.state import describe_status

    wrt = [w.strip() for w in args.wrt.split(",") if w.strip()]
    if not wrt:
        raise ParameterError("--wrt expects PARAM[,PARAM...]")
    sensitivity.check_names(wrt)
    if not 0 < args.fd_step < 1:
        raise ParameterError(f"--fd-step must be in (0, 1); got {args.fd_step}")
    out = pathlib.Path(check_out(args.out or f"runs/{args.scene}-grad"))
    scene = scenes.build(args.scene, overrides_of(args))
    start = time.perf_counter()
    result = sensitivity.gradient(
        scene,
        args.of,
        wrt,
        fd_check=args.fd_check,
        fd_step=args.fd_step,
        checkpoint=args.checkpoint,
    )
    status = result.pop("status")
    result["status"] = "ok" if status == 0 else "; ".join(describe_status(status))
    result.update(scene=scene.name, params=scene.values, steps=scene.n_steps)
    result["wall_time_s"] = time.perf_counter() - start
    out.mkdir(parents=True, exist_ok=True)
    io.write_json_atomic(out / "gradient.json", result)
    print(json.dumps({"out": str(out), "value": result["value"], "wrt": result["wrt"]}))
    if status:
        print(f"jaxsph: the run stopped unhealthy: {result['status']}", file=sys.stderr)
        return EXIT_UNHEALTHY
    return 0


def parse_vary(items: list[str]) -> dict[str, list[str]]:
    """``["re=50,100", "alpha=0,0.1"]`` -> ``{"re": ["50", "100"], "alpha": ["0", "0.1"]}``."""
    out = {}
    for item in items:
        key, sep, values = item.partition("=")
        listed = [v.strip() for v in values.split(",") if v.strip()]
        if not sep or not key.strip() or not listed:
            raise ParameterError(f"--vary expects PARAM=v1,v2,...; got {item!r}")
        out[key.strip()] = listed
    return out


def cmd_sweep(args) -> int:
    """``jaxsph sweep``: run the members of a parameter sweep batched (``sweep.sweep``) and
    write ``sweep.csv``, ``sweep.json``, each member's history and ``sweep.png``. Exit 3 if a
    member stops unhealthy."""
    import csv
    import pathlib

    from jaxsph import io, plotting, sweep

    out = pathlib.Path(check_out(args.out or f"runs/{args.scene}-sweep"))
    with one_line_warnings():
        result = sweep.sweep(
            args.scene,
            parse_vary(args.vary),
            overrides_of(args),
            devices=args.devices,
            progress=not args.quiet,
        )
    out.mkdir(parents=True, exist_ok=True)
    keys = list(dict.fromkeys(k for row in result.rows for k in row))
    with (out / "sweep.csv").open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=keys)
        writer.writeheader()
        writer.writerows(result.rows)
    io.write_json_atomic(
        out / "sweep.json",
        {
            "scene": args.scene,
            "varied": result.varied,
            "params": result.params,
            "members": len(result.rows),
            "compiled_programs": result.groups,
            "devices": result.devices,
            "compile_time_s": result.compile_time_s,
            "run_time_s": result.run_time_s,
            "capacity_raises": result.capacity_raises,
        },
    )
    for index, history in enumerate(result.histories):  # member k: row k of sweep.csv
        (out / "members" / f"{index:03d}").mkdir(parents=True, exist_ok=True)
        io.write_history(out / "members" / f"{index:03d}" / "history.h5", history)
    plotting.sweep_plot(result.rows, result.varied, out / "sweep.png")
    failed = sum(row["status"] != "ok" for row in result.rows)
    print(json.dumps({"out": str(out), "members": len(result.rows), "failed": failed}))
    return EXIT_UNHEALTHY if failed else 0


def cmd_bench(args) -> int:
    """``jaxsph bench``: time a step by phase for each particle count and precision
    (``bench.bench_case``); writes ``bench.json`` and ``bench.md`` and prints the table."""
    import pathlib

    from jaxsph import bench, io

    if args.scene not in bench.SCENES:
        raise ParameterError(f"--scene must be one of {', '.join(bench.SCENES)}")
    for n in args.n:
        if not 64 <= n <= 10_000_000:
            raise ParameterError(f"--n must be in [64, 10000000]; got {n}")
    if not 1 <= args.repeats <= 1000:
        raise ParameterError(f"--repeats must be in [1, 1000]; got {args.repeats}")
    if args.warm_steps is None:
        args.warm_steps = bench.WARM_STEPS
    if not 0 <= args.warm_steps <= 100_000:
        raise ParameterError(f"--warm-steps must be in [0, 100000]; got {args.warm_steps}")
    out = pathlib.Path(check_out(args.out or "runs/bench"))
    overrides = overrides_of(args)
    for precision in args.precision:  # validate every case before the first compiles
        bench.build(args.scene, args.n[0], precision, overrides)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for n in args.n:
        for precision in args.precision:
            rows.append(
                bench.bench_case(
                    args.scene,
                    n,
                    precision,
                    repeats=args.repeats,
                    warm_steps=args.warm_steps,
                    overrides=overrides,
                )
            )
            print(bench.markdown_table(rows[-1:]).splitlines()[-1], flush=True)
            io.write_json_atomic(out / "bench.json", rows)
            (out / "bench.md").write_text(bench.markdown_report(rows))
    print(bench.markdown_report(rows))
    return 0


def _run_force_filter(folder: Path) -> float:
    """The ``force_filter`` of the run in ``folder``: from its ``summary.json``, or for a sweep
    member (``OUT/members/NNN``) from the sweep's ``sweep.json``; else the default, 1 D/U."""
    folder = folder.resolve()
    sources = [folder / "summary.json"]
    if folder.parent.name == "members":
        sources.append(folder.parent.parent / "sweep.json")
    for path in sources:
        if path.is_file():
            params = json.loads(path.read_text()).get("params") or {}
            if "force_filter" in params:
                return float(params["force_filter"])
    return 1.0


def cmd_lift(args) -> int:
    """``jaxsph lift RUN_DIR``: lift and drag per time window of a finished cylinder run.

    Reads ``RUN_DIR/history.h5`` (a run folder or a sweep member, ``OUT/members/NNN``) and
    prints, per window of ``--window`` D/U counted back from the end
    (``scenes.cylinder.lift_windows``): the mean, amplitude and rms of Cl, the window's St,
    the mean Cd, and the shedding mode's mean envelope A and growth rate d ln A / dt. The
    forces are filtered with the run's ``force_filter`` unless ``--force-filter`` is given.
    ``--landau A_LO A_HI`` also fits d ln A / dt = sigma - l A^2 over the growth phase with
    A_LO < A < A_HI (``diagnostics.landau_fit``). Writes ``RUN_DIR/lift_windows.json``.
    """
    from jaxsph import diagnostics, io
    from jaxsph.scenes.cylinder import lift_and_envelope, lift_windows

    folder = Path(args.run)
    if not (folder / "history.h5").is_file():
        raise ParameterError(f"{str(folder)!r} holds no history.h5 (a run or sweep member folder)")
    if not args.window > 0:
        raise ParameterError(f"--window must be positive; got {args.window}")
    force_filter = _run_force_filter(folder) if args.force_filter is None else args.force_filter
    if not force_filter >= 0:
        raise ParameterError(f"--force-filter must be >= 0; got {force_filter}")
    history = io.read_history(folder / "history.h5")
    if "force_pressure_y" not in history:
        raise ParameterError(f"the history in {str(folder)!r} records no body force")
    if history["time"].size < 4:
        raise ParameterError(f"the history in {str(folder)!r} has fewer than 4 samples")
    rows = lift_windows(history, window=args.window, force_filter=force_filter)
    print(
        "| t | Cl mean | Cl amplitude | Cl rms | St | Cd mean | A | d ln A / dt |\n"
        "|---|---|---|---|---|---|---|---|"
    )

    def number(value, spec):
        return "-" if value is None else format(value, spec)

    for r in rows:
        print(
            f"| {r['t_start']:.0f}-{r['t_end']:.0f} | {r['cl_mean']:+.4f} "
            f"| {r['cl_amplitude']:.4f} | {r['cl_rms']:.4f} | {number(r['strouhal'], '.4f')} "
            f"| {r['cd_mean']:.3f} | {r['envelope_mean']:.4f} "
            f"| {number(r['growth_rate'], '+.4f')} |"
        )
    landau = None
    if args.landau:
        a_lo, a_hi = args.landau
        _, _, _, envelope = lift_and_envelope(history, force_filter)
        try:
            landau = diagnostics.landau_fit(history["time"], envelope, a_lo, a_hi)
        except ValueError as err:
            raise ParameterError(f"--landau: {err}") from None
        print(
            f"Stuart-Landau fit over t = {landau['t_start']:.1f}-{landau['t_end']:.1f} "
            f"({a_lo:g} < A < {a_hi:g}): sigma = {landau['sigma']:+.4f} U/D, "
            f"l = {landau['l']:.3f}"
        )
    io.write_json_atomic(
        folder / "lift_windows.json",
        {
            "window": args.window,
            "force_filter": force_filter,
            "windows": rows,
            "landau": None if landau is None else {"a_lo": a_lo, "a_hi": a_hi, **landau},
        },
    )
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The ``jaxsph`` argument parser with its sub-commands (``jaxsph COMMAND --help``)."""
    parser = argparse.ArgumentParser(prog="jaxsph", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="run a scene and write summary.json, history and snapshots")
    run.add_argument("scene", help="scene name (see `jaxsph scenes`)")
    run.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a scene parameter (repeatable)",
    )
    run.add_argument("--preset", choices=tuple(scenes.PRESETS), help="numerical preset")
    run.add_argument("--out", help="output folder (default runs/SCENE)")
    run.add_argument("--quiet", action="store_true", help="no progress bar")
    run.add_argument(
        "--checkpoint-every",
        default="0",
        metavar="N",
        help="write a checkpoint to OUT/checkpoints at the first chunk end at or past every N "
        "steps, and at the end (default 0: off)",
    )
    run.add_argument(
        "--resume",
        metavar="DIR",
        help="continue the run in DIR from its newest intact checkpoint (same SCENE and --set "
        "values, but a later --set t_end=T extends the run; --out defaults to DIR)",
    )
    run.set_defaults(func=cmd_run)
    lst = sub.add_parser("scenes", help="list scenes and their parameters")
    lst.set_defaults(func=cmd_scenes)
    grad = sub.add_parser("grad", help="gradient of an output by autodiff, with an FD check")
    grad.add_argument("scene", help="scene name (see `jaxsph scenes`)")
    grad.add_argument("--of", required=True, help="output, e.g. kinetic_energy_decay, cd_mean")
    grad.add_argument("--wrt", required=True, help="PARAM[,PARAM...], e.g. re,alpha")
    grad.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    grad.add_argument("--preset", choices=tuple(scenes.PRESETS), help="numerical preset")
    grad.add_argument("--fd-check", action="store_true", help="compare with central FD")
    grad.add_argument("--fd-step", type=float, default=1e-4, help="relative FD step")
    grad.add_argument(
        "--checkpoint",
        default="nested",
        choices=sensitivity.CHECKPOINT_MODES,
        help="reverse-mode checkpointing (nested: 2 sqrt(n) states and n PPE solutions; "
        "nested-lean: O(sqrt n) memory, the PPEs solved again)",
    )
    grad.add_argument("--out", help="output folder (default runs/SCENE-grad)")
    grad.set_defaults(func=cmd_grad)
    swp = sub.add_parser("sweep", help="vmapped parameter sweep: sweep.csv and a plot")
    swp.add_argument("scene", help="scene name (see `jaxsph scenes`)")
    swp.add_argument(
        "--vary", action="append", default=[], metavar="PARAM=v1,v2,...", help="repeatable"
    )
    swp.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    swp.add_argument("--preset", choices=tuple(scenes.PRESETS), help="numerical preset")
    swp.add_argument("--devices", type=int, help="devices to shard the batch over (default all)")
    swp.add_argument("--out", help="output folder (default runs/SCENE-sweep)")
    swp.add_argument("--quiet", action="store_true", help="no progress bar")
    swp.set_defaults(func=cmd_sweep)
    bnc = sub.add_parser("bench", help="time per step by phase: bench.json and bench.md")
    bnc.add_argument("--scene", default="taylor-green", help="taylor-green or cylinder")
    bnc.add_argument(
        "--n", type=int, nargs="+", default=[2500, 10_000, 40_000], help="particle counts"
    )
    bnc.add_argument(
        "--precision", nargs="+", default=["float64", "float32"], choices=("float64", "float32")
    )
    bnc.add_argument("--repeats", type=int, default=5, help="timed calls per figure (median)")
    bnc.add_argument(
        "--warm-steps",
        type=int,
        help="steps run before the timing, so the lattice has disordered (default 100)",
    )
    bnc.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    bnc.add_argument("--preset", choices=tuple(scenes.PRESETS), help="numerical preset")
    bnc.add_argument("--out", help="output folder (default runs/bench)")
    bnc.set_defaults(func=cmd_bench)
    lift = sub.add_parser(
        "lift", help="lift and drag per time window of a cylinder run: lift_windows.json"
    )
    lift.add_argument("run", help="run folder with history.h5 (or a sweep member folder)")
    lift.add_argument("--window", type=float, default=20.0, help="window length [D/U]")
    lift.add_argument(
        "--force-filter",
        type=float,
        help="running-mean width of the forces [D/U] (default: the run's force_filter)",
    )
    lift.add_argument(
        "--landau",
        type=float,
        nargs=2,
        metavar=("A_LO", "A_HI"),
        help="fit d ln A / dt = sigma - l A^2 over the growth phase with A_LO < A < A_HI",
    )
    lift.set_defaults(func=cmd_lift)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the command in ``argv`` (default: the command line) and return its exit code:
    0, 2 for bad input, 3 for a run that stopped unhealthy, 141 for a closed stdout."""
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except ParameterError as err:
        print(f"jaxsph: error: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except BrokenPipeError:
        # the rest of stdout goes nowhere, so the interpreter's flush at exit cannot fail again
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return EXIT_BROKEN_PIPE


if __name__ == "__main__":
    sys.exit(main())
