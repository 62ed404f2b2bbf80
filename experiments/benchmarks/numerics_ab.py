"""Interleaved A/B of two numerical settings of one scene (default: the two Laplacian
renormalisations, ``laplacian_moment`` trace and tensor): the scene built with each, both
developed for 100 steps, then jitted 10-step rollouts called alternately (the order swapped
every round); prints each one's median step and their ratio B / A.

    python experiments/benchmarks/numerics_ab.py                 # Taylor-Green nx 100
    python experiments/benchmarks/numerics_ab.py --scene cylinder --set resolution=8
    python experiments/benchmarks/numerics_ab.py --a laplacian_order=2 --b laplacian_order=4
    python experiments/benchmarks/numerics_ab.py --scene cylinder --set resolution=8 \\
        --a shifting_model=xu --b shifting_model=fickian
"""

from __future__ import annotations

import argparse
import time
import warnings

import jax
import numpy as np

from jaxsph import integrate, scenes
from jaxsph.cli import parse_assignments
from jaxsph.diagnostics import MeasurementWarning

jax.config.update("jax_enable_x64", True)  # float64, the default precision, needs it

CHUNK = 10


def developed(scene_name: str, values: dict):
    """(jitted 10-step rollout, state after 100 steps, params) for one setting."""
    scene = scenes.build(scene_name, {**values, "snapshots": 0})
    config = scene.config

    @jax.jit
    def chunk(state, params):
        return integrate.rollout(config, state, params, CHUNK)[0]

    state = scene.state
    for _ in range(100 // CHUNK):
        state = chunk(state, scene.params)
    return chunk, jax.block_until_ready(state), scene.params


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scene", default="taylor-green")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    parser.add_argument("--a", default="laplacian_moment=trace", metavar="K=V,K=V")
    parser.add_argument("--b", default="laplacian_moment=tensor", metavar="K=V,K=V")
    parser.add_argument("--rounds", type=int, default=20)
    args = parser.parse_args()
    values = {"nx": 100} if args.scene == "taylor-green" and not args.set else {}
    values.update(parse_assignments(args.set))
    settings = {
        name: parse_assignments(text.split(",")) for name, text in (("A", args.a), ("B", args.b))
    }
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MeasurementWarning)
        programs = {n: developed(args.scene, {**values, **s}) for n, s in settings.items()}
    times = {n: [] for n in programs}
    for r in range(args.rounds):
        for name in ("A", "B") if r % 2 == 0 else ("B", "A"):
            chunk, state, params = programs[name]
            start = time.perf_counter()
            jax.block_until_ready(chunk(state, params))
            times[name].append((time.perf_counter() - start) / CHUNK)
    a, b = (float(np.median(times[n])) for n in ("A", "B"))
    print(
        f"{args.scene} {values}: A ({args.a}) {1e3 * a:.2f} ms/step, B ({args.b}) "
        f"{1e3 * b:.2f} ms/step, ratio B/A {b / a:.3f} ({args.rounds} calls each)"
    )


if __name__ == "__main__":
    main()
