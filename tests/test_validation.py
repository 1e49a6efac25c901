"""Bad input raises a clear error naming the parameter, before anything is traced."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from apnjax import env, fields, preset


def base(**overrides):
    values = dict(
        field=fields.linear(0.6),
        domain=(0.0, 5.0, 0.0, 5.0),
        start=(1.0, 1.0),
        target=(4.0, 4.0),
        target_radius=0.1,
        dt=0.1,
    )
    values.update(overrides)
    return env.EnvParams(**values)


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        (dict(start=(-1.0, 1.0)),
         r"start = \(-1, 1\) lies outside the domain: allowed is 0 < x < 5"),
        (dict(target=(4.0, 7.0)), r"target = \(4, 7\) lies outside the domain"),
        (dict(start=(4.05, 4.0)), "start .* lies inside the target ball"),
        (dict(dt=0.0), "dt must be a finite number > 0"),
        (dict(dt=-0.1), "dt must be a finite number > 0"),
        (dict(dt=float("nan")), "dt must be a finite number > 0"),
        (dict(target_radius=0.0), "target_radius must be a finite number > 0"),
        (dict(v0=-1.0), "v0 must be a finite number > 0"),
        (dict(resolution=(1, 53)), r"resolution\[0\] \(nx\) must be an integer >= 2"),
        (dict(resolution=(53, 0)), r"resolution\[1\] \(ny\) must be an integer >= 2"),
        (dict(n_headings=1), "n_headings must be an integer >= 2"),
        (dict(max_steps=0), "max_steps must be an integer >= 1"),
        (dict(substeps=0), "substeps must be an integer >= 1"),
        (dict(integrator="rk45"), "integrator must be one of"),
        (dict(domain=(0.0, -5.0, 0.0, 5.0)), "domain must be finite"),
        (dict(domain=(0.0, 5.0)), r"domain must be \(x_min, x_max, y_min, y_max\)"),
        (dict(reward_goal=float("inf")), "reward_goal must be finite"),
    ],
)
def test_env_params_errors(overrides, message):
    with pytest.raises(ValueError, match=message):
        base(**overrides)


def test_non_integer_static_fields_are_type_errors():
    with pytest.raises(TypeError, match="n_headings must be an integer"):
        base(n_headings=60.0)
    with pytest.raises(TypeError, match="max_steps must be an integer"):
        base(max_steps=True)


def test_replace_is_checked_too():
    with pytest.raises(ValueError, match="dt must be"):
        dataclasses.replace(preset("linear-I").env, dt=-1.0)


def test_nan_in_a_field_array_is_rejected():
    x = np.linspace(0.0, 5.0, 11)
    values = np.zeros((11, 11))
    values[3, 3] = np.inf
    with pytest.raises(ValueError, match="fx must be finite; it holds 1 NaN or inf"):
        fields.from_grid(values, np.zeros((11, 11)), x, x)
    with pytest.raises(ValueError, match="GridField.values must be finite"):
        fields.GridField(values=jnp.full((2, 3, 3), jnp.nan), lower=jnp.zeros(2),
                         spacing=jnp.ones(2))


def test_checks_skip_traced_values():
    params = base()

    def arrival(dt, radius):
        swept = dataclasses.replace(params, dt=dt, target_radius=radius)
        return env.reset(jax.random.key(0), swept)[0]

    # Tracers are not checked (and must not raise), even for values that would be invalid.
    out = jax.vmap(arrival)(jnp.array([0.1, -1.0]), jnp.array([0.1, 0.0]))
    assert out.shape == (2,)


def test_one_target_radius_contract_ball_for_flights_point_for_closed_forms():
    from apnjax import baselines, fields, optimal

    field, box = fields.linear(0.3), (-0.15, 5.15, -0.15, 5.15)
    # A point target: exact and the planners end on it.
    assert optimal.exact(field, (0, 0), (5, 5), radius=0.0).time > 0
    assert baselines.dijkstra(field, box, (0, 0), (5, 5), 0.25, target_radius=0.0).followed_time > 0
    # A flight must enter a ball: radius 0 is refused by name, before anything runs.
    for call in (lambda: optimal.hj(field, box, (0, 0), (5, 5), radius=0.0),
                 lambda: optimal.certified(field, box, (0, 0), (5, 5), radius=0.0)):
        with pytest.raises(ValueError, match="radius must be a finite number > 0"):
            call()
    with pytest.raises(ValueError, match="radius must be a finite number >= 0"):
        optimal.exact(field, (0, 0), (5, 5), radius=-1.0)
