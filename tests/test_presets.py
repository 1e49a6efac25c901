import numpy as np
import pytest

from apnjax import PRESETS, env, fields, preset


def test_all_eight_presets_build():
    assert PRESETS == ("linear-I", "linear-II", "shear-I", "shear-II",
                       "grf2-I", "grf2-II", "grf4-I", "grf4-II")
    for name in PRESETS:
        p = preset(name)
        assert p.name == name and p.training_episodes >= 160_000
        # One observation cell is one step size (Table B.1's resolution and step size).
        np.testing.assert_allclose(p.env.cell_size(), p.env.dt * p.env.v0, rtol=1e-5)
        assert "nferred" in p.description or "as" in p.description


@pytest.mark.parametrize(
    ("name", "field_type", "k", "resolution", "dt"),
    [
        ("linear-I", fields.LinearFlow, 0.6, (53, 53), 0.1),
        ("linear-II", fields.LinearFlow, 1.0, (53, 53), 0.1),
        ("shear-I", fields.ShearFlow, -0.5, (38, 86), 0.025),
        ("shear-II", fields.ShearFlow, -0.8, (38, 86), 0.025),
        ("grf2-I", fields.GridField, 0.25, (50, 50), 0.2),
        ("grf4-II", fields.GridField, 1.5, (50, 50), 0.2),
    ],
)
def test_table_b1_values(name, field_type, k, resolution, dt):
    p = preset(name).env
    assert isinstance(p.field, field_type)
    assert p.field.k == k and p.resolution == resolution and p.dt == dt
    assert p.n_headings == 60 and p.reward_step == -0.1


def test_grf_alpha4_rewards():
    p = preset("grf4-I").env
    assert p.reward_goal == 20.0
    assert p.boundary_penalty == pytest.approx(2 * p.max_steps * -0.1)
    assert preset("grf2-I").env.boundary_penalty == pytest.approx(p.max_steps * -0.1)
    assert preset("grf2-I").env.field.shape == (500, 500)


def test_linear_start_and_target():
    p = preset("linear-II").env
    assert p.start == (0.0, 0.0) and p.target == (5.0, 5.0)
    assert int(env.cell_index(np.asarray(p.start, np.float32), p)) == 1 * 53 + 1


def test_unknown_preset_names_the_choices():
    with pytest.raises(ValueError, match="unknown preset 'linear-3'; choose one of linear-I"):
        preset("linear-3")


@pytest.mark.parametrize("name", ["grf2-I", "grf4-I"])
def test_grf_descriptions_state_the_force_they_give(name):
    # The SI does not say per what the gradient is taken: the description says what |f| / v0
    # the inferred reading gives, and must stay true of the field.
    params = preset(name).env
    speed = float(params.field.k) * np.linalg.norm(np.asarray(params.field.values), axis=0)
    speed = speed / params.v0
    stated = (f"median {np.median(speed):.2f}, max {speed.max():.2f}, above 1 at "
              f"{100 * np.mean(speed > 1):.0f}%")
    assert stated in preset(name).description


def test_the_worlds_beyond_the_paper_build_with_their_fields_and_obstacles():
    from apnjax import WORLDS, obstacles

    assert WORLDS == ("taylor-green", "cylinder-detour", "double-gyre")
    assert not set(WORLDS) & set(PRESETS)
    crossing = preset("taylor-green")
    assert isinstance(crossing.env.field, fields.TaylorGreenFlow)
    assert crossing.env.obstacles == () and crossing.training_episodes > 0
    detour = preset("cylinder-detour").env
    (cylinder,) = detour.obstacles
    assert isinstance(cylinder, obstacles.Disc)
    # The obstacle is the cylinder the flow goes round: no flow through its wall.
    assert float(cylinder.radius) == float(detour.field.radius)
    wall = np.array([[np.cos(a), np.sin(a)] for a in np.linspace(0, 2 * np.pi, 13)])
    wall = 0.5 * wall + np.asarray(cylinder.center)
    flow = np.asarray(detour.field(wall.astype(np.float32)))
    np.testing.assert_allclose(np.sum(flow * (wall - cylinder.center), axis=1), 0.0, atol=1e-5)
    gyre = preset("double-gyre").env
    assert isinstance(gyre.field, fields.DoubleGyreFlow) and not gyre.field.steady
    for p in (crossing.env, detour, gyre):
        np.testing.assert_allclose(p.cell_size(), p.dt * p.v0, rtol=1e-5)


def test_no_flight_in_the_cylinder_detour_enters_the_cylinder():
    import jax
    import jax.numpy as jnp

    params = preset("cylinder-detour").env
    (cylinder,) = params.obstacles
    keys = jax.random.split(jax.random.key(0), 64)

    def policy(key, obs):
        # Random headings biased towards +x, so that many flights run into the cylinder.
        return jax.random.randint(jax.random.fold_in(key, obs), (), -12, 13) % 60

    def fly(key):
        return env.rollout(key, params, policy)

    flights = jax.jit(jax.vmap(fly))(keys)
    inside = np.asarray(cylinder.signed_distance(flights.positions)) < -1e-5
    assert not inside.any()
    on_wall = np.abs(np.asarray(cylinder.signed_distance(
        flights.positions[jnp.arange(64), flights.length]))) < 1e-4
    assert on_wall.sum() >= 5  # some flights did end on the cylinder
