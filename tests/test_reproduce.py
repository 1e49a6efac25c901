"""reproduce: the results table from saved results and optima, the files, and clear errors."""

import matplotlib

matplotlib.use("Agg")

import csv  # noqa: E402
import dataclasses  # noqa: E402
import math  # noqa: E402

import numpy as np  # noqa: E402
import pytest  # noqa: E402
from scipy.integrate import quad  # noqa: E402
from test_figures import TINY, tiny_result  # noqa: E402

from apnjax import PRESETS, fields, figures, optimal, preset, storage  # noqa: E402
from apnjax.baselines import planners  # noqa: E402
from apnjax.evaluation import refly  # noqa: E402
from apnjax.reproduce import Row, reproduce, straight_line_time  # noqa: E402


def _rows(path):
    with open(path, newline="") as file:
        return list(csv.DictReader(file))


def test_straight_line_time_matches_the_shear_integral_and_flags_infeasible_lines():
    shear = preset("shear-I").env
    k, radius = -0.5, float(shear.target_radius)
    # Along x = 0 the flow (k (1 - y^2), 0) is crosswise: the speed along y is
    # sqrt(v0^2 - u^2), up to the ball's edge at y = 1 - radius.
    expected, _ = quad(lambda y: 1 / math.sqrt(1 - (k * (1 - y * y)) ** 2), -1.0, 1.0 - radius)
    assert straight_line_time(shear) == pytest.approx(expected, rel=1e-6)
    # Linear flow k = 0.6 along the diagonal: the cross-flow beats v0 beyond x = sqrt(2) / k.
    assert straight_line_time(preset("linear-I").env) == math.inf
    still = dataclasses.replace(shear, field=fields.linear(0.0))
    assert straight_line_time(still) == pytest.approx(2.0 - radius, rel=1e-6)


def test_table_gaps_come_from_the_saved_results_and_the_exact_optimum(tmp_path):
    names = ("linear-I", "linear-II")  # one compiled training program, shared with test_figures
    runs_dir = tmp_path / "runs"
    for name in names:
        storage.save_result(tiny_result(name, arriving=True), runs_dir, name)
    out = reproduce(tmp_path, presets=names, settings=TINY, progress=False,
                    figure_names=("fig3a", "fig3b"))
    assert out.trained == []  # the saved results were used
    rows = _rows(out.results_csv)
    assert list(rows[0]) == list(Row._fields)
    assert [row["preset"] for row in rows] == list(names)
    for row in rows:
        result = tiny_result(row["preset"], arriving=True)  # what was saved (a cached copy)
        env_params = result.config.env
        times = np.asarray(refly(result.greedy, env_params).arrival_time, dtype=np.float64)
        np.testing.assert_allclose(times, result.arrival_time, rtol=1e-5)  # resolved: agree
        arrived = times[np.isfinite(times)]
        assert int(row["reached"]) == arrived.size >= 1
        assert float(row["learned_median"]) == pytest.approx(np.median(arrived))
        assert float(row["learned_min"]) == pytest.approx(arrived.min())
        optimum = optimal.exact(env_params.field, env_params.start, env_params.target,
                                radius=float(env_params.target_radius)).time
        assert float(row["optimum"]) == pytest.approx(optimum)
        assert float(row["gap"]) == pytest.approx((np.median(arrived) - optimum) / optimum)
        assert float(row["gap"]) >= 0.0  # a flown path is never faster than the optimum
        assert float(row["dijkstra"]) == pytest.approx(
            planners.plan_env(env_params, method="dijkstra").followed_time)
    # The cross-flow beats v0 on the diagonal in both: no straight line.
    assert [row["straight_line"] for row in rows] == ["inf", "inf"]
    markdown = out.results_md.read_text()
    for row in rows:
        assert f"| {row['preset']} | {row['reached']}/{row['seeds']} |" in markdown
        assert f"{100 * float(row['gap']):+.1f}%" in markdown
    written = sorted(p.name for p in out.figures)
    assert written == ["fig3a.pdf", "fig3a.png", "fig3b.pdf", "fig3b.png"]
    assert not [p for p in tmp_path.rglob("*.tmp")]  # atomic writes leave no temporaries


def test_corrupt_result_is_a_value_error_naming_its_path(tmp_path):
    corrupt = storage.result_path(tmp_path / "runs", "linear-I")
    corrupt.parent.mkdir(parents=True)
    corrupt.write_bytes(b"truncated")
    with pytest.raises(ValueError, match=str(corrupt)):
        reproduce(tmp_path, presets=("linear-I",), settings=TINY, progress=False)


def test_wrong_preset_and_unwritable_output_are_clear_errors(tmp_path):
    with pytest.raises(ValueError, match="unknown preset 'linear-3'"):
        reproduce(tmp_path, presets=("linear-3",), settings=TINY, progress=False)
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    with pytest.raises(ValueError, match=f"cannot write to the output directory {blocker}"):
        reproduce(blocker / "out", presets=("linear-I",), settings=TINY, progress=False)
    with pytest.raises(ValueError, match="unknown figure 'fig4'"):
        reproduce(tmp_path, presets=("linear-I",), settings=TINY, figure_names=("fig4",))
    with pytest.raises(ValueError, match="figure fig3e needs the presets grf2-I, grf2-II"):
        reproduce(tmp_path, presets=("linear-I",), settings=TINY, figure_names=("fig3e",))
    with pytest.raises(ValueError, match="seeds"):
        reproduce(tmp_path, seeds=0, presets=("linear-I",), settings=TINY, progress=False)


@pytest.mark.slow
def test_reproduce_all_eight_presets_from_scratch(tmp_path):
    out = reproduce(tmp_path, settings=TINY, progress=False)
    assert sorted(out.trained) == sorted(PRESETS)
    rows = _rows(out.results_csv)
    assert len(rows) == 8 and [row["preset"] for row in rows] == list(PRESETS)
    for row in rows:
        result = storage.load_result(out.runs_dir, row["preset"])
        assert int(row["seeds"]) == TINY.seeds
        times = np.asarray(refly(result.greedy, result.config.env).arrival_time)
        assert int(row["reached"]) == int(np.isfinite(times).sum())
        if row["preset"].startswith("grf"):
            assert row["reference"] == "certified" and row["certified"] == "True"
            assert row["note"].startswith("certified by flight")
            # A learned time below the certified optimum would be a defect of the simulation.
            assert np.all(times[np.isfinite(times)] >= float(row["optimum"]) * 0.995)
        elif row["preset"].startswith("linear"):
            assert row["reference"] == "exact"
        if int(row["reached"]):
            median = np.median(times[np.isfinite(times)])
            optimum = float(row["optimum"])
            assert float(row["gap"]) == pytest.approx((median - optimum) / optimum)
        else:
            assert math.isnan(float(row["gap"]))
    names = {p.stem for p in out.figures}
    assert names == set(figures.FIGURES)
    for path in out.figures:
        assert path.stat().st_size > 5000
    assert "## Optima" in out.results_md.read_text()
