"""Every notebook in notebooks/ runs top to bottom at its tiny size (JAXSPH_NOTEBOOK_TINY=1):
the code cells are executed in order in one namespace, as a kernel would, with a non-interactive
matplotlib backend. Notebooks are committed without outputs."""

import json
import pathlib

import matplotlib
import pytest

pytestmark = pytest.mark.integration  # each notebook is a whole workflow

NOTEBOOKS = sorted((pathlib.Path(__file__).parent.parent / "notebooks").glob("*.ipynb"))


def test_there_are_notebooks():
    assert len(NOTEBOOKS) >= 4


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_runs_at_tiny_size(path, monkeypatch, tmp_path):
    notebook = json.loads(path.read_text())
    cells = [c for c in notebook["cells"] if c["cell_type"] == "code"]
    assert all(not c["outputs"] and c["execution_count"] is None for c in cells), (
        "commit notebooks without outputs"
    )
    monkeypatch.setenv("JAXSPH_NOTEBOOK_TINY", "1")
    monkeypatch.chdir(tmp_path)
    matplotlib.use("Agg")
    namespace = {"__name__": "__main__"}
    for index, cell in enumerate(cells):
        source = "".join(cell["source"])
        exec(compile(source, f"{path.name}[cell {index}]", "exec"), namespace)
    import matplotlib.pyplot as plt

    plt.close("all")
