"""Command-line interface: ``jaxsph run SCENE --set k=v ... --out DIR`` (or ``jaxsph run
--config run.toml``, ``jaxsph run --from DIR/summary.json``), ``jaxsph scenes``,
``jaxsph grad SCENE --of OUTPUT --wrt PARAM,... [--fd-check]``,
``jaxsph sweep SCENE --vary PARAM=v1,v2,...``, ``jaxsph bench [--n N ...]``,
``jaxsph lift RUN_DIR [--window W] [--landau A_LO A_HI]`` and
``jaxsph export RUN_OR_SWEEP_DIR [--out FILE.h5]``.

Errors in the input are one line on stderr naming the parameter and its allowed range, with
exit code 2 and no traceback; a run that stops unhealthy prints its diagnostic and exits 3
after writing the output it has; Ctrl-C stops ``jaxsph run`` at the end of the chunk in
progress, writes the output so far with a checkpoint and exits 130 with one line (other
commands exit 130 at once). A reader that closes stdout early (``jaxsph scenes | head``)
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

import jax

from jaxsph import scenes, sensitivity
from jaxsph.scenes import ParameterError

EXIT_BAD_INPUT = 2
EXIT_UNHEALTHY = 3
EXIT_BROKEN_PIPE = 128 + signal.SIGPIPE
EXIT_INTERRUPTED = 128 + signal.SIGINT
CONFIG_KEYS = ("scene", "preset", "params")  # and "vary" for a sweep
AUTO_FD_STEPS = 20  # jaxsph grad checks a longer run's derivative by finite differences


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


def read_toml(path: str, option: str = "--config") -> dict:
    """The TOML file ``path`` as a dict; a missing, unreadable or malformed file is a
    ``ParameterError`` of one line naming ``option`` and the file."""
    import tomllib

    file = Path(path)
    if not file.is_file():
        raise ParameterError(f"{option} {path!r}: no such file")
    try:
        with file.open("rb") as f:
            return tomllib.load(f)
    except tomllib.TOMLDecodeError as err:
        reason = (str(err).splitlines() or ["malformed"])[0]
        raise ParameterError(f"{option} {path!r} is not valid TOML: {reason}") from None
    except OSError as err:
        raise ParameterError(f"{option} {path!r} cannot be read: {err.strerror}") from None


def read_config(path: str, *, sweep: bool = False) -> tuple[str | None, dict, dict[str, list]]:
    """(scene, overrides, varied lists) of a run or sweep config file: top-level ``scene`` and
    ``preset`` strings, a ``[params]`` table (the ``--set`` names, typed TOML values) and, for a
    sweep, a ``[vary]`` table of lists. Other keys are refused; the values themselves are
    validated later, by the scene, as ``--set`` values are."""
    config = read_toml(path)
    known = (*CONFIG_KEYS, "vary") if sweep else CONFIG_KEYS
    for key in config:
        if key not in known:
            hint = " ([vary] belongs to jaxsph sweep)" if key == "vary" else ""
            raise ParameterError(
                f"--config {path!r}: unknown key '{key}'{hint}; known: {', '.join(known)}"
            )
    for key in ("scene", "preset"):
        if key in config and not isinstance(config[key], str):
            raise ParameterError(f"--config {path!r}: '{key}' must be a string")
    for key in ("params", "vary"):
        if not isinstance(config.get(key, {}), dict):
            raise ParameterError(f"--config {path!r}: '{key}' must be a table ([{key}])")
    overrides = dict(config.get("params", {}))
    if "preset" in config:
        overrides["preset"] = config["preset"]
    vary = {}
    for name, values in config.get("vary", {}).items():
        if not isinstance(values, list) or not values:
            raise ParameterError(
                f"--config {path!r}: [vary] {name} must be a non-empty list, e.g. {name} = [1, 2]"
            )
        vary[name] = values
    return config.get("scene"), overrides, vary


def scene_of(args, from_file: str | None, source: str) -> str:
    """The scene to run: the positional SCENE, or the one named in ``source`` (``--config``,
    ``--from``); both must agree where both are given."""
    if args.scene and from_file and args.scene != from_file:
        raise ParameterError(
            f"scene '{args.scene}' on the command line and '{from_file}' in {source} differ"
        )
    name = args.scene or from_file
    if not name:
        raise ParameterError(
            f'no scene: name one (jaxsph {args.command} SCENE) or set scene = "..." in '
            "the --config file"
        )
    scenes.get(name)  # an unknown name is an error listing the scenes
    return name


def replay_source(path: str) -> tuple[Path, dict]:
    """(summary.json path, its content) of the run that ``--from path`` (a run folder or its
    summary.json) reruns."""
    file = Path(path)
    if file.is_dir():
        file = file / "summary.json"
    if not file.is_file():
        raise ParameterError(f"--from {path!r}: no summary.json there (a run folder or its file)")
    try:
        summary = json.loads(file.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ParameterError(
            f"--from {str(file)!r} is not a readable summary.json: {err}"
        ) from None
    if not (
        isinstance(summary, dict)
        and isinstance(summary.get("scene"), str)
        and isinstance(summary.get("params"), dict)
    ):
        raise ParameterError(f"--from {str(file)!r} records no scene and params of a jaxsph run")
    return file, summary


def warn_if_other_code(file: Path, summary: dict) -> None:
    """One line on stderr if the run in ``file`` was made by another jaxsph version or commit
    than this one (or recorded neither)."""
    from jaxsph import io

    now = io.code_version()
    then = {key: summary.get(key) for key in ("version", "commit")}

    def label(code):
        commit = f" at commit {code['commit'][:12]}" if code.get("commit") else ""
        return f"jaxsph {code.get('version') or '(unknown version)'}{commit}"

    if then["version"] is None and then["commit"] is None:
        message = f"{str(file)!r} records no code version; the rerun may differ from it"
    elif then["version"] != now["version"] or (
        then["commit"] and now["commit"] and then["commit"] != now["commit"]
    ):
        message = (
            f"{str(file)!r} was written by {label(then)}, this is {label(now)}; the rerun "
            "may differ"
        )
    else:
        return
    print(f"jaxsph: warning: {message}", file=sys.stderr)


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
    """``jaxsph run``: build the scene (from SCENE and ``--set``, a ``--config`` file, or the
    summary of a run to rerun, ``--from``), run it (resuming from a checkpoint with
    ``--resume``), write its output folder and print the summary's status and metrics as one
    JSON line. Exit 3 if the run stops unhealthy, 130 on Ctrl-C (the output so far and a
    checkpoint kept)."""
    from jaxsph.driver import Interrupted, SimulationError, simulate

    every = args.checkpoint_every
    if not (every.isascii() and every.isdigit()):
        raise ParameterError(f"--checkpoint-every must be an integer >= 0 (0: off); got {every!r}")
    overrides, replayed = overrides_of(args), None
    if args.from_run is not None:
        for option, given in (("--config", args.config), ("--preset", args.preset)):
            if given:
                raise ParameterError(
                    f"--from reruns a recorded run with every parameter it recorded; it takes "
                    f"no {option} (change a parameter with --set)"
                )
        replayed, recorded = replay_source(args.from_run)
        name = scene_of(args, recorded["scene"], f"--from {args.from_run!r}")
        overrides = {**recorded["params"], **overrides}
    elif args.config is not None:
        file_scene, file_overrides, _ = read_config(args.config)
        name = scene_of(args, file_scene, f"--config {args.config!r}")
        overrides = {**file_overrides, **overrides}
    else:
        name = scene_of(args, None, "")
    if args.resume:
        if args.out and Path(args.out).resolve() != Path(args.resume).resolve():
            raise ParameterError(
                f"--out {args.out!r} and --resume {args.resume!r} name different folders; "
                "--resume DIR continues the run in DIR"
            )
        if not any(Path(args.resume, "checkpoints").glob("checkpoint_*.h5")):
            raise ParameterError(
                f"--resume {args.resume!r}: no checkpoint there to continue from (a run writes "
                f"them with --checkpoint-every N, and on Ctrl-C); --out {args.resume!r} starts "
                "a new run there"
            )
    default = f"runs/{name}"
    if replayed is not None:
        default = (
            f"runs/{name}-replay" if replayed.parent == Path() else f"{replayed.parent}-replay"
        )
    out = check_out(args.resume or args.out or default, "--resume" if args.resume else "--out")
    if replayed is not None and Path(out).resolve() == replayed.parent.resolve():
        raise ParameterError(
            f"--out {out!r} is the folder of the run that --from reruns; rerun it into another"
        )
    scene = scenes.build(name, overrides)
    if replayed is not None:
        warn_if_other_code(replayed, recorded)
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
    except Interrupted as err:
        stopped = err.result.summary
        print(
            f"jaxsph: interrupted at step {stopped['steps']} of {err.result.scene.n_steps}, "
            f"t = {stopped['t_end']:.6g}; output kept in {out}; the same command with "
            f"--resume {out} continues",
            file=sys.stderr,
        )
        return EXIT_INTERRUPTED
    summary = result.summary
    report = {"out": out, "status": summary["status"], "metrics": summary["metrics"]}
    if result.resumed_from_step is not None:
        report["resumed_from_step"] = result.resumed_from_step
    if replayed is not None:
        report["rerun_of"] = str(replayed)
    print(json.dumps(report))
    return 0


def cmd_grad(args) -> int:
    """``jaxsph grad``: the value of each output in ``--of`` and its derivatives with respect
    to ``--wrt``, by autodiff through the run (``sensitivity.gradient``, optionally checked by
    central finite differences) or, with ``--method ensemble``, as the slope of an ensemble of
    runs with its standard error (``ensemble.ensemble_gradient``); writes ``gradient.json``
    and prints a JSON line. Exit 3 if a run stops unhealthy."""
    import pathlib
    import time

    from jaxsph import io
    from jaxsph.state import describe_status

    wrt = [w.strip() for w in args.wrt.split(",") if w.strip()]
    outputs = [o.strip() for o in args.of.split(",") if o.strip()]
    if not wrt:
        raise ParameterError("--wrt expects PARAM[,PARAM...]")
    if not outputs:
        raise ParameterError("--of expects OUTPUT[,OUTPUT...]")
    if args.method == "ensemble":
        return _grad_ensemble(args, outputs, wrt)
    sensitivity.check_names(wrt)
    if not 0 < args.fd_step < 1:
        raise ParameterError(f"--fd-step must be in (0, 1); got {args.fd_step}")
    if args.fd_points < 2:
        raise ParameterError(f"--fd-points must be an integer >= 2; got {args.fd_points}")
    out = pathlib.Path(check_out(args.out or f"runs/{args.scene}-grad"))
    scene = scenes.build(args.scene, overrides_of(args))
    for of in outputs:
        sensitivity.check_output(scene, of)
    start = time.perf_counter()
    results, unhealthy = {}, 0
    # past a few tens of steps a plain derivative may have exploded (jaxsph lyapunov): check it
    fd_check = args.fd_check if args.fd_check is not None else scene.n_steps > AUTO_FD_STEPS
    for of in outputs:
        result = sensitivity.gradient(
            scene,
            of,
            wrt,
            fd_check=fd_check,
            fd_step=args.fd_step,
            fd_points=args.fd_points,
            checkpoint=args.checkpoint,
        )
        status = result.pop("status")
        unhealthy = unhealthy or status
        result["status"] = "ok" if status == 0 else "; ".join(describe_status(status))
        results[of] = result
    common = {"method": "autodiff", "scene": scene.name, "params": scene.values}
    common.update(steps=scene.n_steps, wall_time_s=time.perf_counter() - start)
    if len(outputs) == 1:  # the one-output layout: {"of", "value", "status", "wrt", ...}
        report = {**results[outputs[0]], **common}
        line = {"out": str(out), "value": report["value"], "wrt": report["wrt"]}
    else:
        report = {"of": outputs, "outputs": results, **common}
        values = {k: {"value": r["value"], "wrt": r["wrt"]} for k, r in results.items()}
        line = {"out": str(out), "outputs": values}
    out.mkdir(parents=True, exist_ok=True)
    io.write_json_atomic(out / "gradient.json", report)
    print(json.dumps(line))
    if unhealthy:
        print(f"jaxsph: the run stopped unhealthy: {describe_status(unhealthy)}", file=sys.stderr)
        return EXIT_UNHEALTHY
    refused = [
        (of, name, entry)
        for of, result in results.items()
        for name, entry in result["wrt"].items()
        if not entry["usable"]
    ]
    for of, name, entry in refused:
        print(
            f"jaxsph: error: d {of} / d {name} by autodiff ({entry['autodiff']:.4g}) is not "
            f"usable: {entry['reason']}; over {scene.n_steps} steps (t = "
            f"{scene.n_steps * float(scene.params.dt):.4g}) the run is past the horizon of a "
            "plain derivative (jaxsph lyapunov measures it): use --method ensemble for a "
            "long-time statistic, or a shorter t_end",
            file=sys.stderr,
        )
    return EXIT_UNHEALTHY if refused else 0


def _grad_ensemble(args, outputs: list[str], wrt: list[str]) -> int:
    """``jaxsph grad --method ensemble``: ``ensemble.ensemble_gradient`` into gradient.json."""
    import pathlib
    import time

    from jaxsph import ensemble, io

    if args.fd_check or args.fd_points != 2:
        raise ParameterError(
            "--fd-check and --fd-points go with --method autodiff (an ensemble has its error)"
        )
    overrides = overrides_of(args)
    scenes.get(args.scene).resolve(overrides)  # bad --set values: refused before any run
    out = pathlib.Path(check_out(args.out or f"runs/{args.scene}-grad"))
    start = time.perf_counter()
    report = ensemble.ensemble_gradient(
        args.scene,
        outputs,
        wrt,
        params=overrides,
        relative_step=args.step,
        points=args.points,
        repeats=args.repeats,
        perturbation=args.perturbation,
        progress=not args.quiet,
    )
    report.update(scene=args.scene, params=overrides, wall_time_s=time.perf_counter() - start)
    out.mkdir(parents=True, exist_ok=True)
    io.write_json_atomic(out / "gradient.json", report)
    line = {}
    for of, entry in report["outputs"].items():
        fits = {n: {k: fit[k] for k in ("derivative", "stderr")} for n, fit in entry["wrt"].items()}
        line[of] = {"value": entry.get("value"), "wrt": fits}
    print(json.dumps({"out": str(out), "method": "ensemble", "outputs": line}))
    if report["failed"]:
        print(
            f"jaxsph: {report['failed']} of {report['members']} ensemble members stopped "
            "unhealthy; the fits leave them out",
            file=sys.stderr,
        )
        return EXIT_UNHEALTHY
    return 0


def cmd_lyapunov(args) -> int:
    """``jaxsph lyapunov``: the leading ``--modes`` Lyapunov exponents of a scene's step map
    (``lyapunov.scene_spectrum``) after the scene's own run (its ``t_end`` is the spin-up),
    over ``--segments`` segments of ``--every`` steps; writes ``lyapunov.json`` (exponents per
    D/U or per unit time, their errors, the number of positive ones and the usable horizon of
    a plain gradient) and prints it as a JSON line."""
    import pathlib
    import time

    from jaxsph import io, lyapunov

    for name in ("modes", "segments", "every"):
        if getattr(args, name) < 1:
            raise ParameterError(f"--{name} must be an integer >= 1; got {getattr(args, name)}")
    if args.segments < 2:
        raise ParameterError("--segments must be >= 2 (the first is a transient); got 1")
    out = pathlib.Path(check_out(args.out or f"runs/{args.scene}-lyapunov"))
    scene = scenes.build(args.scene, overrides_of(args))
    dimension = 4 * scene.state.position.shape[0]
    if args.modes > dimension:
        raise ParameterError(f"--modes must be <= {dimension} for this scene; got {args.modes}")
    start = time.perf_counter()
    try:
        result = lyapunov.scene_spectrum(
            scene, modes=args.modes, segments=args.segments, every=args.every
        )
    except RuntimeError as err:
        print(f"jaxsph: {err}", file=sys.stderr)
        return EXIT_UNHEALTHY
    report = {
        **result.summary(),
        "scene": scene.name,
        "params": scene.values,
        "spinup_steps": scene.n_steps,
        "wall_time_s": time.perf_counter() - start,
    }
    out.mkdir(parents=True, exist_ok=True)
    io.write_json_atomic(out / "lyapunov.json", report)
    print(json.dumps({"out": str(out), **result.summary()}))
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
    write ``sweep.csv``, ``sweep.json``, each member's history and ``sweep.png`` (the members'
    snapshots are written by ``sweep.sweep`` as they run). The scene,
    fixed and varied parameters may come from a ``--config`` file (``[params]``, ``[vary]``);
    ``--set`` and ``--vary`` override it. ``--checkpoint-every`` and ``--resume`` checkpoint
    and continue it (``sweep.sweep``); with ``--coordinator`` it runs across processes
    (``jax.distributed``), each process writes its own members' snapshots, and only process 0
    writes the results and reports. Exit 3 if a member stops unhealthy."""
    import csv
    import pathlib

    from jaxsph import io, plotting, sweep

    fixed, vary = overrides_of(args), parse_vary(args.vary)
    file_scene = None
    if args.config is not None:
        file_scene, file_fixed, file_vary = read_config(args.config, sweep=True)
        # the command line wins: a name set or varied there leaves the file's entry out
        given = fixed.keys() | vary.keys()
        fixed = {**{k: v for k, v in file_fixed.items() if k not in given}, **fixed}
        vary = {**{k: v for k, v in file_vary.items() if k not in given}, **vary}
    args.scene = scene_of(args, file_scene, f"--config {args.config!r}")
    every = sweep_checkpoint_every(args)
    if args.coordinator is not None:
        start_distributed(args)
    import jax

    folder = args.resume or args.out or f"runs/{args.scene}-sweep"
    if jax.process_index() == 0:  # the one process that writes the results
        check_out(folder, "--resume" if args.resume else "--out")
    out = pathlib.Path(folder)
    with one_line_warnings():
        result = sweep.sweep(
            args.scene,
            vary,
            fixed,
            devices=args.devices,
            progress=not args.quiet,
            out_dir=out,
            checkpoint_every=every,
            resume=args.resume is not None,
        )
    failed = sum(row["status"] != "ok" for row in result.rows)
    if jax.process_index() != 0:
        return EXIT_UNHEALTHY if failed else 0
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
            "processes": result.processes,
            "compile_time_s": result.compile_time_s,
            "run_time_s": result.run_time_s,
            "capacity_raises": result.capacity_raises,
        },
    )
    for index, history in enumerate(result.histories):  # member k: row k of sweep.csv
        (out / "members" / f"{index:03d}").mkdir(parents=True, exist_ok=True)
        io.write_history(out / "members" / f"{index:03d}" / "history.h5", history)
    plotting.sweep_plot(result.rows, result.varied, out / "sweep.png")
    report = {"out": str(out), "members": len(result.rows), "failed": failed}
    if args.resume:
        report["resumed"] = result.resumed  # the groups that went on from a checkpoint
    print(json.dumps(report))
    return EXIT_UNHEALTHY if failed else 0


def sweep_checkpoint_every(args) -> int:
    """Check ``jaxsph sweep``'s ``--checkpoint-every``, ``--resume``, ``--out`` and the
    multi-process options (``--coordinator``, ``--num-processes``, ``--process-id``); return
    the checkpoint interval in steps."""
    every = args.checkpoint_every
    if not (every.isascii() and every.isdigit()):
        raise ParameterError(f"--checkpoint-every must be an integer >= 0 (0: off); got {every!r}")
    if args.resume and args.out and Path(args.out).resolve() != Path(args.resume).resolve():
        raise ParameterError(
            f"--out {args.out!r} and --resume {args.resume!r} name different folders; "
            "--resume DIR continues the sweep in DIR"
        )
    explicit = args.coordinator not in (None, "auto")
    given = [n for n in ("num_processes", "process_id") if getattr(args, n) is not None]
    if given and not explicit:
        raise ParameterError(
            f"--{given[0].replace('_', '-')} needs --coordinator HOST:PORT (the address of "
            "process 0)"
        )
    if explicit:
        host, _, port = args.coordinator.rpartition(":")
        if not host or not (port.isascii() and port.isdigit() and 0 < int(port) < 65536):
            raise ParameterError(
                f"--coordinator expects HOST:PORT (port 1-65535) or 'auto'; got "
                f"{args.coordinator!r}"
            )
        if args.num_processes is None or args.num_processes < 1:
            raise ParameterError(
                f"--num-processes must be an integer >= 1 with --coordinator; "
                f"got {args.num_processes}"
            )
        if args.process_id is None or not 0 <= args.process_id < args.num_processes:
            raise ParameterError(
                f"--process-id must be in [0, {args.num_processes - 1}] "
                f"(--num-processes {args.num_processes}); got {args.process_id}"
            )
    return int(every)


def start_distributed(args) -> None:
    """``jax.distributed.initialize`` from ``--coordinator`` (``auto``: the cluster's own
    description of the processes), before JAX starts; CPU processes talk through gloo."""
    import jax

    with contextlib.suppress(AttributeError, ValueError):  # the option of older jax versions
        jax.config.update("jax_cpu_collectives_implementation", "gloo")
    if args.coordinator == "auto":
        jax.distributed.initialize()
    else:
        jax.distributed.initialize(args.coordinator, args.num_processes, args.process_id)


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


def cmd_export(args) -> int:
    """``jaxsph export DIR``: write a run or sweep folder as one HDF5 trajectory file
    (``export.export_run``; layout in docs/guide/outputs.md) and print its path and size."""
    import h5py

    from jaxsph import export

    source = Path(args.source)
    if not source.is_dir():
        raise ParameterError(f"{args.source!r} is not a folder (a run or sweep output folder)")
    out = Path(args.out) if args.out else source / "trajectories.h5"
    if out.is_dir():
        raise ParameterError(f"--out {str(out)!r} is a folder; it must name a file")
    check_out(str(out.parent))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            path = export.export_run(source, out)
        except export.ExportError as err:
            raise ParameterError(str(err)) from None
    for w in caught:
        print(f"jaxsph: warning: {w.message}", file=sys.stderr)
    with h5py.File(path, "r") as f:
        shapes = {name: f[name]["position"].shape[:2] for name in f}
    print(json.dumps({"out": str(path), "trajectories": len(shapes), "frames_particles": shapes}))
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The ``jaxsph`` argument parser with its sub-commands (``jaxsph COMMAND --help``)."""
    parser = argparse.ArgumentParser(prog="jaxsph", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="run a scene and write summary.json, history and snapshots")
    run.add_argument(
        "scene", nargs="?", help="scene name (see `jaxsph scenes`; optional with --config, --from)"
    )
    run.add_argument(
        "--config",
        metavar="FILE",
        help='TOML file with scene = "...", preset = "..." and a [params] table of --set '
        "names and values; --preset and --set override it",
    )
    run.add_argument(
        "--from",
        dest="from_run",
        metavar="RUN",
        help="rerun the run recorded in RUN (a run folder or its summary.json) with every "
        "parameter it recorded (--set overrides one; --out defaults to RUN-replay); warns if "
        "the jaxsph version or commit differs",
    )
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
    grad.add_argument(
        "--fd-check",
        action=argparse.BooleanOptionalAction,
        default=None,
        help=f"compare with central finite differences (default: on for runs of more than "
        f"{AUTO_FD_STEPS} steps); a derivative that differs by more than 10 %%, or has "
        "exploded, is refused (exit 3)",
    )
    grad.add_argument("--fd-step", type=float, default=1e-4, help="relative FD step")
    grad.add_argument(
        "--fd-points",
        type=int,
        default=2,
        help="FD: the least-squares slope over this many values in x +- step x (2: the central "
        "difference; more give the slope's standard error, for outputs with a scatter)",
    )
    grad.add_argument(
        "--method",
        default="autodiff",
        choices=("autodiff", "ensemble"),
        help="autodiff through the run, or the slope of an ensemble of runs with its error "
        "(long-time statistics past the horizon of autodiff)",
    )
    grad.add_argument("--step", type=float, default=0.05, help="ensemble: relative step")
    grad.add_argument("--points", type=int, default=3, help="ensemble: parameter values (odd)")
    grad.add_argument("--repeats", type=int, default=4, help="ensemble: members per value")
    grad.add_argument(
        "--perturbation", type=float, default=1e-3, help="ensemble: initial displacement [dx]"
    )
    grad.add_argument("--quiet", action="store_true", help="ensemble: no progress bar")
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
    swp.add_argument(
        "scene", nargs="?", help="scene name (see `jaxsph scenes`; optional with --config)"
    )
    swp.add_argument(
        "--config",
        metavar="FILE",
        help="TOML file with scene, preset, [params] (fixed) and [vary] (lists of values); "
        "--preset, --set and --vary override it",
    )
    swp.add_argument(
        "--vary", action="append", default=[], metavar="PARAM=v1,v2,...", help="repeatable"
    )
    swp.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    swp.add_argument("--preset", choices=tuple(scenes.PRESETS), help="numerical preset")
    swp.add_argument("--devices", type=int, help="devices to shard the batch over (default all)")
    swp.add_argument("--out", help="output folder (default runs/SCENE-sweep)")
    swp.add_argument("--quiet", action="store_true", help="no progress bar")
    swp.add_argument(
        "--checkpoint-every",
        default="0",
        metavar="N",
        help="write a sweep checkpoint to OUT/checkpoints at the first chunk end at or past "
        "every N steps, and at each group's end (default 0: off)",
    )
    swp.add_argument(
        "--resume",
        metavar="DIR",
        help="continue the sweep in DIR from its newest intact checkpoints (same SCENE, --vary "
        "and --set values; --out defaults to DIR)",
    )
    swp.add_argument(
        "--coordinator",
        metavar="HOST:PORT",
        help="run across processes (jax.distributed): the address of process 0, or 'auto' to "
        "take the processes from the cluster (SLURM, Open MPI, ...)",
    )
    swp.add_argument("--num-processes", type=int, help="with --coordinator HOST:PORT")
    swp.add_argument("--process-id", type=int, help="with --coordinator HOST:PORT: 0 .. P-1")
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
    exp = sub.add_parser(
        "export", help="a run or sweep as one HDF5 trajectory file (positions, ids per frame)"
    )
    exp.add_argument("source", help="run folder (summary.json) or sweep folder (sweep.json)")
    exp.add_argument("--out", help="HDF5 file to write (default SOURCE/trajectories.h5)")
    exp.set_defaults(func=cmd_export)
    lya = sub.add_parser(
        "lyapunov", help="leading Lyapunov exponents of a scene's step map: lyapunov.json"
    )
    lya.add_argument("scene", help="scene name; its t_end is the spin-up before the analysis")
    lya.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    lya.add_argument("--preset", choices=tuple(scenes.PRESETS), help="numerical preset")
    lya.add_argument("--modes", type=int, default=4, help="number of exponents (tangents)")
    lya.add_argument("--segments", type=int, default=20, help="QR re-orthonormalisations")
    lya.add_argument("--every", type=int, default=10, help="steps between QRs")
    lya.add_argument("--out", help="output folder (default runs/SCENE-lyapunov)")
    lya.set_defaults(func=cmd_lyapunov)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the command in ``argv`` (default: the command line) and return its exit code:
    0, 2 for bad input, 3 for a run that stopped unhealthy, 130 for Ctrl-C, 141 for a closed
    stdout."""
    # the command is its own process: float64, the default precision, needs JAX's 64-bit mode
    jax.config.update("jax_enable_x64", True)
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except ParameterError as err:
        print(f"jaxsph: error: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:  # a run's first Ctrl-C ends in cmd_run; this is any other
        print(f"jaxsph: interrupted ({args.command})", file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:
        # the rest of stdout goes nowhere, so the interpreter's flush at exit cannot fail again
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return EXIT_BROKEN_PIPE


if __name__ == "__main__":
    sys.exit(main())
