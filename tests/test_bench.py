"""``jaxsph bench``: the table has every phase and a converged PPE; bad input exits 2 before
anything compiles. (Benchmarks are never timed tests: nothing here asserts a speed.)"""

import json

import pytest

from jaxsph.cli import EXIT_BAD_INPUT, main


@pytest.mark.integration
def test_bench_writes_json_and_markdown_with_every_phase(tmp_path, capsys):
    out = tmp_path / "bench"
    assert (
        main(
            ["bench", "--n", "144", "--precision", "float64", "--repeats", "1"]
            + ["--warm-steps", "15", "--out", str(out)]
        )
        == 0
    )
    (row,) = json.loads((out / "bench.json").read_text())
    assert row["particles"] == 144 and row["precision"] == "float64"
    assert row["warm_steps"] == 20  # rounded up to whole 10-step rollouts
    assert row["preconditioner"] == "jacobi"  # taylor-green's "auto" at 144 particles
    # every phase of the fused step is found in the profiler trace (TGV: no boundaries)
    for key in ("step_ms", "neighbors_ms", "operators_ms", "ppe_ms", "shifting_ms", "compile_s"):
        assert row[key] > 0, key
    assert row["diagnostics_ms"] > 0 and row["boundaries_ms"] == 0
    assert row["cg_residual"] <= 10 * row["cg_tol"]
    assert row["us_per_particle_step"] == pytest.approx(1e3 * row["step_ms"] / 144)
    assert row["steal_percent"] is None or 0 <= row["steal_percent"] <= 100
    # the single kernel sums, each with its ratio to the fixed C figure (bench.C_REFERENCE_MS)
    from jaxsph.bench import C_REFERENCE_MS

    for key in C_REFERENCE_MS:
        assert row[key] > 0, key
    table = (out / "bench.md").read_text().split("\n\n")
    steps, kernels = (part.splitlines() for part in table)
    assert steps[0].startswith("| N | precision | step ms") and len(steps) == 3
    assert kernels[0].startswith("| N | precision | neighbor list ms (x C)") and len(kernels) == 3
    assert kernels[2].count("x)") == len(C_REFERENCE_MS)


def test_steal_percent_is_the_stolen_share_of_the_ticks_between_two_readings():
    from jaxsph.bench import cpu_ticks, steal_percent

    assert steal_percent((10, 1000), (35, 1100)) == pytest.approx(25.0)
    assert steal_percent((10, 1000), (10, 1000)) is None  # no time passed
    assert steal_percent(None, (35, 1100)) is None  # no /proc/stat
    reading = cpu_ticks()
    if reading is not None:  # Linux: steal is one of the counted fields
        assert 0 <= reading[0] <= reading[1]


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--n", "10"], "--n must be in"),
        (["--scene", "poiseuille"], "--scene must be one of"),
        (["--repeats", "0"], "--repeats must be in"),
        (["--warm-steps", "-1"], "--warm-steps must be in"),
        (["--set", "kernel=gauss"], "parameter 'kernel' must be"),
    ],
)
def test_bench_bad_input_exits_2(args, message, capsys):
    assert main(["bench", *args]) == EXIT_BAD_INPUT
    assert message in capsys.readouterr().err


def test_instruction_phases_follow_the_named_scopes():
    """HLO instructions map to the innermost phase scope; tuple-typed ops (sort) and loop
    bodies included; unscoped work is "operators"."""
    import jax
    import jax.numpy as jnp

    from jaxsph.bench import instruction_phases

    def f(x, k):
        with jax.named_scope("ppe"):
            y = jax.lax.fori_loop(0, 3, lambda i, v: jnp.sin(v) * 1.1, x)
        with jax.named_scope("neighbours"):
            _, order = jax.lax.sort((k, jnp.arange(k.shape[0])), num_keys=1)
        return y * 2.0 + order

    x, k = jnp.linspace(0.0, 1.0, 64), jnp.arange(64)[::-1]
    phases = instruction_phases(jax.jit(f).lower(x, k).compile().as_text())
    by_opcode = {}
    for opcode, phase in phases.values():
        by_opcode.setdefault(opcode, set()).add(phase)
    assert by_opcode["sort"] == {"neighbours"}
    assert by_opcode["while"] == {"ppe"}
    assert set().union(*by_opcode.values()) <= {"ppe", "neighbours", "operators"}
