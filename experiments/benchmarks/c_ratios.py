"""The bench's single kernels against a serial C reference timed beside them.

The fixed C figures of ``bench.C_REFERENCE_MS`` (neighbour list 2.6-3.6 ms, density sum 1.6,
Laplacian with geometry 2.1, matvec 0.35 at N = 40,000) were measured once; a shared virtual
machine's speed varies over time (host steal, memory contention), so `jaxsph bench`'s "x C"
columns vary with it. Here `c_reference/kernels.c` (gcc -O3 -march=native, with and without
-ffast-math, the faster build per kernel; one core) and `bench.kernel_times` (JAX, jitted,
the process's threads) run on the same mid-run TGV state in alternating rounds, and the
ratios are taken round by round. The C results are checked against JAX's first: the same
neighbour-pair count, the density sum and the Laplacian to 1e-10 (relative), the matvec equal
to minus the Laplacian.

    python experiments/benchmarks/c_ratios.py                     # N = 40,000, 5 rounds
    python experiments/benchmarks/c_ratios.py --n 10000 --rounds 3

Needs gcc (not a dependency of the package). Writes experiments/results/c_ratios.json.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import shutil
import statistics
import subprocess
import tempfile

import jax
import jax.numpy as jnp
import numpy as np

from jaxsph import bench, operators
from jaxsph.integrate import rollout

jax.config.update("jax_enable_x64", True)

HERE = pathlib.Path(__file__).parent
KERNELS = ("neighbor_list_ms", "density_sum_ms", "laplacian_ms", "laplacian_matvec_ms")


BUILDS = {"O3": ["-O3", "-march=native"], "fast-math": ["-O3", "-march=native", "-ffast-math"]}


def compile_reference(folder: pathlib.Path) -> dict[str, pathlib.Path]:
    """gcc builds of c_reference/kernels.c into ``folder``, by name of ``BUILDS``."""
    if shutil.which("gcc") is None:
        raise SystemExit("c_ratios.py needs gcc on the PATH")
    source = HERE / "c_reference" / "kernels.c"
    binaries = {}
    for name, flags in BUILDS.items():
        binaries[name] = folder / f"kernels-{name}"
        subprocess.run(["gcc", *flags, "-o", binaries[name], source, "-lm"], check=True)
    return binaries


def write_input(path: pathlib.Path, config, state, volume) -> None:
    """The C program's input: 14 header doubles, then positions, volumes and the field f."""
    nx, ny = config.cells_per_axis
    mass = np.asarray(state.mass)
    if not np.allclose(mass, mass[0]):
        raise SystemExit("the C reference assumes equal particle masses")
    head = [
        state.position.shape[0],
        config.max_neighbors,
        nx,
        ny,
        *map(float, config.periodic),
        *config.lower,
        *config.box_length,
        config.cutoff,
        config.h,
        operators.ETA2_OVER_H2 * config.h**2,
        mass[0],
    ]
    arrays = [
        head,
        np.asarray(state.position).ravel(),
        np.asarray(volume),
        np.asarray(state.pressure),
    ]
    path.write_bytes(b"".join(np.asarray(a, dtype=np.float64).tobytes() for a in arrays))


def jax_results(config, state, neighbors, volume):
    """JAX's density sum and plain Morris Laplacian of the pressure (the bench's kernels), for
    the C check."""
    density, laplacian = bench.plain_kernels(config)
    rho = density(state.position, neighbors, state.mass, state.active)
    lap = laplacian(state.position, neighbors, volume, state.pressure)
    return np.asarray(rho), np.asarray(lap)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--n", type=int, default=40000)
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--repeats", type=int, default=30, help="timed calls per kernel and round")
    parser.add_argument(
        "--out", type=pathlib.Path, default=HERE.parent / "results" / "c_ratios.json"
    )
    args = parser.parse_args()

    built = bench.build("taylor-green", args.n, "float64")
    config, params = built.config, built.params
    run = jax.jit(lambda s: rollout(config, s, params, bench.TIMED_STEPS))
    state = built.state
    for _ in range(bench.WARM_STEPS // bench.TIMED_STEPS):
        state, _, _ = run(state)
    neighbors, pairs, volume, coeff = bench.kernel_inputs(config, state, params)
    n = state.position.shape[0]

    with tempfile.TemporaryDirectory() as scratch:
        scratch = pathlib.Path(scratch)
        binaries = compile_reference(scratch)
        write_input(scratch / "input.bin", config, state, volume)
        rho, lap = jax_results(config, state, neighbors, volume)
        pairs_jax = int(jnp.sum(neighbors.mask))

        def run_c(name: str) -> dict:
            out = scratch / f"out-{name}.bin"
            done = subprocess.run(
                [binaries[name], scratch / "input.bin", str(args.repeats), out],
                check=True,
                capture_output=True,
                text=True,
            )
            return {**json.loads(done.stdout), "results": np.fromfile(out).reshape(3, n)}

        checks = {}
        for name in binaries:
            first = run_c(name)
            c_rho, c_lap, c_matvec = first["results"]
            scale = np.max(np.abs(lap))
            checks[name] = check = {
                "pairs_c": first["pairs"],
                "pairs_jax": pairs_jax,
                "density_max_rel_diff": float(np.max(np.abs(c_rho - rho) / np.abs(rho))),
                "laplacian_max_diff_over_max": float(np.max(np.abs(c_lap - lap)) / scale),
                "matvec_plus_laplacian_over_max": float(np.max(np.abs(c_matvec + c_lap)) / scale),
            }
            print("check", name, check, flush=True)
            if (
                check["pairs_c"] != pairs_jax
                or check["density_max_rel_diff"] > 1e-10
                or check["laplacian_max_diff_over_max"] > 1e-10
                or check["matvec_plus_laplacian_over_max"] > 1e-10
            ):
                raise SystemExit(f"C build {name} does not compute what JAX computes")

        rounds = []
        for r in range(args.rounds):
            ticks = bench.cpu_ticks()
            builds = {name: run_c(name) for name in binaries}
            c_ms = {k: min(b[k] for b in builds.values()) for k in KERNELS}
            jax_ms = bench.kernel_times(
                config, state, neighbors, pairs, volume, coeff, repeats=args.repeats
            )
            steal = bench.steal_percent(ticks, bench.cpu_ticks())
            ratio = {k: jax_ms[k] / c_ms[k] for k in KERNELS}
            rounds.append(
                {
                    "c_ms": c_ms,
                    "c_ms_by_build": {
                        name: {k: b[k] for k in KERNELS} for name, b in builds.items()
                    },
                    "jax_ms": jax_ms,
                    "ratio": ratio,
                    "steal_percent": steal,
                }
            )
            print(
                f"round {r} (steal {steal if steal is None else round(steal, 1)} %): "
                + ", ".join(
                    f"{k[:-3]} {jax_ms[k]:.2f} / {c_ms[k]:.2f} ms = {ratio[k]:.2f}x"
                    for k in KERNELS
                ),
                flush=True,
            )

    summary = {
        "n": n,
        "max_neighbors": config.max_neighbors,
        "cell_capacity": config.cell_capacity,
        "builds": BUILDS,
        "checks": checks,
        "median_ratio": {k: statistics.median(r["ratio"][k] for r in rounds) for k in KERNELS},
        "median_c_ms": {k: statistics.median(r["c_ms"][k] for r in rounds) for k in KERNELS},
        "median_jax_ms": {k: statistics.median(r["jax_ms"][k] for r in rounds) for k in KERNELS},
        "rounds": rounds,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(summary, indent=2))
    print("median ratios", {k: round(v, 2) for k, v in summary["median_ratio"].items()})
    print("median C ms", {k: round(v, 3) for k, v in summary["median_c_ms"].items()})
    print("median JAX ms", {k: round(v, 3) for k, v in summary["median_jax_ms"].items()})


if __name__ == "__main__":
    main()
