"""apnjax.curve_log: the scalars a curve point is summarised into."""

import math

import numpy as np

from apnjax.curve_log import summary
from apnjax.training import Curves


def test_summary_takes_times_over_the_arriving_seeds_and_skips_nan_intervals():
    point = Curves(update=np.array([40, 40, 40]), episodes=np.array([5, 6, 7]),
                   agent_steps=np.array([100, 200, 300]),
                   mean_return=np.array([1.0, np.nan, 3.0]), mean_length=np.array([4.0, 6.0, 8.0]),
                   success_rate=np.array([0.5, 1.0, 0.0]), live_fraction=np.array([1.0, 1.0, 1.0]),
                   greedy_reached=np.array([True, False, True]),
                   greedy_time=np.array([5.0, np.inf, 7.0]))
    scalars = summary(point)
    assert scalars["greedy/reached_fraction"] == 2 / 3
    assert scalars["greedy/median_time"] == 6.0 and scalars["greedy/best_time"] == 5.0
    assert scalars["episodes/mean_return"] == 2.0  # the interval without episodes is left out
    assert scalars["rollout/agent_steps"] == 600.0


def test_summary_of_a_point_where_no_seed_arrives_has_no_time():
    point = Curves(*(np.zeros(2) for _ in range(7)), greedy_reached=np.zeros(2, bool),
                   greedy_time=np.full(2, np.inf))
    assert math.isnan(summary(point)["greedy/median_time"])
