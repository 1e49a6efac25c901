"""The README's Python examples run as printed (in order, in one namespace, as a reader would
paste them); those that train run in the slow suite."""

import re
from pathlib import Path

import matplotlib
import pytest

matplotlib.use("Agg")

README = Path(__file__).resolve().parent.parent / "README.md"
_TRAINS = re.compile(r"\b(train|sweep|refine|resume)\(")


def _blocks():
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)
    # A cluster's start-up cannot run here.
    return [b for b in blocks if "jax.distributed.initialize" not in b]


def _run(blocks):
    namespace = {"__name__": "readme"}
    for block in blocks:
        exec(compile(block, str(README), "exec"), namespace)


def test_the_readme_has_examples():
    assert len(_blocks()) >= 6


def test_the_readme_examples_that_do_not_train_run_as_printed(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    _run([b for b in _blocks() if not _TRAINS.search(b)])


@pytest.mark.slow
def test_every_readme_example_runs_as_printed(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    _run(_blocks())
