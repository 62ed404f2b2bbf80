"""Property-based tests (hypothesis, bounded): a random configuration either fails validation
with a ParameterError that names a parameter, or runs a few steps and ends either healthy with
finite fields or stopped with a diagnosed status; never an XLA error, a hang or silent NaN."""

import re

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from jaxsph import driver, scenes
from jaxsph.kernels import KERNELS
from jaxsph.state import GRADIENT_MODELS, PRECISIONS, describe_status

# deterministic and bounded: CI sees the same examples, and each run compiles at most this many
# static configurations
RUNS = settings(
    max_examples=6,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.too_slow],
)
VALIDATION = settings(max_examples=200, deadline=None, derandomize=True, database=None)

TGV_SPEC = {p.name: p for p in scenes.SCENES["taylor-green"].parameters}


def _anything():
    """Values of every type, in and far out of every range."""
    return st.one_of(
        st.floats(allow_nan=True, allow_infinity=True),
        st.integers(-(10**6), 10**6),
        st.booleans(),
        st.text(max_size=8),
        st.sampled_from(["float16", "sum ", "1e400", "nan", "-0", "true", ""]),
    )


@VALIDATION
@given(name=st.sampled_from(sorted(TGV_SPEC)), value=_anything())
def test_any_value_is_accepted_in_range_or_refused_naming_the_parameter(name, value):
    try:
        resolved = scenes.SCENES["taylor-green"].resolve({name: value})
    except scenes.ParameterError as err:
        assert f"'{name}'" in str(err)
        assert "must be" in str(err)
        return
    parsed = resolved[name]
    p = TGV_SPEC[name]
    if p.choices is not None:
        assert parsed in p.choices
    elif p.type in (int, float):
        assert np.isfinite(parsed)
        assert p.low is None or parsed >= p.low
        assert p.high is None or parsed <= p.high


@st.composite
def tgv_configurations(draw):
    return {
        "nx": draw(st.integers(6, 20)),  # below 8 is refused
        "re": draw(st.sampled_from([1.0, 10.0, 100.0, 1e4])),
        "t_end": 0.05,
        "cfl": draw(st.sampled_from([0.1, 0.5, 1.0, 1.5])),  # 1.5 is refused
        "alpha": draw(st.sampled_from([0.0, 0.1, 1.0])),
        "shifting": draw(st.booleans()),
        "gradient_model": draw(st.sampled_from(GRADIENT_MODELS)),
        "kernel": draw(st.sampled_from(tuple(KERNELS))),
        "h_over_dx": draw(st.sampled_from([1.0, 1.3, 2.0])),
        "precision": draw(st.sampled_from(PRECISIONS)),
        "max_neighbors": draw(st.sampled_from([8, 32, 64])),
        "snapshots": 0,
    }


@pytest.mark.integration
@RUNS
@given(values=tgv_configurations())
def test_random_configuration_runs_healthy_or_stops_with_a_diagnosis(values):
    try:
        scene = scenes.build("taylor-green", values)
    except scenes.ParameterError as err:
        assert re.search(r"parameters? '", str(err)), err
        return
    result = driver.simulate(scene, throw=False)
    state = result.final
    status = int(state.status)
    if status == 0:
        assert result.summary["status"] == "ok"
        assert int(state.step) == scene.n_steps
        for field in (state.position, state.velocity, state.pressure, state.density):
            assert np.all(np.isfinite(np.asarray(field)))
    else:
        assert describe_status(status)
        assert result.summary["status"].startswith("run stopped at step")
    assert np.all(np.isfinite(result.history["kinetic_energy"][result.history["status"] == 0]))
