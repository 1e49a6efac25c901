"""The notebooks: stored without outputs, and every cell runs on tiny settings."""

import re
from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")
pytest.importorskip("ipykernel")

from apnjax import optimal, preset  # noqa: E402

NOTEBOOKS = Path(__file__).resolve().parent.parent / "notebooks"
NAMES = ("discretisation_convergence", "flows", "k_sweep", "noise", "quickstart")


def _read(name):
    return nbformat.read(NOTEBOOKS / f"{name}.ipynb", as_version=4)


def _run(name, tmp_path, monkeypatch):
    monkeypatch.setenv("APNJAX_NOTEBOOK_TINY", "1")  # the kernel inherits the environment
    notebook = _read(name)
    client = nbclient.NotebookClient(notebook, timeout=600, kernel_name="python3",
                                     resources={"metadata": {"path": str(tmp_path)}})
    client.execute()  # raises CellExecutionError, naming the cell, if any cell fails
    return notebook


def _text(notebook):
    return "".join(output.get("text", "") for cell in notebook.cells
                   if cell.cell_type == "code" for output in cell.outputs)


def _images(notebook):
    return sum("image/png" in output.get("data", {}) for cell in notebook.cells
               if cell.cell_type == "code" for output in cell.outputs)


def test_the_notebooks_are_there_without_outputs():
    assert sorted(p.stem for p in NOTEBOOKS.glob("*.ipynb")) == sorted(NAMES)
    for name in NAMES:
        notebook = _read(name)
        nbformat.validate(notebook)
        code = [cell for cell in notebook.cells if cell.cell_type == "code"]
        assert all(cell.outputs == [] and cell.execution_count is None for cell in code)
        # The parameter cell (first code cell) reads the tiny switch.
        assert 'os.environ.get("APNJAX_NOTEBOOK_TINY") == "1"' in code[0].source


def test_quickstart_runs_and_reports_the_exact_optimum(tmp_path, monkeypatch):
    notebook = _run("quickstart", tmp_path, monkeypatch)
    env = preset("linear-I").env
    optimum = optimal.exact(env.field, env.start, env.target, radius=float(env.target_radius))
    text = _text(notebook)
    assert f"T* = {optimum.time:.4f}" in text
    assert len(re.findall(r"^seed +\d+: reached", text, flags=re.M)) == 2  # tiny: 2 seeds
    assert _images(notebook) == 4  # paths, learning curves, policy map, Fig. 3a


def test_flows_runs_a_row_and_draws_the_world(tmp_path, monkeypatch):
    notebook = _run("flows", tmp_path, monkeypatch)
    text = _text(notebook)
    rows = re.findall(r"^\| (taylor-green|double-gyre) \| (cell|local flow \+ target) \| "
                      r"(\d+)/2 \|", text, flags=re.M)
    # Tiny: the double gyre with local sensing, 2 seeds.
    assert [row[:2] for row in rows] == [("double-gyre", "local flow + target")]
    assert re.search(r"^double-gyre: certified T\* = \d\.\d{4} .*steady field: False$", text,
                     flags=re.M)
    assert _images(notebook) == 1


# In the slow suite: the noise notebook (its figure's API, noise_comparison, is tested in the
# default suite by tests/test_noise_comparison.py).
@pytest.mark.slow
def test_noise_runs_a_row_per_noise_strength_and_draws_the_figure(tmp_path, monkeypatch):
    notebook = _run("noise", tmp_path, monkeypatch)
    rows = re.findall(r"^\| 0\.01 \| (\S+) \|", _text(notebook), flags=re.M)
    assert [float(d_r) for d_r in rows] == [0.0, 0.3]  # tiny: two strengths
    assert "deterministic optimum on the grid: 0.9" in _text(notebook)
    assert _images(notebook) == 1


# In the slow suite (pytest -m slow): the default suite runs the quickstart notebook
@pytest.mark.slow
def test_k_sweep_runs_one_row_and_one_path_panel_per_strength(tmp_path, monkeypatch):
    notebook = _run("k_sweep", tmp_path, monkeypatch)
    rows = re.findall(r"^ *(\d\.\d\d) +(\d\.\d+) +\d+/2", _text(notebook), flags=re.M)
    assert [float(k) for k, _ in rows] == [0.4, 0.6]
    env = preset("linear-I").env
    for k, time in rows:
        field = type(env.field)(float(k))
        expected = optimal.exact(field, env.start, env.target, radius=float(env.target_radius))
        assert float(time) == pytest.approx(expected.time, abs=6e-4)
    assert _images(notebook) == 2


@pytest.mark.slow
def test_discretisation_convergence_runs_every_level(tmp_path, monkeypatch):
    notebook = _run("discretisation_convergence", tmp_path, monkeypatch)
    text = _text(notebook)
    levels = re.findall(r"^linear-I +whole-step +h x(\S+) +T\* = (\S+) +(\d+)/2 reach", text,
                        flags=re.M)
    # The coarsest level, then one refine.
    assert [float(f) for f, _, _ in levels] == [2.0, 1.0]
    # Each level is judged against the optimum for its own, smaller target ball.
    times = [float(t) for _, t, _ in levels]
    assert times[0] < times[1]
    assert re.search(r"^linear-I +whole-step: (p = |no fit)", text, flags=re.M)
    # Beside the final policies, the best ones each run kept.
    assert len(re.findall(r"\| kept: +\d+/2 median", text)) == 2
    assert re.search(r"^linear-I +whole-step: kept policies (p = |no fit)", text, flags=re.M)
    assert _images(notebook) == 1
