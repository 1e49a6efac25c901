"""The paper's figures: what each draws (paths, optimum, maps) and how bad inputs fail."""

import matplotlib

matplotlib.use("Agg")

import dataclasses  # noqa: E402
import functools  # noqa: E402
import math  # noqa: E402
import pickle  # noqa: E402

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from apnjax import analysis, fields, figures, optimal, plot, preset, storage  # noqa: E402
from apnjax import env as environment  # noqa: E402
from apnjax.baselines import planners, qlearning  # noqa: E402
from apnjax.optimal.reference import Reference, optimal_reference  # noqa: E402
from apnjax.reproduce import Settings, training_config  # noqa: E402
from apnjax.training import train  # noqa: E402

# Two updates of the paper's A2C (the mode that compiles fastest): the figures need results
# of the right shapes, not good ones. reproduce's tests train with the same settings, so one
# pytest session compiles each preset's program once.
TINY = Settings(recipe="paper", seeds=3, n_updates=2, hj_grids=(21,), qlearning_steps=2000,
                qlearning_seeds=2)


def snapped_optimal_policy(env_params, axis=None):
    """A cell policy from the exact optimum: each cell takes the optimal heading, rounded to
    the env's headings, of the path point nearest its centre (``axis=None``) or nearest in x
    (``axis=0``). Both arrive near T* in linear-II and shear-II; only the latter in linear-I."""
    solution = optimal.exact(env_params.field, env_params.start, env_params.target,
                             radius=float(env_params.target_radius))
    centers = np.asarray(environment.cell_centers(env_params))
    offsets = centers[:, None] - solution.path[None]
    distance = np.linalg.norm(offsets, axis=-1) if axis is None else np.abs(offsets[..., axis])
    headings = solution.headings[np.argmin(distance, axis=1)]
    n = env_params.n_headings
    table = jnp.asarray(np.round(headings / (2 * np.pi) * n) % n, dtype=jnp.int32)
    return lambda key, obs: table[obs]


def leaving_policy(key, obs):
    """Heading pi: straight out of the domain's left side (never arrives)."""
    return jnp.int32(30)


def with_greedy(result, policies):
    """The result with its greedy trajectories replaced by rollouts of ``policies``, one per
    seed, so that tests control which seeds arrive and when."""
    env_params = result.config.env
    rollouts = [environment.rollout(jax.random.key(0), env_params, p) for p in policies]
    return result._replace(greedy=jax.tree.map(lambda *xs: jnp.stack(xs), *rollouts))


@functools.cache  # the runs below and test_reproduce's: trained once per process
def tiny_result(name, arriving=False):
    """A few-update training result of preset ``name``; with ``arriving``, its greedy paths
    are those of the two snapped optima (axis 0, then 2-D nearest) and one that leaves."""
    result = train(training_config(name, TINY), seeds=TINY.seeds, key=0, progress=False)
    if arriving:
        env_params = result.config.env
        result = with_greedy(result, [snapped_optimal_policy(env_params, axis=0),
                                      snapped_optimal_policy(env_params), leaving_policy])
    return result


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """A runs directory with linear-I and linear-II (one compiled training program)."""
    runs_dir = tmp_path_factory.mktemp("runs")
    for name in ("linear-I", "linear-II"):
        storage.save_result(tiny_result(name, arriving=True), runs_dir, name)
    return runs_dir


@pytest.fixture(scope="module")
def more_runs(runs):
    """``runs`` plus shear-II, grf2-I and grf2-II (two more programs to compile)."""
    storage.save_result(tiny_result("shear-II", arriving=True), runs, "shear-II")
    for name in ("grf2-I", "grf2-II"):
        storage.save_result(tiny_result(name), runs, name)
    return runs


def _main_axes(figure):
    return [ax for ax in figure.axes if ax.get_images()]


def _lines(ax, style):
    """Lines (not markers) drawn with ``style``."""
    return [line for line in ax.get_lines()
            if line.get_linestyle() == style and line.get_marker() in ("None", None, "")]


def test_fig3a_draws_policy_map_best_path_and_dashed_exact_optimum(runs):
    result = storage.load_result(runs, "linear-I")
    env_params = result.config.env
    figure = figures.fig3a(runs)
    (ax,) = _main_axes(figure)
    reference = optimal.exact(env_params.field, env_params.start, env_params.target,
                              radius=float(env_params.target_radius))
    (dashed,) = _lines(ax, "--")
    np.testing.assert_allclose(dashed.get_xydata(), reference.path)
    seed = int(np.argmin(np.asarray(result.arrival_time)))
    assert math.isfinite(float(result.arrival_time[seed]))
    (learned,) = _lines(ax, "-")
    length = int(result.greedy.length[seed])
    np.testing.assert_allclose(learned.get_xydata(), result.greedy.positions[seed, : length + 1])
    assert f"T = {float(result.arrival_time[seed]):.3f}" in learned.get_label()
    # The background is the best seed's greedy heading in every cell, cells as in apnjax.env.
    image = ax.get_images()[0].get_array()
    np.testing.assert_allclose(image.T, np.mod(analysis.policy_headings(result, seed), 2 * np.pi))
    # The same panel from the result itself (no runs directory), its reference computed.
    direct = figures.policy_figure(result, "linear-I")
    (direct_ax,) = _main_axes(direct)
    for style in ("-", "--"):
        for drawn, again in zip(_lines(ax, style), _lines(direct_ax, style), strict=True):
            np.testing.assert_allclose(again.get_xydata(), drawn.get_xydata(), atol=1e-9)
    np.testing.assert_array_equal(direct_ax.get_images()[0].get_array(), image)
    plt.close(figure)
    plt.close(direct)


def test_policy_and_value_maps_are_the_networks_on_every_cell(runs):
    result = storage.load_result(runs, "linear-I")
    cfg = result.config
    from apnjax.agents import networks, policy_head

    actor, critic = networks.make_networks(cfg.env, cfg.algorithm.actor_hidden, cfg.critic_width)
    seed = 1
    cell = 7 * cfg.env.resolution[1] + 3  # cell (i_x, i_y) = (7, 3)
    params = jax.tree.map(lambda leaf: leaf[seed], result.state.actor.params)
    action = int(policy_head.greedy(actor.apply(params, jnp.int32(cell)), cfg.env, cfg.greedy))
    headings = analysis.policy_headings(result, seed)
    assert headings.shape == cfg.env.resolution
    assert headings[7, 3] == pytest.approx(2 * np.pi * action / cfg.env.n_headings)
    critic_params = jax.tree.map(lambda leaf: leaf[seed], result.state.critic.params)
    values = analysis.critic_values(result, seed)
    assert values[7, 3] == pytest.approx(float(critic.apply(critic_params, jnp.int32(cell))),
                                         rel=1e-5)


@pytest.mark.slow
def test_fig3e_draws_both_grf_presets_over_the_potential_with_the_given_reference(more_runs):
    runs = more_runs
    path = np.array([[2.0, 2.0], [5.0, 4.0], [8.0, 7.9]])
    given = Reference("certified", 9.5, path, True, 9.5, ((0.04, 9.6),), "given")
    references = {"grf2-I": given, "grf2-II": given._replace(path=path[::-1])}
    figure = figures.fig3e(runs, references=references)
    axes = _main_axes(figure)
    assert [ax.get_title() for ax in axes] == ["grf2-I", "grf2-II"]
    for ax, name in zip(axes, ("grf2-I", "grf2-II"), strict=True):
        result = storage.load_result(runs, name)
        (dashed,) = _lines(ax, "--")
        np.testing.assert_allclose(dashed.get_xydata(), references[name].path)
        (learned,) = _lines(ax, "-")
        seed = analysis.best_seed(result)
        np.testing.assert_allclose(learned.get_xydata()[0], result.config.env.start)
        assert len(learned.get_xydata()) == int(result.greedy.length[seed]) + 1
        # The background is the potential U sampled over the domain.
        env_params = result.config.env
        _, _, potential = plot.field_background(env_params.field, env_params.domain,
                                                quantity="potential")
        np.testing.assert_allclose(ax.get_images()[0].get_array(), potential)
    plt.close(figure)


@pytest.mark.slow
def test_fig_e1_draws_every_reaching_seed_their_average_and_a_degenerate_pair(more_runs):
    runs = more_runs
    figure = figures.figE1(runs)
    axes = _main_axes(figure)
    assert len(axes) == 2
    for ax, name in zip(axes, ("linear-II", "shear-II"), strict=True):
        result = storage.load_result(runs, name)
        reached = np.asarray(result.reached)
        assert reached.sum() >= 1  # the snapped optimum arrives
        shown = int(reached.sum())
        solid = _lines(ax, "-")
        average = [line for line in solid if line.get_label().startswith("average")]
        assert len(average) == 1 and average[0].get_label() == f"average of {shown}"
        assert len(solid) == shown + 1
        pair = analysis.degenerate_pair(result)
        coloured = [line for line in solid if line.get_color() != "0.6" and line not in average]
        assert len(coloured) == len(pair)
        env_params = result.config.env
        reference = optimal.exact(env_params.field, env_params.start, env_params.target,
                                  radius=float(env_params.target_radius))
        (dashed,) = _lines(ax, "--")
        np.testing.assert_allclose(dashed.get_xydata(), reference.path)
        image = ax.get_images()[0].get_array()
        seed = pair[0] if pair else analysis.best_seed(result)
        np.testing.assert_allclose(image.T, analysis.critic_values(result, seed), rtol=1e-6)
    plt.close(figure)


def test_degenerate_pair_picks_equal_step_counts_that_differ_most():
    line = np.stack([np.linspace(0, 1, 5), np.zeros(5)], -1)

    class Greedy:
        positions = np.stack([line, line + [0, 0.1], line + [0, 0.5], line + [0, 0.9]])
        length = np.array([4, 4, 4, 3])

    class Result:
        greedy = Greedy
        reached = np.array([True, True, True, True])

    assert analysis.degenerate_pair(Result) == (0, 2)  # seed 3 has another step count
    Result.reached = np.array([True, False, False, True])
    assert analysis.degenerate_pair(Result) == ()


def test_fig_d1_planner_paths_and_qlearning_seed_paths():
    figure = figures.figD1(qlearning_steps=2000, qlearning_seeds=3)
    axes = _main_axes(figure)
    assert len(axes) == 3
    base = preset("linear-I").env
    for ax, k in zip(axes[:2], figures.PLANNER_STRENGTHS, strict=True):
        env_params = dataclasses.replace(base, field=fields.linear(k))
        dijkstra = planners.plan_env(env_params, method="dijkstra")
        (solid,) = _lines(ax, "-")
        np.testing.assert_allclose(solid.get_xydata(), dijkstra.path)
        assert f"flown T = {dijkstra.followed_time:.3f}" in solid.get_label()
        (dotted,) = _lines(ax, ":")
        assert dotted.get_label().startswith("A*")
        (dashed,) = _lines(ax, "--")
        reference = optimal.exact(fields.linear(k), base.start, base.target,
                                  radius=float(base.target_radius))
        np.testing.assert_allclose(dashed.get_xydata(), reference.path)
        # Planner paths are never faster than the optimum when flown.
        assert dijkstra.followed_time >= reference.time
    si_env = qlearning.si_shear_env()
    assert len(_lines(axes[2], "-")) == 3  # one per Q-learning seed
    (dashed,) = _lines(axes[2], "--")
    np.testing.assert_allclose(dashed.get_xydata()[-1], si_env.target, atol=1.01 * si_env.dt)
    plt.close(figure)


def test_optimal_reference_exact_for_flows_and_certified_for_other_fields():
    linear = preset("linear-I").env
    reference = optimal_reference(linear)
    assert reference.method == "exact" and reference.certified
    assert reference.time == pytest.approx(
        optimal.exact(linear.field, linear.start, linear.target, radius=0.1).time)
    # A field without a closed form goes to the certified (flown) optimum of several methods.
    still = dataclasses.replace(linear, field=fields.from_callable(jnp.zeros_like))
    reference = optimal_reference(still, hj_grids=(21, 31))
    assert reference.method == "certified" and reference.certified and reference.converged
    assert reference.time == reference.flown_time
    assert len(reference.grids) >= 2 and "graph by lattice spacing" in reference.note
    # Without a field the optimum is the straight line to the ball at v0.
    straight = math.dist(linear.start, linear.target) - float(linear.target_radius)
    assert straight <= reference.time <= straight * 1.001


def test_write_figure_writes_png_and_pdf_atomically(tmp_path):
    figure, ax = plt.subplots()
    ax.plot([0, 1], [0, 1])
    paths = figures.write_figure(figure, tmp_path / "out" / "demo")
    assert [p.name for p in paths] == ["demo.png", "demo.pdf"]
    assert paths[0].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert paths[1].read_bytes()[:5] == b"%PDF-"
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["demo.pdf", "demo.png"]
    plt.close(figure)
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    with pytest.raises(ValueError, match="cannot write"):
        figures.write_figure(figure, blocker / "demo")


def test_missing_corrupt_and_foreign_results_name_the_path(tmp_path, runs):
    with pytest.raises(ValueError, match=r"no training result for linear-I at .*result\.apnjax"):
        figures.fig3a(tmp_path)
    corrupt = storage.result_path(tmp_path, "linear-I")
    corrupt.parent.mkdir(parents=True)
    corrupt.write_bytes(b"PK\x03\x04 this is not a zip")
    with pytest.raises(ValueError, match=str(corrupt)):
        figures.fig3a(tmp_path)
    corrupt.write_bytes(pickle.dumps({"something": "else"}))
    with pytest.raises(ValueError, match=str(corrupt)):
        storage.load_result(tmp_path, "linear-I")
    # A good result round-trips.
    loaded = storage.load_result(runs, "linear-I")
    assert isinstance(loaded, type(storage.load(storage.result_path(runs, "linear-I"))))


def test_unknown_names_are_rejected(runs):
    with pytest.raises(ValueError, match="unknown figure 'fig9'"):
        figures.figure("fig9", runs)
    with pytest.raises(ValueError, match="unknown preset 'linear-III'"):
        storage.result_path(runs, "linear-III")
    with pytest.raises(ValueError, match="hj_grids"):
        optimal_reference(preset("grf2-I").env, hj_grids=())
