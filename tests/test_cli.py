import numpy as np
import pytest

from apnjax import cli, optimal, preset


def test_demo_prints_where_and_when_it_ends(capsys):
    assert cli.main(["demo"]) == 0
    out = capsys.readouterr().out
    assert "left the domain after 40 steps, t = 4.0000" in out


def test_optimal_writes_the_exact_path(tmp_path, capsys):
    path = tmp_path / "best.csv"
    assert cli.main(["optimal", "linear-I", "--out", str(path)]) == 0
    params = preset("linear-I").env
    best = optimal.exact(params.field, params.start, params.target,
                         radius=params.target_radius)
    assert f"T* = {best.time:.6f}" in capsys.readouterr().out
    np.testing.assert_allclose(np.loadtxt(path, delimiter=",", skiprows=1), best.path)


def test_default_command_trains_and_saves(tmp_path, capsys):
    assert cli.main(["--updates", "2", "--seeds", "1", "--quiet", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "preset linear-I, fast mode, 1 seeds, 2 updates" in out
    assert (tmp_path / "linear-I" / "result.pkl").is_file()


def test_errors_are_messages_not_tracebacks(tmp_path, capsys):
    assert cli.main(["figure", "fig3a", "--from", str(tmp_path / "missing")]) == 2
    assert "no training result for linear-I" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        cli.main(["train", "linear-3"])
    with pytest.raises(SystemExit):
        cli.main(["train", "--seeds", "0"])
