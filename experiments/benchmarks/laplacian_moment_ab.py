"""Interleaved A/B of the two Laplacian renormalisations (``laplacian_moment`` trace and
tensor): the same scene built with each, both developed for 100 steps, then jitted 10-step
rollouts called alternately (the order swapped every round); prints each one's median step
and their ratio.

    python experiments/benchmarks/laplacian_moment_ab.py                 # Taylor-Green nx 100
    python experiments/benchmarks/laplacian_moment_ab.py --scene cylinder --set resolution=8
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


def developed(scene_name: str, values: dict, moment: str):
    """(jitted 10-step rollout, state after 100 steps, params) for one renormalisation."""
    scene = scenes.build(scene_name, {**values, "snapshots": 0, "laplacian_moment": moment})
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
    parser.add_argument("--rounds", type=int, default=20)
    args = parser.parse_args()
    values = {"nx": 100} if args.scene == "taylor-green" and not args.set else {}
    values.update(parse_assignments(args.set))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MeasurementWarning)
        programs = {m: developed(args.scene, values, m) for m in ("trace", "tensor")}
    times = {m: [] for m in programs}
    for r in range(args.rounds):
        for moment in ("trace", "tensor") if r % 2 == 0 else ("tensor", "trace"):
            chunk, state, params = programs[moment]
            start = time.perf_counter()
            jax.block_until_ready(chunk(state, params))
            times[moment].append((time.perf_counter() - start) / CHUNK)
    trace, tensor = (float(np.median(times[m])) for m in ("trace", "tensor"))
    print(
        f"{args.scene} {values}: trace {1e3 * trace:.2f} ms/step, tensor {1e3 * tensor:.2f} "
        f"ms/step, ratio {tensor / trace:.3f} ({args.rounds} calls each)"
    )


if __name__ == "__main__":
    main()
