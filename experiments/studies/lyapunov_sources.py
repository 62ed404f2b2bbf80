"""Sources of tangent growth: the leading Lyapunov exponents of the step map, one suspect
switched at a time.

Each variant is spun up from rest over its own ``t_end`` and its leading ``--modes``
exponents are measured over the following ``segments x every`` steps
(``jaxsph.lyapunov.scene_spectrum``). The cylinder variants are at Re 100, D/dx 5, 3 D
upstream, 8 D downstream, 6 D wide, kick 1 (shedding by t = 30); the Taylor-Green ones at
nx 24, Re 100. Writes experiments/results/lyapunov_sources.json.

    python experiments/studies/lyapunov_sources.py            # every variant
    python experiments/studies/lyapunov_sources.py --only tgv # names containing "tgv"
"""

from __future__ import annotations

import argparse
import json
import pathlib
import time

import jax

from jaxsph import lyapunov, scenes

jax.config.update("jax_enable_x64", True)

RESULTS = pathlib.Path(__file__).parents[1] / "results"
CYLINDER = {
    "shifting_model": "xu",  # the sources of Xu's shift and its tapered variant
    "re": 100.0,
    "resolution": 5,
    "upstream": 3.0,
    "downstream": 8.0,
    "width": 6.0,
    "kick": 1.0,
    "t_end": 30.0,
    "snapshots": 0,
}
TGV = {"nx": 24, "re": 100.0, "t_end": 0.5}
VARIANTS = {
    "tgv xu": ("taylor-green", TGV),
    "tgv taper": ("taylor-green", {**TGV, "shifting_taper": True}),
    "tgv no shift": ("taylor-green", {**TGV, "shifting": False}),
    "tgv taper cg 1e-12": ("taylor-green", {**TGV, "shifting_taper": True, "cg_tol": 1e-12}),
    "tgv fickian": ("taylor-green", {**TGV, "shifting_model": "fickian"}),
    "cylinder fickian": ("cylinder", {**CYLINDER, "shifting_model": "fickian"}),
    "cylinder xu": ("cylinder", CYLINDER),
    "cylinder taper": ("cylinder", {**CYLINDER, "shifting_taper": True}),
    "cylinder taper periodic sides": (
        "cylinder",
        {**CYLINDER, "shifting_taper": True, "sides": "periodic"},
    ),
    "cylinder taper pseudo no-slip": (
        "cylinder",
        {**CYLINDER, "shifting_taper": True, "no_slip": "pseudo"},
    ),
    "cylinder no shift": ("cylinder", {**CYLINDER, "shifting": False}),
    "cylinder taper quintic": (
        "cylinder",
        {**CYLINDER, "shifting_taper": True, "kernel": "quintic_spline"},
    ),
    "cylinder taper re 40 (steady)": (
        "cylinder",
        {**CYLINDER, "shifting_taper": True, "re": 40.0, "kick": 0.0},
    ),
    "cylinder taper order 1": (
        "cylinder",
        {**CYLINDER, "shifting_taper": True, "shifting_order": 1},
    ),
    "cylinder taper C 0.05": (
        "cylinder",
        {**CYLINDER, "shifting_taper": True, "shift_coefficient": 0.05},
    ),
    "cylinder taper float32": (
        "cylinder",
        {**CYLINDER, "shifting_taper": True, "precision": "float32"},
    ),
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", default="", help="run the variants whose name contains this")
    parser.add_argument("--exact", action="store_true", help="--only is the whole name")
    parser.add_argument("--modes", type=int, default=4)
    parser.add_argument("--segments", type=int, default=30)
    parser.add_argument("--every", type=int, default=10)
    args = parser.parse_args()
    RESULTS.mkdir(exist_ok=True)
    path = RESULTS / "lyapunov_sources.json"
    table = json.loads(path.read_text()) if path.exists() else {}
    for name, (scene_name, params) in VARIANTS.items():
        if args.only not in name or (args.exact and args.only != name):
            continue
        scene = scenes.build(scene_name, params)
        start = time.perf_counter()
        try:
            result = lyapunov.scene_spectrum(
                scene, modes=args.modes, segments=args.segments, every=args.every
            )
            row = result.summary()
        except RuntimeError as err:
            row = {"error": str(err)}
        row.update(scene=scene_name, params=params, wall_time_s=time.perf_counter() - start)
        row.update(modes=args.modes, segments=args.segments, every=args.every)
        table[f"{name}, K {args.modes}"] = row
        path.write_text(json.dumps(table, indent=1))
        lead = row.get("exponents", [float("nan")])[0]
        print(
            f"{name:32s} lambda_1 = {lead:9.3f}  {row.get('n_positive')} positive of "
            f"{args.modes}  ({row['wall_time_s']:.0f} s)",
            flush=True,
        )


if __name__ == "__main__":
    main()
