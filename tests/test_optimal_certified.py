"""apnjax.optimal.certified: the fastest flown path among several methods."""

import math

import jax.numpy as jnp
import numpy as np
import pytest

import apnjax
from apnjax import fields
from apnjax.optimal import certified, exact

FAST = ("graph", "transcription")


def _constant(fx, fy):
    return fields.from_callable(lambda r: jnp.array([fx, fy]) + 0.0 * r)


def test_zero_flow_straight_line_along_a_lattice_direction():
    field = _constant(0.0, 0.0)
    start, target, radius = (0.5, 1.0), (3.5, 1.0), 0.1
    solution = certified(field, (0.0, 4.0, 0.0, 2.0), start, target, radius=radius,
                         methods=FAST)
    assert solution.reachable and solution.method in FAST
    assert solution.time == pytest.approx(3.0 - radius, rel=1e-4)
    assert np.linalg.norm(solution.path[-1] - np.array(target)) == pytest.approx(radius, abs=1e-4)


def test_uniform_flow_closed_form():
    v0, f = 1.0, np.array([0.3, -0.4])
    start, target, radius = np.array([0.5, 0.5]), np.array([2.5, 2.5]), 0.1
    # In the frame moving with the flow the ball drifts by -f t and the particle goes
    # straight: |d - f T| = v0 T + radius.
    d = target - start
    a, b, c = f @ f - v0**2, -2 * (d @ f) - 2 * v0 * radius, d @ d - radius**2
    expected = (-b - math.sqrt(b * b - 4 * a * c)) / (2 * a)
    solution = certified(_constant(*f), (0.0, 3.0, 0.0, 3.0), start, target, radius=radius,
                         v0=v0, methods=FAST)
    assert solution.time == pytest.approx(expected, rel=1e-4)
    for _, flown in solution.methods.values():
        assert flown >= solution.time


def test_linear_flow_agrees_with_exact():
    field = fields.linear(0.5)
    start, target, radius = (0.0, 0.0), (2.0, 2.0), 0.1
    solution = certified(field, (-0.3, 2.5, -0.3, 2.5), start, target, radius=radius,
                         methods=("graph", "transcription", "exact"))
    optimum = exact(field, start, target, radius=radius).time
    assert abs(solution.time / optimum - 1) < 1e-3
    # Without the exact method, the graph and its transcription get there on their own.
    claimed, flown = solution.methods["transcription"]
    assert abs(flown / optimum - 1) < 1e-3
    assert solution.converged
    for _, flown in solution.methods.values():
        assert flown >= solution.time


def test_rough_potential_flown_path_arrives():
    rng = np.random.default_rng(1)
    n = 60
    x = np.linspace(0.0, 3.0, n)
    noise = rng.standard_normal((n, n))
    q = np.hypot(*np.meshgrid(np.fft.fftfreq(n), np.fft.fftfreq(n), indexing="ij"))
    amplitude = np.where(q > 0, q, 1.0) ** -2.0 * (q > 0)
    potential = np.real(np.fft.ifft2(np.fft.fft2(noise) * amplitude))
    potential = potential / np.abs(potential).max()
    field = fields.from_potential(potential, x, x, k=0.4)
    start, target, radius = (0.4, 0.4), (2.6, 2.5), 0.1
    solution = certified(field, (0.0, 3.0, 0.0, 3.0), start, target, radius=radius,
                         methods=FAST, refinements=1)
    assert solution.reachable and math.isfinite(solution.time)
    assert solution.time == solution.methods[solution.method][1]
    assert np.linalg.norm(solution.path[-1] - np.array(target)) == pytest.approx(radius, abs=1e-3)
    assert solution.path.shape == (len(solution.headings) + 1, 2)
    assert solution.durations.sum() == pytest.approx(solution.time, rel=1e-5)
    assert len(solution.convergence) == 2
    # The graph's flight agrees with the graph's own (exactly integrated) time.
    claimed, flown = solution.methods["graph"]
    assert flown == pytest.approx(claimed, rel=3e-3)
    for _, flown in solution.methods.values():
        assert flown >= solution.time


def test_walled_in_target_is_unreachable():
    def wall(r):  # a band 1 < x < 1.6 where the force pushes back at 2 v0
        inside = 0.5 * (jnp.tanh(20 * (r[0] - 1.0)) - jnp.tanh(20 * (r[0] - 1.6)))
        return jnp.array([-2.0 * inside, 0.0])

    solution = certified(fields.from_callable(wall), (0.0, 3.0, 0.0, 3.0), (0.5, 1.5),
                         (2.5, 1.5), radius=0.1, methods=FAST)
    assert not solution.reachable
    assert solution.time == math.inf
    assert solution.path.shape == (0, 2)
    assert any("graph" in note for note in solution.notes)


def test_nan_field_raises_before_solving():
    field = fields.from_callable(lambda r: jnp.where(r[0] > 2.0, jnp.nan, 0.0) * r)
    with pytest.raises(ValueError, match="NaN"):
        certified(field, (0.0, 3.0, 0.0, 3.0), (0.5, 0.5), (2.5, 2.5), radius=0.1)


@pytest.mark.parametrize(
    "kwargs",
    [dict(radius=0.0), dict(radius=-1.0), dict(radius=0.1, v0=0.0),
     dict(radius=0.1, methods=("magic",))],
)
def test_bad_arguments(kwargs):
    with pytest.raises(ValueError):
        certified(_constant(0.0, 0.0), (0.0, 3.0, 0.0, 3.0), (0.5, 0.5), (2.5, 2.5), **kwargs)


def test_start_outside_domain():
    with pytest.raises(ValueError, match="outside"):
        certified(_constant(0.0, 0.0), (0.0, 3.0, 0.0, 3.0), (-0.5, 0.5), (2.5, 2.5),
                  radius=0.1)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["linear-I", "linear-II", "shear-I", "shear-II"])
def test_analytic_presets_within_a_thousandth_of_exact(name):
    env = apnjax.preset(name).env
    solution = certified(env.field, env.domain, env.start, env.target,
                         radius=env.target_radius)
    optimum = exact(env.field, env.start, env.target, radius=env.target_radius).time
    assert abs(solution.time / optimum - 1) < 1e-3
    for _, flown in solution.methods.values():
        assert flown >= solution.time


# A greedy action sequence learned on grf4-I (fast recipe, 800 updates, seed 15 of 20) with
# the resolved environment; it arrives in 12.69.
LEARNED_GRF4_I = (
    "5,5,10,4,10,10,10,10,10,5,5,5,10,10,5,5,5,4,5,10,10,10,5,10,5,2,2,10,5,4,4,4,10,5,5,10,"
    "10,10,10,10,5,5,10,10,10,10,10,4,55,5,55,5,4,4,4,4,2,4,4,5,5,5,5,5"
)


# In the slow suite (pytest -m slow): a grf4 training; the default suite checks certified GRF optima
# and re-flown arrivals on their own
@pytest.mark.slow
def test_a_learned_grf4_path_truly_arrives_and_never_beats_the_certified_optimum():
    import dataclasses
    import warnings

    from apnjax import env

    params = apnjax.preset("grf4-I").env
    actions = np.array([int(a) for a in LEARNED_GRF4_I.split(",")])
    flown = env.replay(params, actions, len(actions))
    finer = env.replay(dataclasses.replace(params, substeps=16 * params.substeps), actions,
                       len(actions))
    assert bool(flown.arrived) and bool(finer.arrived)
    assert float(flown.time) == pytest.approx(float(finer.time), rel=1e-3)
    best = certified(params.field, params.domain, params.start, params.target,
                     radius=float(params.target_radius), methods=FAST)
    assert best.reachable and math.isfinite(best.time)
    # A time below the certified optimum would be a defect of the simulation.
    assert float(flown.time) >= best.time * (1 - 5e-3)
    # The defect this guards against: one RK4 step of 0.2 per action is another system, in
    # which the same actions do not fly the same path.
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", env.UnresolvedFieldWarning)
        coarse = env.replay(dataclasses.replace(params, substeps=1), actions, len(actions))
    ends = [np.asarray(t.positions)[int(t.length)] for t in (coarse, flown)]
    assert not bool(coarse.arrived) or np.linalg.norm(ends[0] - ends[1]) > 0.05
