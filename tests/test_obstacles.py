import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from matplotlib.path import Path

from apnjax import env, fields
from apnjax import obstacles as ob
from apnjax.optimal import certified, hj

RNG = np.random.default_rng(0)
POINTS = RNG.uniform(-2.0, 2.0, size=(400, 2))
TRIANGLE = np.array([[-1.0, -0.5], [1.2, -0.2], [0.1, 1.3]])
CONCAVE = np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [0.0, 0.0], [-1.0, 1.0]])


def _boundary_samples(vertices, per_edge=4000):
    closed = np.concatenate([vertices, vertices[:1]])
    s = np.linspace(0.0, 1.0, per_edge, endpoint=False)[:, None]
    return np.concatenate([a + s * (b - a) for a, b in zip(closed[:-1], closed[1:], strict=True)])


def _reference_signed_distance(vertices, points):
    """NumPy reference: the distance to a finely sampled boundary, signed by matplotlib's
    point-in-polygon test."""
    boundary = _boundary_samples(vertices)
    distance = np.min(np.linalg.norm(points[:, None] - boundary[None], axis=-1), axis=1)
    inside = Path(vertices).contains_points(points)
    return np.where(inside, -distance, distance)


@pytest.mark.parametrize("vertices", [TRIANGLE, CONCAVE, CONCAVE[::-1]],
                         ids=["triangle", "concave", "concave-clockwise"])
def test_polygon_signed_distance_equals_a_numpy_reference(vertices):
    got = np.asarray(ob.polygon(vertices).signed_distance(jnp.asarray(POINTS, jnp.float32)))
    np.testing.assert_allclose(got, _reference_signed_distance(vertices, POINTS), atol=2e-3)


def test_disc_and_box_signed_distances_have_their_closed_forms():
    r = jnp.asarray(POINTS, jnp.float32)
    disc = ob.disc((0.3, -0.2), 0.7)
    np.testing.assert_allclose(disc.signed_distance(r),
                               np.hypot(POINTS[:, 0] - 0.3, POINTS[:, 1] + 0.2) - 0.7,
                               atol=1e-6)
    corners = np.array([[-0.5, -1.0], [1.0, -1.0], [1.0, 0.5], [-0.5, 0.5]])
    box = ob.box((-0.5, -1.0), (1.0, 0.5))
    np.testing.assert_allclose(box.signed_distance(r),
                               _reference_signed_distance(corners, POINTS), atol=2e-3)
    assert bool(box.contains(jnp.array([0.0, 0.0]))) and not bool(box.contains(jnp.ones(2)))


@pytest.mark.parametrize("shape", ["disc", "box", "triangle", "concave"])
def test_segment_entry_is_the_first_point_inside(shape):
    obstacle = {"disc": ob.disc((0.1, 0.2), 0.6), "box": ob.box((-0.5, -1.0), (1.0, 0.5)),
                "triangle": ob.polygon(TRIANGLE), "concave": ob.polygon(CONCAVE)}[shape]
    a, b = POINTS[:200], POINTS[200:]
    hit, fraction = obstacle.entry(jnp.asarray(a, jnp.float32), jnp.asarray(b, jnp.float32))
    # Reference: the first of 20,001 points along each segment with a negative distance.
    t = np.linspace(0.0, 1.0, 20_001)
    along = a[:, None] + t[None, :, None] * (b - a)[:, None]
    inside = np.asarray(obstacle.signed_distance(jnp.asarray(along, jnp.float32))) <= 0.0
    expected_hit = inside.any(axis=1)
    expected = np.where(expected_hit, t[np.argmax(inside, axis=1)], 1.0)
    assert expected_hit.sum() > 20 and (~expected_hit).sum() > 20  # both cases are tested
    np.testing.assert_array_equal(np.asarray(hit), expected_hit)
    np.testing.assert_allclose(np.asarray(fraction), expected, atol=2e-4)


def test_first_entry_takes_the_nearest_of_several_obstacles():
    obstacles = (ob.disc((1.0, 0.0), 0.25), ob.box((2.0, -1.0), (2.5, 1.0)))
    a, b = jnp.array([[0.0, 0.0], [0.0, 0.5]]), jnp.array([[4.0, 0.0], [4.0, 0.5]])
    hit, fraction = ob.first_entry(obstacles, a, b)
    np.testing.assert_array_equal(hit, [True, True])
    np.testing.assert_allclose(fraction, [0.75 / 4.0, 2.0 / 4.0], rtol=1e-6)
    np.testing.assert_allclose(ob.signed_distance(obstacles, jnp.array([0.0, 0.0])), 0.75)
    assert not bool(ob.first_entry((), a, b)[0].any())


def _corridor(**changes):
    """Still fluid, the start 3 to the left of the target, a disc half-way between."""
    settings = dict(field=fields.linear(0.0), domain=(0.0, 4.0, 0.0, 2.0), start=(0.5, 1.0),
                    target=(3.5, 1.0), target_radius=0.1, dt=0.2, resolution=(20, 10),
                    max_steps=40, obstacles=(ob.disc((2.0, 1.0), 0.5),))
    return env.EnvParams(**{**settings, **changes})


def _fly_east(params):
    return env.rollout(jax.random.key(0), params, lambda key, obs: jnp.int32(0))


def test_an_obstacle_ends_the_episode_like_the_boundary_where_the_path_meets_it():
    params = _corridor()
    trajectory = _fly_east(params)
    assert bool(trajectory.left_domain) and not bool(trajectory.arrived)
    assert int(trajectory.length) == 5  # 1.0 to the disc's surface at 0.2 a step
    np.testing.assert_allclose(trajectory.positions[-1], [1.5, 1.0], atol=1e-5)
    expected = 5 * params.reward_step + params.boundary_penalty
    np.testing.assert_allclose(trajectory.total_reward, expected, rtol=1e-6)
    _, state = env.reset(jax.random.key(0), params)
    for _ in range(5):
        _, state, _, terminated, _, info = env.step(jax.random.key(0), state, jnp.int32(0),
                                                    params)
    assert bool(terminated) and bool(info["hit_obstacle"]) and bool(info["left_domain"])
    # Without the obstacle the same headings arrive, and a boundary exit is no obstacle hit.
    free = _fly_east(_corridor(obstacles=()))
    assert bool(free.arrived)
    np.testing.assert_allclose(free.time, 2.9, rtol=1e-5)
    west = env.rollout(jax.random.key(0), _corridor(), lambda key, obs: jnp.int32(30))
    assert bool(west.left_domain)
    _, state = env.reset(jax.random.key(0), params)
    for _ in range(3):
        _, state, _, _, _, info = env.step(jax.random.key(0), state, jnp.int32(30), params)
    assert bool(info["left_domain"]) and not bool(info["hit_obstacle"])


def test_an_obstacle_met_after_the_target_in_one_step_does_not_count():
    # One long step (dt = 2) reaches the ball at x = 1.4 before the box behind it.
    params = _corridor(start=(0.5, 1.0), target=(1.5, 1.0), dt=2.0, substeps=1,
                       obstacles=(ob.box((1.8, 0.0), (2.2, 2.0)),))
    trajectory = _fly_east(params)
    assert bool(trajectory.arrived)
    np.testing.assert_allclose(trajectory.time, 0.9, rtol=1e-5)


def test_obstacles_are_leaves_vmapped_like_the_field():
    params = _corridor()

    def stop(radius):
        disc = ob.Disc(center=(2.0, 1.0), radius=radius)
        return _fly_east(dataclasses.replace(params, obstacles=(disc,))).positions[-1, 0]

    radii = jnp.array([0.3, 0.5, 0.7])
    np.testing.assert_allclose(jax.jit(jax.vmap(stop))(radii), 2.0 - radii, atol=1e-5)
    # Concrete obstacles rebuilt inside a trace (in_axes=None flattens and unflattens them).
    keys = jax.random.split(jax.random.key(0), 4)
    _, states = jax.jit(lambda k: jax.vmap(env.reset, in_axes=(0, None))(k, params))(keys)
    np.testing.assert_allclose(states.position, np.tile(params.start, (4, 1)))


def test_bad_obstacles_are_refused_with_the_value_named():
    with pytest.raises(ValueError, match="start .* inside the obstacle"):
        _corridor(start=(2.0, 1.2))
    with pytest.raises(ValueError, match="target .* inside the obstacle"):
        _corridor(target=(2.1, 1.0))
    with pytest.raises(TypeError, match="tuple"):
        _corridor(obstacles=ob.disc((2.0, 1.0), 0.5))
    with pytest.raises(TypeError, match="disc, box, polygon"):
        _corridor(obstacles=((2.0, 1.0, 0.5),))
    with pytest.raises(ValueError, match="disc radius"):
        ob.disc((0.0, 0.0), 0.0)
    with pytest.raises(ValueError, match="disc center"):
        ob.disc((0.0, 0.0, 1.0), 1.0)
    with pytest.raises(ValueError, match="x_max > x_min"):
        ob.box((1.0, 0.0), (0.0, 1.0))
    with pytest.raises(ValueError, match=r"n >= 3"):
        ob.polygon([[0.0, 0.0], [1.0, 1.0]])
    with pytest.raises(ValueError, match="no area"):
        ob.polygon([[0.0, 0.0], [1.0, 1.0], [2.0, 2.0]])
    with pytest.raises(ValueError, match="start .* inside the obstacle"):
        certified(fields.linear(0.0), (0, 4, 0, 2), (2.0, 1.0), (3.5, 1.0), radius=0.1,
                  obstacles=(ob.disc((2.0, 1.0), 0.5),))


DISC, DISTANCE, BALL = 0.5, 1.5, 0.05
# Still fluid, the start and the target 1.5 either side of a disc of radius 0.5: two
# tangents and the arc between them, less the ball's radius.
TANGENT_PATH = (2.0 * math.sqrt(DISTANCE**2 - DISC**2)
                + DISC * (math.pi - 2.0 * math.acos(DISC / DISTANCE)) - BALL)
AROUND = dict(domain=(-2.0, 2.0, -1.5, 1.5), start=(-1.5, 0.0), target=(1.5, 0.0),
              radius=BALL, obstacles=(ob.disc((0.0, 0.0), DISC),))


def test_certified_goes_around_a_disc_on_the_tangent_path():
    solution = certified(fields.linear(0.0), methods=("graph", "transcription"),
                         refinements=2, **AROUND)
    assert solution.reachable and solution.converged
    assert solution.time == pytest.approx(TANGENT_PATH, rel=5e-3)
    assert solution.time >= TANGENT_PATH * (1 - 1e-4)  # a flown path: never shorter
    clearance = np.hypot(solution.path[:, 0], solution.path[:, 1]) - DISC
    assert clearance.min() >= -1e-5  # it never enters the disc


def test_hj_front_does_not_enter_the_obstacle_and_its_path_goes_around():
    solution = hj(fields.linear(0.0), grid=101, **AROUND)
    inside = np.hypot(*np.meshgrid(solution.x, solution.y, indexing="ij")) < DISC - 1e-6
    assert inside.sum() > 400 and np.all(np.isinf(solution.arrival_times[inside]))
    # WENO5 on a 0.04 grid: within 2% of the tangent path (straight through the disc: 2.95).
    assert solution.time == pytest.approx(TANGENT_PATH, rel=2e-2)
    assert np.isfinite(solution.flown_time) and solution.flown_time >= TANGENT_PATH * 0.999


def test_a_walled_in_target_is_unreachable():
    walls = (ob.box((0.8, -0.7), (2.0, -0.5)), ob.box((0.8, 0.5), (2.0, 0.7)),
             ob.box((0.8, -0.7), (1.0, 0.7)), ob.box((1.8, -0.7), (2.0, 0.7)))
    solution = certified(fields.linear(0.0), (-2.0, 2.0, -1.5, 1.5), (-1.5, 0.0), (1.4, 0.0),
                         radius=0.1, methods=("graph",), refinements=0, obstacles=walls)
    assert not solution.reachable and math.isinf(solution.time)


def test_the_planners_route_around_an_obstacle_and_their_flight_stops_at_one():
    from apnjax.baselines import planners

    around = planners.dijkstra(fields.linear(0.0), AROUND["domain"], AROUND["start"],
                               AROUND["target"], 0.05, target_radius=BALL,
                               obstacles=AROUND["obstacles"])
    assert around.arrived and around.followed_time >= TANGENT_PATH * 0.999
    assert np.min(np.hypot(*around.followed_path.T)) >= DISC - 1e-5
    # Flown straight through the disc, the flight stops at its surface.
    through = planners.follow(fields.linear(0.0), [AROUND["target"]], AROUND["start"], dt=0.01,
                              target_radius=BALL, max_time=10.0, obstacles=AROUND["obstacles"])
    assert not through.arrived and through.positions[-1, 0] <= -DISC + 1e-5


def test_an_environment_with_obstacles_is_saved_and_read_back():
    from apnjax import storage

    params = _corridor(obstacles=(ob.disc((2.0, 1.0), 0.5), ob.box((3.0, 0.0), (3.2, 0.5)),
                                  ob.polygon(0.3 * TRIANGLE + np.array([3.0, 1.5]))))
    arrays = []
    spec = storage._encode(params, arrays)
    loaded = storage._decode(spec, {str(i): a for i, a in enumerate(arrays)})
    assert [type(o) for o in loaded.obstacles] == [ob.Disc, ob.Box, ob.Polygon]
    for got, want in zip(jax.tree.leaves(loaded), jax.tree.leaves(params), strict=True):
        np.testing.assert_array_equal(got, want)


def _disc_mask(spacing=0.02):
    x, y = np.arange(-2.0, 2.0 + 1e-9, spacing), np.arange(-1.5, 1.5 + 1e-9, spacing)
    grid_x, grid_y = np.meshgrid(x, y, indexing="ij")
    return ob.mask(np.hypot(grid_x, grid_y) <= DISC, x, y), spacing


def test_a_mask_is_its_shape_to_a_node_spacing_and_its_entry_is_its_first_point_inside():
    mask, spacing = _disc_mask()
    r = jnp.asarray(POINTS[:, :] * 0.75, jnp.float32)
    exact = np.hypot(*np.asarray(r).T) - DISC
    assert np.max(np.abs(np.asarray(mask.signed_distance(r)) - exact)) < spacing
    a, b = r[:200], r[200:]
    hit, fraction = mask.entry(a, b)
    t = np.linspace(0.0, 1.0, 20_001)
    along = np.asarray(a)[:, None] + t[None, :, None] * np.asarray(b - a)[:, None]
    inside = np.asarray(mask.signed_distance(jnp.asarray(along, jnp.float32))) <= 0.0
    expected_hit = inside.any(axis=1)
    assert expected_hit.sum() > 20 and (~expected_hit).sum() > 20
    # Sphere tracing stops within its tolerance of the surface: the same first entry up to
    # grazing chords (less than 2% of them).
    agree = np.asarray(hit) == expected_hit
    assert agree.mean() >= 0.98
    both = agree & expected_hit
    first = t[np.argmax(inside, axis=1)]
    lengths = np.linalg.norm(np.asarray(b - a), axis=1)
    assert np.max(np.abs(np.asarray(fraction) - first)[both] * lengths[both]) < 1e-3


def test_a_mask_stops_the_flight_where_the_shape_it_draws_begins():
    mask, spacing = _disc_mask()
    params = _corridor(domain=(-2.0, 2.0, -1.5, 1.5), start=(-1.5, 0.0), target=(1.5, 0.0),
                       obstacles=(mask,))
    trajectory = _fly_east(params)
    assert bool(trajectory.left_domain) and not bool(trajectory.arrived)
    np.testing.assert_allclose(trajectory.positions[-1], [-DISC, 0.0], atol=spacing)


def test_bad_masks_are_refused():
    x, y = np.linspace(0.0, 1.0, 11), np.linspace(0.0, 1.0, 6)
    with pytest.raises(ValueError, match="shape"):
        ob.mask(np.ones((6, 11), bool), x, y)
    with pytest.raises(ValueError, match="evenly spaced"):
        ob.mask(np.ones((11, 6), bool), x ** 2, y)
    with pytest.raises(ValueError, match="no solid node"):
        ob.mask(np.zeros((11, 6), bool), x, y)


def test_the_reference_optimum_of_an_environment_with_obstacles_goes_round_them(monkeypatch):
    from apnjax.optimal import reference

    seen = {}

    def fake_certified(field, domain, start, target, **options):
        seen.update(options)
        return certified(field, domain, start, target, methods=("graph",), refinements=0,
                         radius=options["radius"], obstacles=options["obstacles"])

    monkeypatch.setattr(reference, "certified", fake_certified)
    params = _corridor(domain=AROUND["domain"], start=AROUND["start"], target=AROUND["target"],
                       target_radius=BALL, obstacles=AROUND["obstacles"])
    judged = reference.optimal_reference(params)  # a linear flow, but not Zermelo's problem
    assert judged.method == "certified" and seen["obstacles"] == AROUND["obstacles"]
    assert judged.time >= TANGENT_PATH * (1 - 1e-4)
