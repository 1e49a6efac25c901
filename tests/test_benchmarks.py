"""The benchmark scripts still run against the current API (they are not imported elsewhere)."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from apnjax import config

BENCHMARKS = Path(__file__).resolve().parent.parent / "benchmarks"


def _script(name: str):
    spec = importlib.util.spec_from_file_location(f"benchmark_{name}", BENCHMARKS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_throughput_measures_a_short_run():
    throughput = _script("throughput")
    # A fixed phase of 10 updates (two curve points), not a time limit: on a loaded machine
    # one chunk can outlast a second, and the measurement then refuses to divide by it
    # (``seconds`` is unused when ``updates`` is given).
    row = throughput.measure("fast", seeds=2, grid=53, critic="256", seconds=1.0, updates=10)
    assert row["live_steps_per_s"] > 0 and row["updates_per_s"] > 0
    assert row["live_fraction"] == 1.0 and np.isfinite(row["compile_s"])
    # The state of 2 seeds: the tables of the 256-unit critic and of the recipe's actor
    # (one hidden layer, FAST_CELL_ACTOR) on 2,809 cells, with two Adam moments for each
    # table (lazy rows), dominate it.
    tables = 2 * 3 * 2809 * (256 + config.FAST_CELL_ACTOR[0]) * 4 / 2**20
    assert tables < row["state_mb"] < 1.2 * tables


def test_throughput_reports_a_state_too_large_to_run_without_running_it():
    throughput = _script("throughput")
    row = throughput.run_row("fast", seeds=20, grid=212, critic="paper", seconds=1.0)
    assert row["skipped"].startswith("state 454")


def test_throughput_reports_a_row_whose_process_was_killed_and_goes_on(monkeypatch):
    throughput = _script("throughput")

    def killed(args, **_):  # what subprocess.run returns for a child killed by SIGKILL
        return throughput.subprocess.CompletedProcess(args, -9, stdout="", stderr="")

    monkeypatch.setattr(throughput.subprocess, "run", killed)
    row = throughput.run_row("fast", seeds=2, grid=53, critic="256", seconds=1.0)
    assert row["skipped"] == "failed: exit status -9" and row["seeds"] == 2


def test_peers_imports_against_the_current_api():
    for name in ("torch", "stable_baselines3", "gymnasium"):
        pytest.importorskip(name)
    peers = _script("peers")
    assert callable(peers.apnjax_train)


def test_integration_accuracy_measures_the_cost_of_a_step():
    import apnjax

    accuracy = _script("integration_accuracy")
    assert accuracy._step_cost(apnjax.preset("linear-I").env, agents=8) > 0
    assert 1 in accuracy.SUBSTEPS and accuracy.REFERENCE_SUBSTEPS >= 64


def test_certified_benchmark_imports_against_the_current_api():
    certified = _script("certified")
    assert set(certified.GRF) | set(certified.ANALYTIC) == set(__import__("apnjax").PRESETS)


def test_paper_screen_imports_against_the_current_api():
    screen = _script("paper_screen")
    assert callable(screen.main)


def test_paper_screen_rates_stage_labels_departures_and_reflies_every_seed():
    import argparse
    import dataclasses

    import apnjax

    screen = _script("paper_screen")
    linear = apnjax.preset("linear-I")
    small = dataclasses.replace(linear, env=dataclasses.replace(
        linear.env, domain=(-0.15, 0.65, -0.15, 0.65), target=(0.5, 0.5), resolution=(8, 8),
        max_steps=12))
    args = argparse.Namespace(rate_factors=[1.0, 30.0], entropies=[0.0], updates=4,
                              curve_every=2, seeds=2, key=0)
    rows = screen.rates(small, screen._reference(small.env), args)
    assert [r["label"] for r in rows] == ["learning rates x1 (the paper's)",
                                         "learning rates x30 (departure)"]
    for row in rows:
        assert len(row["reflown_gaps"]) == 2 and row["episodes"] == 40


def test_paper_recipe_continues_a_stopped_run_and_lengthens_a_finished_one(tmp_path):
    import dataclasses

    import apnjax

    recipe = _script("paper_recipe")
    linear = apnjax.preset("linear-I")
    small = dataclasses.replace(linear, env=dataclasses.replace(
        linear.env, domain=(-0.15, 0.65, -0.15, 0.65), target=(0.5, 0.5), resolution=(8, 8),
        max_steps=12))
    cfg = config.paper(small, n_updates=4, curve_every=2)
    folder = tmp_path / "run"
    whole = recipe.run("linear-I", tmp_path / "whole", seeds=2, cfg=cfg)
    # Stopped after its first curve point (any time limit ends there), then continued.
    first = recipe.run("linear-I", folder, seeds=2, time_limit=1e-9, cfg=cfg)
    assert int(first.state.update[0]) == 2
    continued = recipe.run("linear-I", folder, seeds=2, cfg=cfg)
    np.testing.assert_array_equal(continued.curves.greedy_time, whole.curves.greedy_time)
    longer = recipe.run("linear-I", folder, seeds=2, length=2.0, cfg=cfg)
    assert longer.config.n_updates == 8
    np.testing.assert_array_equal(np.asarray(longer.curves.update)[0], [2, 4, 6, 8])
    assert apnjax.load(tmp_path / "run.apnjax").config.n_updates == 8
    with pytest.raises(ValueError, match="shorter than the 8"):
        recipe.run("linear-I", folder, seeds=2, length=1.0, cfg=cfg)
    figures = recipe.report(longer)
    assert figures["updates"] == 8 and figures["live_steps_per_s"] > 0
    assert figures["greedy"] == longer.config.greedy == "mean"
    assert recipe.report(longer, greedy="mode")["greedy"] == "mode"
    for policy in ("final", "best"):
        assert len(figures[policy]["gaps"]) == 2
        assert figures[policy]["arrive"] == sum(np.isfinite(figures[policy]["gaps"]))
    written = recipe.draw(longer, "linear-I", tmp_path / "figures")
    assert [path.name for path in written] == ["paper_fig3_linear_I.png",
                                               "paper_curves_linear_I.png"]
    for path in written:
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.slow
def test_paper_profile_times_an_update_and_its_optimiser_step():
    profile = _script("paper_profile")
    ms, live = profile.whole_update(seeds=1, updates=1, skip_optimiser=True)
    assert ms > 0 and live > 0
    step = profile.optimiser_step(seeds=1, updates=1, row_updates="lazy", critic_hidden=8)
    assert step.ms > 0 and step.bytes_accessed > 0 and step.epochs == 1
    assert step.table_widths == (250, 8) and 0 < step.distinct_cells <= 53 * 53
    # Each visited row of both tables and its two moments, read and written once an epoch.
    assert profile.adam_bytes(2, step) == 2 * step.distinct_cells * 258 * 4 * 6
    fast = profile.optimiser_step(seeds=1, updates=1, recipe="fast", critic_hidden=8)
    assert fast.epochs == 2 and fast.table_widths == (250, 8)
    assert profile.stream_bandwidth(megabytes=8, repeats=1) > 0
    # Along a run, both ways train may run the optimiser over the seeds.
    for seed_optimiser in ("vmap", "loop"):
        points = list(profile.phases(2, (0, 1), recipe="fast", updates=1, critic_hidden=8,
                                     seed_optimiser=seed_optimiser))
        assert [update for update, _ in points] == [0, 1]
        assert all(s.ms > 0 and 0 < s.distinct_cells <= 53 * 53 for _, s in points)


def test_refinement_levels_keep_the_domain_and_scale_step_cells_and_radius():
    refinement = _script("refinement")
    env = refinement._level_env("shear-II", 2.0, 1, per_time=True)
    assert env.resolution == (19, 43) and env.max_steps == 200 and env.charge_partial_step
    assert float(env.dt) == float(env.target_radius) == 0.05
    assert refinement._level_env("shear-II", 1.0, 2, per_time=False).resolution == (76, 172)


def test_algorithms_gives_a2c_every_setting_it_shares_with_the_fast_recipe():
    from apnjax import agents, config, preset

    algorithms = _script("algorithms")
    fast = config.fast(preset("linear-I"))
    a2c = algorithms.a2c_like(fast)
    assert isinstance(a2c, agents.A2C)
    for name in ("actor_lr", "critic_lr", "final_lr_fraction", "n_envs", "n_steps",
                 "gae_lambda", "max_grad_norm", "critic_hidden", "row_updates"):
        assert getattr(a2c, name) == getattr(fast.algorithm, name)


def test_train_grf_anatomy_calls_a_path_held_only_where_its_heading_balances_the_force():
    import apnjax

    anatomy = _script("train_grf")
    params = apnjax.preset("linear-II").env  # f = (x, 0): at x = 1, heading pi balances it
    at_rest = np.tile([1.0, 2.0], (30, 1))
    west = params.n_headings // 2
    assert anatomy._held(params, at_rest, west)
    assert not anatomy._held(params, at_rest, 0)  # heading east: v0 n + f = (2, 0)
    assert not anatomy._held(params, np.tile([2.0, 2.0], (30, 1)), west)  # f = (2, 0) there
    moving = at_rest + np.linspace(0.0, 0.1, 30)[:, None]
    assert not anatomy._held(params, moving, west)
    assert not anatomy._held(params, at_rest[:10], west)  # too short to tell


def test_peers_goal_judges_a_cell_table_by_the_environments_own_flight():
    """The time-to-goal script flies a learner's argmax table as apnjax flies a cell policy,
    and reads a peer's one-hot images in the Gymnasium adapter's cell order."""
    import apnjax
    from apnjax import optimal
    from apnjax.gym import NavigationEnv

    goal = _script("peers_goal")
    env = apnjax.preset("linear-I").env
    built = optimal.cell_policy(env)
    flown = goal.greedy_flight(env)(np.maximum(built.table, 0))
    assert np.isfinite(flown) and flown == pytest.approx(built.time, rel=1e-3)
    images = goal.identity_images(env)
    adapter = NavigationEnv(env, observation="image")
    for cell in (0, 1, env.resolution[1], env.n_cells - 1):
        np.testing.assert_array_equal(images[cell], adapter._observe(cell))


def test_peers_goal_extrapolates_a_peer_from_its_seeds_and_bounds_the_unfinished():
    goal = _script("peers_goal")
    seeds = [dict(reached=True, seconds=100.0), dict(reached=True, seconds=300.0),
             dict(reached=False, seconds=200.0)]
    # Median of (100, 300, budget 600) is 300: twenty seeds one after another.
    assert goal.extrapolated_seconds(seeds, budget=600.0, count=20) == 6000.0
    assert goal.extrapolated_seconds(seeds[:2], budget=600.0, count=2) == 400.0


def test_best_policy_counts_a_seed_from_its_first_point_within_the_tolerance():
    from apnjax import training

    best_policy = _script("best_policy")
    inf = np.inf
    # Within 2% of 5.0 is <= 5.1; seed 1 is within at point 2 only, seed 2 from point 3 on.
    times = np.array([[5.05, 5.2, 5.3], [5.3, 5.09, 5.2], [inf, 5.3, 5.1]])
    per_seed = np.ones((3, 1))
    curves = training.Curves(
        update=per_seed * [20, 40, 60], episodes=per_seed * 0, agent_steps=per_seed * 0,
        mean_return=per_seed * 0, mean_length=per_seed * 0, success_rate=per_seed * 0,
        live_fraction=per_seed * 0, greedy_reached=np.isfinite(times), greedy_time=times)
    result = training.TrainResult(None, None, curves, None, np.array([7.0, 9.0, 11.0]))
    assert best_policy._all_within(result, 5.0, fraction=1.0) == dict(update=60, seconds=11.0)
    assert best_policy._all_within(result, 5.0, fraction=0.6) == dict(update=40, seconds=9.0)
    assert best_policy._all_within(result, 5.0, fraction=1.0, tolerance=0.01) is None
