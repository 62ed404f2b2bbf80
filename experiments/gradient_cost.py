"""Time and memory of reverse-mode gradients against the forward run (issues #4 and #5).

For a scene and step count, compiles the forward rollout and ``jax.grad`` of an output with
each checkpointing mode of ``jaxsph.sensitivity`` ("none": every intermediate kept, "step":
one state per step, "nested": two-level, ~2 sqrt(n) states), reads XLA's memory estimate of
each compiled program (``memory_analysis``: temporaries + arguments + outputs), and runs those
whose estimate fits under ``--max-gib``. Writes experiments/results/gradient_cost.json.

    python experiments/gradient_cost.py                         # TGV nx 50, 1000 steps
    python experiments/gradient_cost.py --scene cylinder --steps 700 --set resolution=10 \
        --set re=100 --run-max-gib 0                            # memory estimate only
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import pathlib
import time

import jax

import jaxsph  # noqa: F401  (float64)
from jaxsph import scenes, sensitivity
from jaxsph.cli import parse_assignments
from jaxsph.integrate import rollout

RESULTS = pathlib.Path(__file__).parent / "results"
GIB = 2.0**30


def footprint(compiled) -> float:
    m = compiled.memory_analysis()
    total = m.temp_size_in_bytes + m.argument_size_in_bytes + m.output_size_in_bytes
    return total / GIB


def timed(fn, *args, repeat: int = 1) -> float:
    jax.block_until_ready(fn(*args))  # warm
    start = time.perf_counter()
    for _ in range(repeat):
        jax.block_until_ready(fn(*args))
    return (time.perf_counter() - start) / repeat


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scene", default="taylor-green")
    parser.add_argument("--of", default=None, help="output (default: kinetic_energy / cd_mean)")
    parser.add_argument("--steps", type=int, default=1000)
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    parser.add_argument("--run-max-gib", type=float, default=8.0, help="run if estimate fits")
    args = parser.parse_args()
    overrides = {"nx": "50"} if args.scene == "taylor-green" else {}
    overrides |= parse_assignments(args.set)
    scene = scenes.build(args.scene, overrides)
    scene = dataclasses.replace(scene, n_steps=args.steps)
    of = args.of or ("cd_mean" if args.scene == "cylinder" else "kinetic_energy")
    theta = sensitivity.base_values(scene, ["re"])
    particles = int((scene.state.kind != jaxsph.Kind.INACTIVE).sum())

    def forward(th):
        params = sensitivity.apply(scene, th)
        return rollout(scene.config, scene.state, params, scene.n_steps)[0].velocity

    rows = {}
    t0 = time.perf_counter()
    compiled = jax.jit(forward).lower(theta).compile()
    rows["forward"] = {"compile_s": time.perf_counter() - t0, "gib": footprint(compiled)}
    if footprint(compiled) <= args.run_max_gib:
        rows["forward"]["run_s"] = timed(compiled, theta)
    for mode in sensitivity.CHECKPOINT_MODES:
        grad = jax.grad(sensitivity.output_fn(scene, of, checkpoint=mode))
        t0 = time.perf_counter()
        compiled = jax.jit(grad).lower(theta).compile()
        rows[mode] = {"compile_s": time.perf_counter() - t0, "gib": footprint(compiled)}
        if rows[mode]["gib"] <= args.run_max_gib:
            rows[mode]["run_s"] = timed(compiled, theta)
        print(mode, rows[mode], flush=True)
    base = rows["forward"].get("run_s")
    for row in rows.values():
        if base and "run_s" in row:
            row["time_over_forward"] = row["run_s"] / base
    out = {
        "scene": args.scene,
        "of": of,
        "params": scene.values,
        "particles": particles,
        "steps": scene.n_steps,
        "device": str(jax.devices()[0]),
        "modes": rows,
    }
    print(json.dumps(out["modes"], indent=1))
    RESULTS.mkdir(exist_ok=True)
    name = f"gradient_cost_{args.scene}_{args.steps}.json"
    (RESULTS / name).write_text(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
