"""Exact Zermelo solutions: references, invariants, a second method, bad input."""

import math
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.optimize import minimize

from apnjax import dynamics, fields
from apnjax.optimal import exact, hj

# setups.md: point targets (T*, initial heading in degrees) and ball targets (radius 0.1,
# direct transcription, 4 decimals).
REFERENCES = [
    (fields.linear(0.6), (0.0, 0.0), (5.0, 5.0), 5.036080, 73.33, 4.9405),
    (fields.linear(1.0), (0.0, 0.0), (5.0, 5.0), 5.001133, 86.15, 4.9014),
    (fields.shear(-0.5), (0.0, -1.0), (0.0, 1.0), 2.120941, 68.13, 2.0193),
    (fields.shear(-0.8), (0.0, -1.0), (0.0, 1.0), 2.353221, 45.87, 2.2492),
]
REFERENCE_IDS = ["linear-0.6", "linear-1.0", "shear-0.5", "shear-0.8"]

# Starts and targets away from the references, incl. k < 0, downward paths and a target at
# the start's height (horizontal extremal for the linear flow, returning ones for the shear).
GENERAL = [
    (fields.linear(0.6), (1.0, -1.0), (3.0, 4.0)),
    (fields.linear(-0.5), (1.0, 0.0), (-0.5, 2.0)),
    (fields.linear(1.0), (0.5, 2.0), (4.0, 1.0)),
    (fields.linear(0.6), (0.0, 1.0), (3.0, 1.0)),
    (fields.shear(-0.8), (0.3, -0.5), (-0.4, 0.8)),
    (fields.shear(0.6), (-0.2, 0.4), (1.0, -0.7)),
    (fields.shear(-0.5), (0.0, 0.5), (-1.0, 0.5)),
    (fields.shear(-1.5), (0.0, -1.2), (0.5, 1.3)),
]
REFERENCES_AND_GENERAL = [case[:3] for case in REFERENCES] + GENERAL


def conserved(field, path, headings, v0=1.0):
    """Zermelo's first integral along a path."""
    x, y = path[:, 0], path[:, 1]
    if isinstance(field, fields.LinearFlow):
        return np.sin(headings) / (v0 + field.k * x * np.cos(headings))
    return v0 / np.cos(headings) + field.k * (1 - y**2)


@pytest.mark.parametrize(
    ("field", "start", "target", "time", "heading", "_"), REFERENCES, ids=REFERENCE_IDS
)
def test_point_targets_match_references(field, start, target, time, heading, _):
    solution = exact(field, start, target)
    assert solution.reachable
    assert solution.time == pytest.approx(time, rel=1e-5)
    assert math.degrees(solution.initial_heading) == pytest.approx(heading, abs=0.01)


@pytest.mark.parametrize(
    ("field", "start", "target", "_", "__", "ball_time"), REFERENCES, ids=REFERENCE_IDS
)
def test_ball_targets_match_references_and_enter_towards_the_centre(
    field, start, target, _, __, ball_time
):
    radius = 0.1
    solution = exact(field, start, target, radius=radius)
    # The reference is an upper bound rounded to 4 decimals.
    assert solution.time == pytest.approx(ball_time, abs=1e-4)
    end = solution.path[-1]
    assert np.linalg.norm(end - np.asarray(target)) == pytest.approx(radius, abs=1e-9)
    # Transversality: the optimal heading at first entry points at the ball's centre.
    towards_centre = math.atan2(target[1] - end[1], target[0] - end[0])
    assert math.remainder(solution.headings[-1] - towards_centre, 2 * math.pi) == pytest.approx(
        0.0, abs=1e-3
    )
    assert solution.time < exact(field, start, target).time


@pytest.mark.parametrize(("k", "excursion"), [(-0.5, 0.076), (-0.8, 0.160)])
def test_shear_optimum_is_a_point_symmetric_s(k, excursion):
    solution = exact(fields.shear(k), (0.0, -1.0), (0.0, 1.0), samples=2001)
    x = solution.path[:, 0]
    assert x.max() == pytest.approx(excursion, abs=1e-3)
    assert x.min() == pytest.approx(-excursion, abs=1e-3)
    # Point symmetry about the origin: r(T - t) = -r(t).
    np.testing.assert_allclose(solution.path[::-1], -solution.path, atol=1e-8)


@pytest.mark.parametrize(("field", "start", "target"), REFERENCES_AND_GENERAL)
def test_path_keeps_zermelo_invariant_and_exact_endpoints(field, start, target):
    solution = exact(field, start, target, samples=301)
    assert solution.path.shape == (301, 2)
    np.testing.assert_array_equal(solution.path[0], start)
    np.testing.assert_array_equal(solution.path[-1], target)
    assert solution.times[0] == 0.0 and solution.times[-1] == solution.time
    invariant = conserved(field, solution.path, solution.headings)
    np.testing.assert_allclose(invariant, invariant[0], rtol=1e-8, atol=1e-10)
    assert solution.headings[0] == solution.initial_heading


@pytest.mark.parametrize(("field", "start", "target"), REFERENCES_AND_GENERAL)
def test_flying_the_heading_law_with_rk4_arrives_at_the_target(field, start, target):
    steps = 2000
    solution = exact(field, start, target, samples=2 * steps + 1)
    midpoint_headings = jnp.asarray(solution.headings[1::2])
    h = solution.time / steps

    def one_step(r, psi):
        return dynamics.rk4_step(field, r, dynamics.heading(psi), 1.0, h), None

    with jax.enable_x64(True):
        end, _ = jax.lax.scan(one_step, jnp.asarray(start, jnp.float64), midpoint_headings)
    np.testing.assert_allclose(np.asarray(end), target, atol=1e-5)


SEGMENTS, SUBSTEPS = 40, 4


def _miss(field, start, target, variables):
    """Where piecewise-constant headings psis over a total time end up, minus the target."""
    psis, total = variables[:-1], variables[-1]
    h = total / (SEGMENTS * SUBSTEPS)

    def segment(r, psi):
        direction = dynamics.heading(psi)
        for _ in range(SUBSTEPS):
            r = dynamics.rk4_step(field, r, direction, 1.0, h)
        return r, None

    end, _ = jax.lax.scan(segment, start, psis)
    return end - target


_miss_jit = jax.jit(_miss)
_miss_jacobian = jax.jit(jax.jacfwd(_miss, argnums=3))


def _transcribed_time(field, start, target):
    """Direct transcription: the fastest path with piecewise-constant headings (SLSQP).

    An upper bound on T*: every such path is feasible. Starts from the straight heading
    at the target and the straight-line time.
    """
    with jax.enable_x64(True):
        ends = (jnp.asarray(start, jnp.float64), jnp.asarray(target, jnp.float64))
        offset = np.subtract(target, start)
        guess = np.concatenate(
            [np.full(SEGMENTS, math.atan2(offset[1], offset[0])), [np.linalg.norm(offset)]]
        )
        cost_gradient = np.eye(SEGMENTS + 1)[-1]
        result = minimize(
            lambda z: z[-1],
            guess,
            jac=lambda z: cost_gradient,
            method="SLSQP",
            bounds=[(None, None)] * SEGMENTS + [(1e-3, None)],
            constraints=[
                {
                    "type": "eq",
                    "fun": lambda z: np.asarray(_miss_jit(field, *ends, z)),
                    "jac": lambda z: np.asarray(_miss_jacobian(field, *ends, z)),
                }
            ],
            options={"maxiter": 500, "ftol": 1e-12},
        )
        # SLSQP may stop on a line-search exit; what counts is a feasible end point.
        assert np.max(np.abs(np.asarray(_miss_jit(field, *ends, result.x)))) < 1e-7, result.message
        return float(result.x[-1])


@pytest.mark.parametrize(("field", "start", "target"), GENERAL)
def test_general_starts_agree_with_direct_transcription(field, start, target):
    optimum = exact(field, start, target).time
    transcribed = _transcribed_time(field, start, target)
    assert transcribed >= optimum * (1 - 1e-7)  # nothing beats the optimum (to feasibility)
    assert transcribed <= optimum * (1 + 5e-4)  # 40 constant headings come close to it


@pytest.mark.parametrize(("field", "start", "target"), GENERAL[:4])
def test_ball_time_is_the_fastest_point_target_on_its_boundary(field, start, target):
    radius = 0.2
    ball = exact(field, start, target, radius=radius).time
    angles = np.linspace(0.0, 2 * math.pi, 90, endpoint=False)
    boundary = [
        exact(field, start, np.add(target, radius * np.array([math.cos(a), math.sin(a)]))).time
        for a in angles
    ]
    assert ball <= min(boundary) * (1 + 1e-9)
    assert ball >= min(boundary) * (1 - 1e-3)  # 4 degree spacing on the boundary


def test_no_flow_is_the_straight_line():
    solution = exact(fields.linear(0.0), (1.0, 2.0), (4.0, 6.0), v0=2.0)
    assert solution.time == pytest.approx(2.5)
    ball = exact(fields.shear(0.0), (1.0, 2.0), (4.0, 6.0), v0=2.0, radius=0.5)
    assert ball.time == pytest.approx(2.25)
    assert np.linalg.norm(ball.path[-1] - (4.0, 6.0)) == pytest.approx(0.5)


def test_speed_scales_time():
    # With f and v0 both scaled by c, the path is the same and the time divides by c.
    slow = exact(fields.linear(0.6), (0.0, 0.0), (5.0, 5.0))
    fast = exact(fields.linear(1.2), (0.0, 0.0), (5.0, 5.0), v0=2.0)
    assert fast.time == pytest.approx(slow.time / 2, rel=1e-9)
    np.testing.assert_allclose(fast.path, slow.path, atol=1e-8)


def test_start_inside_the_ball_takes_no_time():
    solution = exact(fields.linear(0.6), (1.0, 1.0), (1.05, 1.0), radius=0.1)
    assert solution.reachable and solution.time == 0.0
    np.testing.assert_array_equal(solution.path, [[1.0, 1.0]])


@pytest.mark.parametrize(
    ("field", "start", "target"),
    [
        # k x0 = 1.5 > v0: the flow outruns the particle, nothing upstream can be reached.
        (fields.linear(0.5), (3.0, 0.0), (1.0, 2.0)),
        (fields.linear(0.5), (3.0, 0.0), (1.0, 0.0)),
        # k < 0 confines the particle to |x| < v0 / |k| = 2.
        (fields.linear(-0.5), (0.0, 0.0), (3.0, 1.0)),
    ],
)
@pytest.mark.parametrize("radius", [0.0, 0.1])
def test_unreachable_target_is_reported_not_raised(field, start, target, radius):
    solution = exact(field, start, target, radius=radius)
    assert not solution.reachable
    assert solution.time == math.inf
    assert solution.path.shape == (0, 2)


def test_ball_reachable_when_its_centre_is_not():
    # Centre beyond x = v0 / |k| = 2, but the ball reaches inside.
    field = fields.linear(-0.5)
    assert not exact(field, (0.0, 0.0), (2.05, 1.0)).reachable
    ball = exact(field, (0.0, 0.0), (2.05, 1.0), radius=0.1)
    assert ball.reachable and math.isfinite(ball.time)
    assert ball.path[-1, 0] < 2.0


def test_non_analytic_field_points_to_hj():
    x = y = np.linspace(0.0, 1.0, 5)
    grid = fields.from_grid(np.zeros((5, 5)), np.zeros((5, 5)), x, y)
    with pytest.raises(TypeError, match="hj"):
        exact(grid, (0.1, 0.1), (0.9, 0.9))
    with pytest.raises(TypeError, match="hj"):
        exact(fields.from_callable(lambda r: r), (0.1, 0.1), (0.9, 0.9))


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"start": (math.nan, 0.0)}, "start"),
        ({"target": (0.0, math.inf)}, "target"),
        ({"target": (0.0, 1.0, 2.0)}, "target"),
        ({"v0": 0.0}, "v0"),
        ({"v0": math.nan}, "v0"),
        ({"radius": -0.1}, "radius"),
        ({"radius": math.nan}, "radius"),
        ({"field": fields.LinearFlow(k=math.nan)}, "k"),
        ({"field": fields.LinearFlow(k=np.ones(3))}, "k"),
    ],
)
def test_bad_input_names_the_parameter(kwargs, match):
    arguments = {"field": fields.linear(0.6), "start": (0.0, 0.0), "target": (5.0, 5.0)}
    arguments.update(kwargs)
    with pytest.raises(ValueError, match=match):
        exact(**arguments)


def test_samples_must_be_an_integer_of_at_least_two():
    with pytest.raises(ValueError, match="samples"):
        exact(fields.linear(0.6), (0.0, 0.0), (5.0, 5.0), samples=1)


def test_small_shear_ball_falls_back_to_the_boundary_circle():
    # The shear-I preset's ball (radius 0.025): the coarse ray scan misses it; the optimum
    # over the boundary circle must still be found, and agree with an HJ certificate.
    field, start, target, radius = fields.shear(-0.5), (0.0, -1.0), (0.0, 1.0), 0.025
    solution = exact(field, start, target, radius=radius)
    assert solution.reachable
    assert np.linalg.norm(solution.path[-1] - np.asarray(target)) == pytest.approx(radius,
                                                                                   abs=1e-6)
    point = exact(field, start, target).time
    assert solution.time < point
    flown = hj(field, (-0.475, 0.475, -1.075, 1.075), start, target,
                              radius=radius, grid=101).flown_time
    assert solution.time <= flown + 1e-6
    assert flown / solution.time - 1 < 1e-3


def test_a_ray_scan_with_missing_rays_refines_without_nan_warnings():
    # shear-II's ball at half its preset radius: rays beside the best miss the ball (an
    # infinite entry time), which Brent's parabolic step turned into inf - inf warnings.
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        solution = exact(fields.shear(-0.8), (0.0, -1.0), (0.0, 1.0), radius=0.0125)
    assert solution.reachable and math.isfinite(solution.time)


def test_small_balls_in_a_strong_linear_flow_are_found():
    # linear-II (k = 1): the coarse ray scan missed every ball of radius <= 0.03 (rays part
    # like e^{k t}) and called the target unreachable; the time must fall smoothly with
    # the radius towards the point target's, entering on the ball's boundary.
    field, start, target = fields.linear(1.0), (0.0, 0.0), (5.0, 5.0)
    radii = (0.05, 0.03, 0.025, 0.0125, 0.0)
    times = [exact(field, start, target, radius=radius).time for radius in radii]
    assert np.all(np.isfinite(times)) and np.all(np.diff(times) > 0)
    # The point lies 0.0125 beyond the smallest ball's edge, where the flow alone moves at 5.
    assert times[-1] - times[-2] < 0.0125
    solution = exact(field, start, target, radius=0.025)
    assert np.linalg.norm(solution.path[-1] - np.asarray(target)) == pytest.approx(0.025,
                                                                                   abs=1e-6)
