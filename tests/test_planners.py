"""Dijkstra / A* with the SI's temporal cost: edge costs, known optima, following, bad input."""

import math

import jax.numpy as jnp
import numpy as np
import pytest

from apnjax import env, fields, presets
from apnjax.baselines import planners

# T* of the linear flow (k = 0.35) from (0, 0) to (5, 5), shared/reference/setups.md.
LINEAR_035_OPTIMUM = 5.2396
LINEAR_BOX = (-0.15, 5.15, -0.15, 5.15)


def test_speed_along_matches_hand_computed_cases():
    f = jnp.array([[0.6, 0.0], [0.5, 0.0], [2.0, 0.0], [0.0, 0.0]])
    e = jnp.array([[0.0, 1.0], [1.0, 0.0], [-1.0, 0.0], [0.6, 0.8]])
    speed, feasible = planners.speed_along(f, e, 1.0)
    # Crossing a 0.6 stream at v0 = 1 leaves sqrt(1 - 0.36) = 0.8; with it 1.5; against a
    # 2.0 stream the particle cannot move; without a field it moves at v0.
    np.testing.assert_allclose(speed, [0.8, 1.5, 0.0, 1.0], rtol=1e-6)
    np.testing.assert_array_equal(feasible, [True, True, False, True])


def test_lattice_edge_cost_uses_the_midpoint_field():
    k, h = 0.5, 0.25
    graph = planners.lattice(fields.linear(k), (0.0, 1.0, 0.0, 1.0), h)
    np.testing.assert_allclose(graph.x, [0.125, 0.375, 0.625, 0.875])
    ny = len(graph.y)
    source, target = 0 * ny + 0, 1 * ny + 1  # node (0.125, 0.125) -> (0.375, 0.375)
    fx = k * 0.25  # the field at the midpoint x = 0.25
    along = fx / math.sqrt(2)
    speed = along + math.sqrt(1.0 - fx**2 + along**2)
    np.testing.assert_allclose(graph.costs[source, target], h * math.sqrt(2) / speed, rtol=1e-6)
    # The horizontal edge from (0.375, y) to (0.125, y) runs against a flow of k * 0.25.
    np.testing.assert_allclose(graph.costs[1 * ny, 0], h / (1.0 - k * 0.25), rtol=1e-6)


@pytest.mark.parametrize("method", planners.METHODS)
def test_zero_flow_cost_is_the_octile_distance(method):
    v0, h = 2.0, 0.1
    result = planners.plan(
        fields.linear(0.0), (-0.05, 1.05, -0.05, 1.05), (0.0, 0.0), (0.5, 0.2), h,
        method=method, v0=v0,
    )
    octile = (2 * math.sqrt(2) + 3) * h  # 2 diagonal and 3 straight moves
    assert result.reachable
    np.testing.assert_allclose(result.planned_time, octile / v0, rtol=1e-6)
    np.testing.assert_allclose(result.path[[0, -1]], [[0.0, 0.0], [0.5, 0.2]], atol=1e-9)


def test_followed_time_in_zero_flow_is_path_length_over_v0():
    v0 = 1.5
    result = planners.dijkstra(
        fields.linear(0.0), (-0.05, 1.05, -0.05, 1.05), (0.0, 0.0), (0.5, 0.2), 0.1, v0=v0
    )
    length = np.linalg.norm(np.diff(result.path, axis=0), axis=-1).sum()
    assert result.arrived
    np.testing.assert_allclose(result.followed_time, length / v0, rtol=1e-5)
    np.testing.assert_allclose(result.followed_path[-1], [0.5, 0.2], atol=1e-5)


@pytest.mark.parametrize("neighbours", planners.STENCILS)
def test_astar_equals_dijkstra(neighbours):
    args = (fields.linear(0.5), LINEAR_BOX, (0.0, 0.0), (5.0, 5.0), 0.1)
    by_dijkstra = planners.dijkstra(*args, neighbours=neighbours)
    by_astar = planners.astar(*args, neighbours=neighbours)
    np.testing.assert_allclose(by_astar.planned_time, by_dijkstra.planned_time, rtol=1e-12)
    np.testing.assert_allclose(by_astar.path, by_dijkstra.path)


def test_astar_heuristic_is_consistent():
    graph = planners.lattice(fields.linear(0.5), LINEAR_BOX, 0.2, neighbours=16)
    positions = graph.positions()
    goal = graph.nearest((5.0, 5.0))
    h = np.linalg.norm(positions - positions[goal], axis=-1) / graph.max_speed
    edges = graph.costs.tocoo()
    assert np.all(edges.data - h[edges.row] + h[edges.col] >= -1e-12)


def test_larger_stencil_never_plans_slower():
    args = (fields.linear(0.35), LINEAR_BOX, (0.0, 0.0), (5.0, 5.0), 0.1)
    eight, sixteen = planners.dijkstra(*args), planners.dijkstra(*args, neighbours=16)
    assert sixteen.planned_time <= eight.planned_time


def test_lattice_path_flown_in_linear_flow_is_not_faster_than_the_optimum():
    result = planners.dijkstra(fields.linear(0.35), LINEAR_BOX, (0.0, 0.0), (5.0, 5.0), 0.1)
    assert result.arrived
    assert result.followed_time >= LINEAR_035_OPTIMUM * (1 - 1e-4)
    # The midpoint cost is a close estimate of the flight along the same polyline.
    np.testing.assert_allclose(result.followed_time, result.planned_time, rtol=2e-3)


def test_unreachable_target_gives_an_infeasible_result():
    upstream = fields.from_callable(lambda r: jnp.array([2.0, 0.0]))
    result = planners.astar(upstream, (0.0, 1.0, 0.0, 1.0), (0.8, 0.5), (0.2, 0.5), 0.1)
    assert not result.reachable and not result.arrived
    assert result.planned_time == math.inf and result.followed_time == math.inf
    assert result.path.shape == (0, 2)


def test_plan_env_flies_to_the_target_ball():
    params = presets.preset("linear-I").env
    result = planners.plan_env(params)
    np.testing.assert_allclose(result.path[0], params.start, atol=1e-6)
    np.testing.assert_allclose(result.path[-1], params.target, atol=1e-6)
    assert result.arrived
    end = result.followed_path[-1]
    np.testing.assert_allclose(np.hypot(*(end - np.asarray(params.target))),
                               params.target_radius, rtol=1e-3)
    graph = planners.lattice(params.field, params.domain, np.asarray(params.cell_size()))
    np.testing.assert_allclose(graph.positions(), env.cell_centers(params), atol=1e-5)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"method": "bfs"}, "method"),
        ({"neighbours": 6}, "neighbours"),
        ({"spacing": 0.0}, "spacing"),
        ({"target": (9.0, 0.5)}, "target"),
        ({"start": (0.5, -1.0)}, "start"),
        ({"field": fields.from_callable(lambda r: jnp.array([jnp.nan, 0.0]))}, "field"),
        ({"v0": -1.0}, "v0"),
        ({"target_radius": -0.1}, "target_radius"),
        ({"domain": (0.0, 0.0, 0.0, 1.0)}, "domain"),
    ],
)
def test_bad_input_raises_naming_the_parameter(change, message):
    arguments = {
        "field": fields.linear(0.0), "domain": (0.0, 1.0, 0.0, 1.0), "start": (0.2, 0.2),
        "target": (0.8, 0.8), "spacing": 0.1,
    } | change
    with pytest.raises(ValueError, match=message):
        planners.plan(**arguments)
