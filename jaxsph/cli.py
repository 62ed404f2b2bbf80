"""Command-line interface: ``jaxsph run SCENE --set k=v ... --out DIR`` and ``jaxsph scenes``.

Errors in the input are one line on stderr naming the parameter and its allowed range, with
exit code 2 and no traceback; a run that stops unhealthy prints its diagnostic and exits 3
after writing the output it has.
"""

from __future__ import annotations

import argparse
import json
import sys

from jaxsph import scenes
from jaxsph.scenes import ParameterError

EXIT_BAD_INPUT = 2
EXIT_UNHEALTHY = 3


def parse_assignments(items: list[str]) -> dict[str, str]:
    """``["a=1", "b=x"]`` -> ``{"a": "1", "b": "x"}``; malformed items are errors."""
    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ParameterError(f"--set expects key=value; got {item!r}")
        out[key.strip()] = value.strip()
    return out


def cmd_scenes(args) -> int:
    for name, spec in scenes.SCENES.items():
        print(f"{name}: {spec.doc}")
        for p in spec.parameters:
            print(f"    {p.name} = {p.default!r:<14} {p.allowed:<34} {p.doc}")
        print()
    return 0


def cmd_run(args) -> int:
    from jaxsph.driver import SimulationError, simulate

    scene = scenes.build(args.scene, parse_assignments(args.set))
    out = args.out or f"runs/{args.scene}"
    try:
        result = simulate(scene, out_dir=out, progress=not args.quiet, throw=True)
    except SimulationError as err:
        print(f"jaxsph: {err}", file=sys.stderr)
        print(f"jaxsph: output so far is in {out}", file=sys.stderr)
        return EXIT_UNHEALTHY
    summary = result.summary
    print(json.dumps({"out": out, "status": summary["status"], "metrics": summary["metrics"]}))
    return 0


def build_parser() -> argparse.ArgumentParser:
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
    run.add_argument("--out", help="output folder (default runs/SCENE)")
    run.add_argument("--quiet", action="store_true", help="no progress bar")
    run.set_defaults(func=cmd_run)
    lst = sub.add_parser("scenes", help="list scenes and their parameters")
    lst.set_defaults(func=cmd_scenes)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except ParameterError as err:
        print(f"jaxsph: error: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT


if __name__ == "__main__":
    sys.exit(main())
