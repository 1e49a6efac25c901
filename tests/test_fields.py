import jax
import jax.numpy as jnp
import numpy as np
import pytest

from apnjax import fields


def random_points(n=64, low=-2.0, high=2.0, seed=0):
    return np.random.default_rng(seed).uniform(low, high, size=(n, 2)).astype(np.float32)


def test_linear_closed_form_and_batch_shape():
    r = random_points()
    f = fields.linear(0.6)(r)
    np.testing.assert_allclose(f[:, 0], 0.6 * r[:, 0], rtol=1e-6)
    np.testing.assert_array_equal(f[:, 1], 0.0)
    single = fields.linear(0.6)(r[3])
    assert single.shape == (2,)
    np.testing.assert_allclose(single, f[3], rtol=1e-6)


def test_shear_closed_form():
    r = random_points()
    f = fields.shear(-0.8)(r)
    np.testing.assert_allclose(f[:, 0], -0.8 * (1 - r[:, 1] ** 2), rtol=1e-5, atol=1e-6)
    np.testing.assert_array_equal(f[:, 1], 0.0)


def test_strength_vmaps_as_a_leaf():
    r = jnp.array([1.5, 0.5])
    ks = jnp.array([0.1, 0.6, 1.0])
    out = jax.vmap(lambda k: fields.LinearFlow(k)(r))(ks)
    np.testing.assert_allclose(out[:, 0], ks * 1.5, rtol=1e-6)


def grid_axes(nx=21, ny=17):
    return np.linspace(-1.0, 3.0, nx), np.linspace(0.5, 2.5, ny)


def test_grid_interpolation_exact_on_nodes():
    x, y = grid_axes()
    rng = np.random.default_rng(1)
    fx, fy = rng.normal(size=(2, x.size, y.size))
    field = fields.from_grid(fx, fy, x, y)
    gx, gy = np.meshgrid(x, y, indexing="ij")
    nodes = np.stack([gx.ravel(), gy.ravel()], axis=-1)
    values = field(jnp.asarray(nodes, dtype=jnp.float32))
    np.testing.assert_allclose(values[:, 0], fx.ravel(), atol=2e-5)
    np.testing.assert_allclose(values[:, 1], fy.ravel(), atol=2e-5)


def test_grid_interpolation_exact_on_linear_functions():
    x, y = grid_axes()
    gx, gy = np.meshgrid(x, y, indexing="ij")
    field = fields.from_grid(2 * gx - 3 * gy + 1, -gx + 0.5 * gy, x, y, k=1.5)
    r = np.random.default_rng(2).uniform([-1, 0.5], [3, 2.5], size=(200, 2)).astype(np.float32)
    values = field(r)
    np.testing.assert_allclose(values[:, 0], 1.5 * (2 * r[:, 0] - 3 * r[:, 1] + 1), atol=1e-4)
    np.testing.assert_allclose(values[:, 1], 1.5 * (-r[:, 0] + 0.5 * r[:, 1]), atol=1e-4)


def test_grid_outside_uses_edge_or_wraps():
    x, y = np.arange(4.0), np.arange(3.0)
    fx = np.arange(12.0).reshape(4, 3)
    open_field = fields.from_grid(fx, 0 * fx, x, y)
    np.testing.assert_allclose(open_field(jnp.array([10.0, 1.0]))[0], fx[-1, 1])
    periodic = fields.from_grid(fx, 0 * fx, x, y, periodic=True)
    # Halfway between the last node and the first one again.
    np.testing.assert_allclose(periodic(jnp.array([3.5, 1.0]))[0], 0.5 * (fx[-1, 1] + fx[0, 1]))


def test_grid_field_jit_equals_no_jit():
    x, y = grid_axes()
    fx, fy = np.random.default_rng(3).normal(size=(2, x.size, y.size))
    field = fields.from_grid(fx, fy, x, y)
    r = random_points(seed=4)
    np.testing.assert_array_equal(jax.jit(lambda f, r: f(r))(field, r), field(r))


def test_grf_reproducible_from_seed_and_in_range():
    a = fields.grf(2.0, 0.25, seed=7, n=128)
    b = fields.grf(2.0, 0.25, seed=7, n=128)
    c = fields.grf(2.0, 0.25, seed=8, n=128)
    np.testing.assert_array_equal(a.potential, b.potential)
    np.testing.assert_array_equal(a.values, b.values)
    assert not np.allclose(a.potential, c.potential)
    potential = np.asarray(a.potential)
    assert potential.min() == pytest.approx(-1.0) and potential.max() == pytest.approx(1.0)
    assert a.shape == (128, 128)


@pytest.mark.parametrize("alpha", [2.0, 4.0])
def test_grf_spectral_slope(alpha):
    n = 256
    potential = fields.gaussian_random_potential(alpha, seed=0, n=n)
    power = np.abs(np.fft.fft2(potential)) ** 2
    frequency = np.fft.fftfreq(n)
    q = np.hypot(frequency[:, None], frequency[None, :])
    bins = np.geomspace(4.0 / n, 0.4, 16)
    index = np.digitize(q.ravel(), bins)
    centres, means = [], []
    for b in range(1, len(bins)):
        chosen = index == b
        centres.append(q.ravel()[chosen].mean())
        means.append(power.ravel()[chosen].mean())
    slope = np.polyfit(np.log(centres), np.log(means), 1)[0]
    assert slope == pytest.approx(-alpha, abs=0.15)


def test_force_is_minus_gradient_of_potential():
    x = np.linspace(0.0, 2 * np.pi, 201)
    y = np.linspace(0.0, np.pi, 101)
    gx, gy = np.meshgrid(x, y, indexing="ij")
    field = fields.from_potential(np.sin(gx) * np.cos(gy), x, y, k=0.5)
    r = np.random.default_rng(5).uniform([0.3, 0.3], [6.0, 2.8], size=(100, 2))
    expected = -0.5 * np.stack(
        [np.cos(r[:, 0]) * np.cos(r[:, 1]), -np.sin(r[:, 0]) * np.sin(r[:, 1])], axis=-1
    )
    # Second-order differences plus bilinear interpolation: error O(h^2), h = pi / 100.
    np.testing.assert_allclose(field(jnp.asarray(r, dtype=jnp.float32)), expected, atol=2e-3)
    np.testing.assert_allclose(
        field.potential_at(jnp.asarray(r[0], dtype=jnp.float32)),
        0.5 * np.sin(r[0, 0]) * np.cos(r[0, 1]),
        atol=2e-3,
    )


def test_grf_force_units():
    domain = (0.0, 10.0, 0.0, 10.0)
    physical = fields.grf(4.0, 1.0, seed=3, n=400, domain=domain)
    per_node = fields.grf(4.0, 1.0, seed=3, n=400, domain=domain, gradient_units="node")
    np.testing.assert_allclose(
        np.asarray(per_node.values), 0.025 * np.asarray(physical.values), rtol=1e-5, atol=1e-7
    )
    # Work along a straight path equals the potential drop (the force is -grad U per length).
    a, b = np.array([2.0, 3.0]), np.array([6.0, 5.0])
    s = np.linspace(0.0, 1.0, 2001)[:, None]
    points = jnp.asarray(a + s * (b - a), dtype=jnp.float32)
    work = np.trapezoid(np.asarray(physical(points)) @ (b - a), s[:, 0])
    drop = physical.potential_at(jnp.asarray(a)) - physical.potential_at(jnp.asarray(b))
    assert abs(float(drop)) > 0.5  # a path with a real potential difference
    assert work == pytest.approx(float(drop), rel=0.02)


def test_from_callable_with_params_vmaps():
    def vortex(r, params):
        return params["omega"] * jnp.array([-r[1], r[0]])

    field = fields.from_callable(vortex, {"omega": 2.0})
    r = random_points(8)
    np.testing.assert_allclose(field(r), 2.0 * np.stack([-r[:, 1], r[:, 0]], -1), rtol=1e-6)
    omegas = jnp.array([1.0, 3.0])
    out = jax.vmap(lambda w: fields.CallableField(vortex, {"omega": w})(r[0]))(omegas)
    np.testing.assert_allclose(out[1], 3.0 * np.array([-r[0, 1], r[0, 0]]), rtol=1e-6)


@pytest.mark.parametrize(
    ("make", "error", "message"),
    [
        (lambda: fields.from_callable(lambda r: r[0]), TypeError, "shape \\(2,\\)"),
        (lambda: fields.from_callable(3.0), TypeError, "callable"),
        (lambda: fields.linear(float("nan")), ValueError, "k must be finite"),
    ],
)
def test_constructor_errors(make, error, message):
    with pytest.raises(error, match=message):
        make()


def test_grid_errors_name_the_parameter():
    x, y = grid_axes(5, 4)
    good = np.zeros((5, 4))
    bad = good.copy()
    bad[2, 1] = np.nan
    with pytest.raises(ValueError, match="fx must be finite"):
        fields.from_grid(bad, good, x, y)
    with pytest.raises(ValueError, match="fy must have shape"):
        fields.from_grid(good, np.zeros((4, 5)), x, y)
    with pytest.raises(ValueError, match="x must be strictly increasing"):
        fields.from_grid(good, good, x[::-1], y)
    with pytest.raises(ValueError, match="potential must be finite"):
        fields.from_potential(np.where(bad == bad, 0.0, np.inf), x, y)
    with pytest.raises(ValueError, match="gradient_units"):
        fields.from_potential(good, x, y, gradient_units="pixel")
    with pytest.raises(ValueError, match="GridField.values must have shape"):
        fields.GridField(values=jnp.zeros((3, 4, 4)), lower=jnp.zeros(2), spacing=jnp.ones(2))
    with pytest.raises(ValueError, match="alpha must be"):
        fields.grf(-1.0, 1.0, seed=0, n=16)
