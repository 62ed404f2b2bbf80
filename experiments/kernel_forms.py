"""How XLA on this CPU prices the forms of one kernel sum, and a CG warm start (issue #5).

1. The plain Morris Laplacian with geometry, sum_j V_j F_ij (f_i - f_j), on the bench's mid-run
   TGV state, written three ways: the operators' form (``pair_geometry`` then
   ``laplacian_coefficients``; r . grad W as r dW/dr from the stored dW/dr / r, so the pair
   vectors drop out), one hand-written scalar expression of the same, and component-major
   [2, N, K] pair vectors reduced to r . grad W (the vector form the operators used before);
   plus ``pair_geometry`` alone (every pair array materialised).
2. CG iterations of the step's PPE warm-started from p^n (what the step does) and from the
   linear extrapolation 2 p^n - p^(n-1), counted through a callback in the matvec.

    python experiments/kernel_forms.py              # N = 40,000, float64
    python experiments/kernel_forms.py --n 10000 --steps 10
"""

from __future__ import annotations

import argparse
import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.scipy.sparse.linalg as jsl

from jaxsph import bench, operators, pressure
from jaxsph.integrate import make_step, rollout
from jaxsph.neighbors import find_neighbors, materialize

jax.config.update("jax_enable_x64", True)


def laplacian_forms(config):
    """name -> function (x, nbrs, volume, f) of the plain Morris Laplacian."""
    plain = dataclasses.replace(config, laplacian_renormalised=False)
    kernel, h = config.kernel, config.h
    eta2 = operators.ETA2_OVER_H2 * h**2
    period = [config.box_length[a] if config.periodic[a] else None for a in range(2)]

    def components(x, nbrs):
        xj = x[nbrs.index]
        parts = []
        for a in range(2):
            d = x[:, None, a] - xj[..., a]
            parts.append(d if period[a] is None else d - period[a] * jnp.round(d / period[a]))
        return parts

    def gathered(field, nbrs):
        return materialize(field)[nbrs.index]

    def operators_form(x, nbrs, volume, f):
        pairs = operators.pair_geometry(plain, x, nbrs)
        coeff = operators.laplacian_coefficients(plain, pairs, volume)
        return operators.row_sum(coeff * (f[:, None] - pairs.gather(f)))

    def scalar_form(x, nbrs, volume, f):
        dx, dy = components(x, nbrs)
        r2 = dx * dx + dy * dy
        ok = nbrs.mask & (r2 > 0)
        r = jnp.sqrt(jnp.where(ok, r2, 1.0))
        f_ij = jnp.where(ok, 2.0 * r * kernel.dw_dr(r, h) / (r2 + eta2), 0.0)
        return jnp.sum(gathered(volume, nbrs) * f_ij * (f[:, None] - gathered(f, nbrs)), axis=1)

    def component_major_form(x, nbrs, volume, f):
        d = jnp.stack(components(x, nbrs), axis=0)  # [2, N, K]
        r2 = jnp.sum(d * d, axis=0)
        ok = nbrs.mask & (r2 > 0)
        r = jnp.sqrt(jnp.where(ok, r2, 1.0))
        d = jnp.where(ok[None], d, 0.0)
        grad_w = jnp.where(ok, kernel.dw_dr(r, h) / r, 0.0)[None] * d
        f_ij = 2.0 * jnp.sum(d * grad_w, axis=0) / (jnp.where(ok, r2, 0.0) + eta2)
        return jnp.sum(gathered(volume, nbrs) * f_ij * (f[:, None] - gathered(f, nbrs)), axis=1)

    return {
        "operators' form": operators_form,
        "one scalar expression": scalar_form,
        "component-major [2, N, K]": component_major_form,
    }


def count_cg_iterations(built, steps: int):
    """(iterations from p^n, iterations from 2 p^n - p^(n-1)) per step after the second."""
    calls = [0]
    cg = jsl.cg

    def counting_cg(matvec, b, **kwargs):
        def counted(x):
            jax.debug.callback(lambda: calls.__setitem__(0, calls[0] + 1))
            return matvec(x)

        return cg(counted, b, **kwargs)

    pressure.jsl.cg = counting_cg
    try:
        step = jax.jit(make_step(built.config))
        state, previous, rows = built.state, None, []
        for _ in range(steps):
            calls[0] = 0
            new, _ = jax.block_until_ready(step(state, built.params))
            warm = calls[0]
            if previous is not None:
                guess = 2.0 * state.pressure - previous
                calls[0] = 0
                jax.block_until_ready(
                    step(eqx.tree_at(lambda s: s.pressure, state, guess), built.params)
                )
                rows.append((warm, calls[0]))
            previous, state = state.pressure, new
    finally:
        pressure.jsl.cg = cg
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=40_000, help="particles (TGV)")
    parser.add_argument("--steps", type=int, default=30, help="steps of the warm-start study")
    args = parser.parse_args()

    built = bench.build("taylor-green", args.n, "float64")
    config, params = built.config, built.params
    state, _, _ = jax.jit(lambda s: rollout(config, s, params, bench.TIMED_STEPS))(built.state)
    x, nbrs = state.position, find_neighbors(config, state.position, state.active)
    args_lap = (x, nbrs, state.mass / state.density, state.pressure)
    forms = laplacian_forms(config)
    reference = jax.jit(forms["operators' form"])(*args_lap)
    for name, fn in forms.items():
        value = jax.jit(fn)(*args_lap)
        error = float(jnp.max(jnp.abs(value - reference)) / jnp.max(jnp.abs(reference)))
        ms = 1e3 * bench.median_time(jax.jit(fn), *args_lap, repeats=20)
        print(f"Laplacian, {name}: {ms:.2f} ms (relative difference {error:.1e})")
    geometry = jax.jit(lambda x, nbrs: operators.pair_geometry(config, x, nbrs))
    print(f"pair_geometry alone: {1e3 * bench.median_time(geometry, x, nbrs, repeats=20):.2f} ms")

    rows = count_cg_iterations(built, args.steps)
    warm = sum(r[0] for r in rows) / len(rows)
    extrapolated = sum(r[1] for r in rows) / len(rows)
    print(
        f"CG iterations per step over {len(rows)} steps: from p^n {warm:.1f}, "
        f"from 2 p^n - p^(n-1) {extrapolated:.1f}"
    )


if __name__ == "__main__":
    main()
