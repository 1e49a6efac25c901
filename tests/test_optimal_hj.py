"""The Hamilton-Jacobi ground truth against exact optima, closed forms and itself."""

import math

import jax.numpy as jnp
import numpy as np
import pytest

from apnjax import fields
from apnjax.optimal import exact, hj

LINEAR_BOX = (-0.15, 5.15, -0.15, 5.15)
SHEAR_BOX = (-0.475, 0.475, -1.075, 1.075)
RADIUS = 0.1
CASES = [
    (fields.linear(0.6), LINEAR_BOX, (0.0, 0.0), (5.0, 5.0)),
    (fields.linear(1.0), LINEAR_BOX, (0.0, 0.0), (5.0, 5.0)),  # |f| up to 5 v0: no Randers metric
    (fields.shear(-0.5), SHEAR_BOX, (0.0, -1.0), (0.0, 1.0)),
    (fields.shear(-0.8), SHEAR_BOX, (0.0, -1.0), (0.0, 1.0)),
]
CASE_IDS = ["linear-0.6", "linear-1.0", "shear-0.5", "shear-0.8"]
COARSE = 81  # about 3 s a case on 2 cores; times within about 0.6% of T*


@pytest.fixture(scope="module")
def coarse_solutions():
    return {
        name: (
            hj(field, box, start, target, radius=RADIUS, grid=COARSE),
            exact(field, start, target, radius=RADIUS).time,
        )
        for name, (field, box, start, target) in zip(CASE_IDS, CASES, strict=True)
    }


@pytest.mark.parametrize("name", CASE_IDS)
def test_coarse_grid_is_close_to_the_exact_optimum(coarse_solutions, name):
    solution, optimum = coarse_solutions[name]
    assert solution.reachable
    assert solution.time == pytest.approx(optimum, rel=1e-2)
    # The certificate is a real path flown in the true field: it cannot beat the optimum.
    assert solution.flown_time >= optimum * (1 - 1e-4)
    assert solution.flown_time <= optimum * (1 + 5e-3)
    assert np.linalg.norm(solution.path[-1] - CASES[CASE_IDS.index(name)][3]) == pytest.approx(
        RADIUS, abs=1e-4
    )


@pytest.mark.parametrize("name", CASE_IDS)
def test_arrival_map_is_consistent(coarse_solutions, name):
    solution, _ = coarse_solutions[name]
    field, box, start, target = CASES[CASE_IDS.index(name)]
    x, y = np.meshgrid(solution.x, solution.y, indexing="ij")
    inside = np.hypot(x - target[0], y - target[1]) <= RADIUS
    assert solution.arrival_times.shape == (COARSE, COARSE)
    assert np.all(solution.arrival_times[inside] == 0)
    assert np.all(solution.arrival_times[~inside] > 0)
    # Nodes around the start were reached about when the start was.
    i = np.searchsorted(solution.x, start[0])
    j = np.searchsorted(solution.y, start[1])
    around = solution.arrival_times[i - 1 : i + 1, j - 1 : j + 1]
    assert np.all(np.isfinite(around))
    assert solution.time == pytest.approx(np.mean(around), rel=0.05)


@pytest.mark.slow
@pytest.mark.parametrize(("field", "box", "start", "target"), CASES, ids=CASE_IDS)
def test_default_grid_is_within_two_per_mille_of_the_exact_optimum(field, box, start, target):
    optimum = exact(field, start, target, radius=RADIUS).time
    solution = hj(field, box, start, target, radius=RADIUS)
    assert abs(solution.time - optimum) <= 2e-3 * optimum
    assert optimum * (1 - 1e-4) <= solution.flown_time <= optimum * (1 + 2e-3)


def _uniform_flow_time(flow, start, target, radius, v0):
    """First entry into the ball under a uniform flow: |d - w T| = radius + v0 T."""
    d = np.subtract(target, start)
    w = np.asarray(flow)
    roots = np.roots([w @ w - v0**2, -2 * (d @ w + radius * v0), d @ d - radius**2])
    return min(r.real for r in roots if abs(r.imag) < 1e-12 and r.real > 0)


def _uniform(r, flow):
    return flow + 0.0 * r


def test_callable_field_matches_the_uniform_flow_closed_form():
    flow = (0.4, -0.3)
    field = fields.from_callable(_uniform, jnp.asarray(flow))
    start, target, radius = (0.5, 2.5), (3.5, 1.0), 0.2
    solution = hj(field, (0.0, 4.0, 0.0, 4.0), start, target, radius=radius, grid=COARSE)
    expected = _uniform_flow_time(flow, start, target, radius, 1.0)
    assert solution.time == pytest.approx(expected, rel=2e-3)
    assert solution.flown_time == pytest.approx(expected, rel=2e-3)


def test_v0_sets_the_speed():
    flow = (0.8, 0.0)
    field = fields.from_callable(_uniform, jnp.asarray(flow))
    start, target, radius = (0.5, 2.0), (3.0, 3.0), 0.2
    solution = hj(field, (0.0, 4.0, 0.0, 4.0), start, target, radius=radius, grid=COARSE, v0=2.0)
    expected = _uniform_flow_time(flow, start, target, radius, 2.0)
    assert solution.time == pytest.approx(expected, rel=2e-3)


@pytest.mark.parametrize(
    ("name", "nodes", "tolerance"),
    [
        # Bilinear interpolation of a linear flow is exact: the same problem up to rounding.
        ("linear-0.6", (53, 53), 1e-4),
        # Of a quadratic flow it errs by k h^2 / 4 ~ 1e-4.
        ("shear-0.8", (39, 87), 1e-3),
    ],
)
def test_from_grid_field_matches_the_analytic_field_it_samples(
    coarse_solutions, name, nodes, tolerance
):
    field, box, start, target = CASES[CASE_IDS.index(name)]
    x = np.linspace(box[0], box[1], nodes[0])
    y = np.linspace(box[2], box[3], nodes[1])
    sampled = np.asarray(field(jnp.asarray(np.stack(np.meshgrid(x, y, indexing="ij"), -1))))
    gridded = fields.from_grid(sampled[..., 0], sampled[..., 1], x, y)
    solution = hj(gridded, box, start, target, radius=RADIUS, grid=COARSE)
    analytic = coarse_solutions[name][0]
    assert solution.time == pytest.approx(analytic.time, rel=tolerance)
    reached = np.isfinite(analytic.arrival_times)
    np.testing.assert_array_equal(np.isfinite(solution.arrival_times), reached)
    np.testing.assert_allclose(
        solution.arrival_times[reached],
        analytic.arrival_times[reached],
        rtol=5 * tolerance,
        atol=1e-3,
    )


def test_gaussian_random_force_is_solved_and_certified():
    # A periodic GridField of -k grad U (smooth, alpha = 4); no exact optimum exists, but
    # the flown certificate must arrive close to the grid's time.
    field = fields.grf(4.0, 1.5, seed=0, n=100)
    solution = hj(field, (0.0, 10.0, 0.0, 10.0), (2.0, 2.0), (8.0, 8.0), radius=0.2, grid=COARSE)
    assert solution.reachable
    assert solution.flown_time == pytest.approx(solution.time, rel=0.05)


def test_unreachable_start_is_reported():
    # k x = 1.5 v0 at the start: the flow outruns the particle, the target lies upstream.
    field, start, target = fields.linear(0.5), (3.0, 0.0), (1.0, 2.0)
    assert not exact(field, start, target, radius=0.2).reachable
    solution = hj(
        field, (0.0, 5.0, -1.0, 3.0), start, target, radius=0.2, grid=COARSE, max_time=10.0
    )
    assert not solution.reachable
    assert solution.time == math.inf and solution.flown_time == math.inf
    assert solution.path.shape == (0, 2)


def test_start_inside_the_ball_takes_no_time():
    solution = hj(
        fields.linear(0.6), LINEAR_BOX, (4.95, 5.0), (5.0, 5.0), radius=RADIUS, grid=COARSE
    )
    assert solution.time == 0.0 and solution.flown_time == 0.0


@pytest.mark.parametrize(
    ("kwargs", "error", "match"),
    [
        ({"start": (6.0, 0.0)}, ValueError, "start"),
        ({"target": (1.0, math.nan)}, ValueError, "target"),
        ({"radius": 0.0}, ValueError, "radius"),
        ({"v0": -1.0}, ValueError, "v0"),
        ({"grid": 4}, ValueError, "grid"),
        ({"grid": (81, 81, 81)}, ValueError, "grid"),
        ({"grid": 80.5}, TypeError, "grid"),
        ({"accuracy": "ultra"}, ValueError, "accuracy"),
        ({"max_time": 0.0}, ValueError, "max_time"),
        ({"flight_step": -0.1}, ValueError, "flight_step"),
        ({"domain": (0.0, -1.0, 0.0, 1.0)}, ValueError, "domain"),
        ({"domain": (0.0, 1.0, 0.0)}, ValueError, "domain"),
        (
            {"field": fields.from_callable(lambda r: jnp.where(r[0] > 2.0, jnp.nan, 0.0) * r)},
            ValueError,
            "field",
        ),
    ],
)
def test_bad_input_names_the_parameter(kwargs, error, match):
    arguments = {
        "field": fields.linear(0.6),
        "domain": LINEAR_BOX,
        "start": (0.0, 0.0),
        "target": (5.0, 5.0),
        "radius": RADIUS,
        "grid": COARSE,
    }
    arguments.update(kwargs)
    with pytest.raises(error, match=match):
        hj(**arguments)
