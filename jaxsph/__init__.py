"""jaxsph: differentiable incompressible SPH (stabilised ISPH) in JAX.

The Python API mirrors the CLI with the same names::

    import jaxsph
    result = jaxsph.run("taylor-green", nx=50, re=100, t_end=1.0)   # jaxsph run taylor-green
    result.summary["metrics"]
    jaxsph.scenes.SCENES["taylor-green"].parameters                 # jaxsph scenes

Lower-level pieces (``scenes.build``, the driver ``simulate``, ``integrate.rollout``,
``make_step``) compose with ``jax.grad``/``jax.vmap``/``jax.jit``. Importing jaxsph enables
64-bit floats in JAX (``jax_enable_x64``): float64 is a supported precision and needs it;
float32 runs stay float32.
"""

import os

# XLA:CPU's YNNPACK fusions make this code's masked pair sums and CG matvec slower (the PPE
# about 4x at N = 40,000; docs/design.md, "Memory layout and XLA"). Turn them off unless the
# user set the flag; this only takes effect if no JAX computation ran before jaxsph was
# imported. JAXSPH_KEEP_XLA_FLAGS=1 leaves XLA_FLAGS alone.
_YNN_OFF = "--xla_cpu_experimental_ynn_fusion_type="
if not os.environ.get("JAXSPH_KEEP_XLA_FLAGS") and "ynn_fusion_type" not in os.environ.get(
    "XLA_FLAGS", ""
):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " " + _YNN_OFF).strip()

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

from jaxsph import scenes  # noqa: E402
from jaxsph.driver import RunResult, SimulationError, simulate  # noqa: E402
from jaxsph.integrate import make_step, rollout  # noqa: E402
from jaxsph.scenes import ParameterError  # noqa: E402
from jaxsph.state import Config, Kind, Params, State, Status  # noqa: E402


def run(
    scene: str,
    *,
    out_dir=None,
    progress: bool = False,
    throw: bool = True,
    checkpoint_every: int = 0,
    resume: bool = False,
    **params,
):
    """Build ``scene`` with ``params`` (the names of ``jaxsph run --set``) and run it.

    Returns a ``RunResult`` (final state, history, summary); see ``simulate`` (also for
    ``checkpoint_every`` and ``resume``).
    """
    return simulate(
        scenes.build(scene, params),
        out_dir=out_dir,
        progress=progress,
        throw=throw,
        checkpoint_every=checkpoint_every,
        resume=resume,
    )


__all__ = [
    "Config",
    "Kind",
    "ParameterError",
    "Params",
    "RunResult",
    "SimulationError",
    "State",
    "Status",
    "make_step",
    "rollout",
    "run",
    "scenes",
    "simulate",
]
