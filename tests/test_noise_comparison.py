"""The learned-vs-optimum-vs-plan comparison under noise (issue 14, section 3)."""

import matplotlib
import numpy as np
import pytest

from apnjax import config, fields, noise_comparison
from apnjax.env import EnvParams

matplotlib.use("Agg")

# A flowless corridor: the target straight ahead, small enough to solve in seconds.
CORRIDOR = EnvParams(field=fields.linear(0.0), domain=(0.0, 1.6, 0.0, 1.0), start=(0.3, 0.5),
                     target=(1.3, 0.5), target_radius=0.1, dt=0.1, resolution=(16, 10),
                     max_steps=40)
TINY = dict(seeds=2, n_updates=2, grid=(49, 31), episodes=16)


@pytest.fixture(scope="module")
def without_noise():
    return noise_comparison.compare_under_noise(CORRIDOR, 0.0, 0.0, **TINY)


def test_without_noise_the_optimum_and_the_plan_are_one_policy(without_noise):
    row = without_noise
    # D = 0: both solves are the same chain, and every flight is the same deterministic one.
    assert row.optimum == row.plan
    assert row.optimum_error == 0.0 and row.plan_error == 0.0
    np.testing.assert_array_equal(row.learned_error, 0.0)
    assert row.learned.shape == (2,)
    assert row.optimum == pytest.approx(0.9, abs=0.02)  # distance minus radius at v0 = 1
    assert row.optimum_chain == pytest.approx(0.9, abs=1e-3)
    # Nothing flies faster than the optimum; an exit costs the boundary penalty in time.
    assert np.all(row.learned >= row.optimum - 1e-6)
    assert noise_comparison.exit_cost(CORRIDOR) == pytest.approx(
        CORRIDOR.boundary_penalty_multiplier * 40 * 0.1)


def test_the_error_of_timed_out_flights_is_never_nan():
    costs = np.array([[np.inf, np.inf], [1.0, np.inf], [1.0, 3.0]])
    mean, error = noise_comparison._mean_and_error(costs)
    np.testing.assert_array_equal(mean, [np.inf, np.inf, 2.0])
    np.testing.assert_array_equal(error, [0.0, np.inf, 1.0 / np.sqrt(2)])


def test_the_table_and_the_figure_show_every_row(without_noise):
    rows = [without_noise, without_noise._replace(rotational_diffusion=0.3)]
    text = noise_comparison.table(rows)
    assert len(text.splitlines()) == 2 + len(rows)
    figure = noise_comparison.figure(rows)
    ax = figure.axes[0]
    assert len(ax.get_lines()) >= 3
    assert ax.get_xlabel() == "rotational diffusion $D_r$"


@pytest.mark.parametrize(("d_t", "d_r", "match"), [
    (-0.1, 0.0, "translational_diffusion"),
    (0.0, float("nan"), "rotational_diffusion"),
])
def test_bad_noise_is_refused_before_training(d_t, d_r, match):
    with pytest.raises(ValueError, match=match):
        noise_comparison.compare_under_noise(CORRIDOR, d_t, d_r, **TINY)


@pytest.mark.parametrize(("n_updates", "trained"), [(None, config.NOISY_UPDATES), (3, 3)])
def test_the_training_length_is_the_recipes_unless_given(monkeypatch, n_updates, trained):
    class Trained(Exception):
        pass

    def record_and_stop(cfg, **_):
        raise Trained(cfg.n_updates)

    monkeypatch.setattr(noise_comparison, "train", record_and_stop)
    with pytest.raises(Trained) as stopped:
        noise_comparison.compare_under_noise(CORRIDOR, 0.0, 0.3, seeds=2, n_updates=n_updates,
                                             grid=(49, 31), episodes=16)
    assert stopped.value.args == (trained,)


def test_an_empty_figure_is_refused():
    with pytest.raises(ValueError, match="rows"):
        noise_comparison.figure([])
