"""External fields f(r, t): the flow or force that carries the particle, dr/dt = v0 n + f.

A field is a frozen dataclass registered as a JAX pytree and called as ``field(r)``, or
``field(r, t)`` for an unsteady one (``field.steady`` is false; steady fields ignore t). Its
numbers (the strength ``k``, gridded values) are pytree leaves, so a field passes through
``jit`` and ``vmap`` like any array and ``k`` can be swept with ``vmap``; what fixes shapes or
code paths (a user's function, periodicity) is static.

``r`` may be a single position of shape (2,) or a batch of shape (..., 2); the result has the
same shape.

Constructors:
    linear(k): the linear flow f = (k x, 0).
    shear(k): the shear (Poiseuille) flow f = (k (1 - y^2), 0).
    taylor_green(speed, cell): the Taylor-Green vortex array.
    lamb_oseen(circulation, core_radius, center): a Lamb-Oseen vortex.
    cylinder(speed, radius, center): potential flow past a cylinder.
    double_gyre(A, epsilon, omega): the unsteady double gyre.
    grf(alpha, k, seed): the force -k grad U of a Gaussian random potential U.
    from_grid(fx, fy, x, y, t=None): a field sampled on a regular grid (PIV or CFD data),
        steady or a series of snapshots at times t.
    from_potential(U, x, y): the force -k grad U of a potential sampled on a regular grid.
    from_callable(fn, params): any jittable function of r (and of the time, and of a
        parameter pytree).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, ClassVar, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.ndimage import map_coordinates

from apnjax import _checks
from apnjax._pytree import pytree_dataclass, static

Array = jax.Array

# Derivatives of a gridded potential: per unit length of the domain, or per grid node.
GRADIENT_UNITS = ("length", "node")


class Field:
    """Base class of all fields: ``field(r, t=0.0)`` returns f(r, t) with the shape of ``r``.

    A steady field (``steady`` true, the default) ignores ``t``, so that integrating it costs
    nothing for the time (the time is dead code that ``jit`` removes). An unsteady field
    reads it; ``t`` is the time since the episode (or path) started.
    """

    steady: ClassVar[bool] = True

    def __call__(self, r: Array, t=0.0) -> Array:
        raise NotImplementedError

    def time_range(self) -> tuple[float, float] | None:
        """The times the field is defined for: (t_first, t_last) of a gridded time series,
        None where every time is (analytic fields, steady fields)."""
        return None

    def resolution(self) -> Resolution | None:
        """The scale on which the field varies, for choosing integration steps.

        Returns:
            A ``Resolution`` for fields known on a grid; None for analytic fields, which are
            smooth on every scale (and for user callables, whose scale is unknown).
        """
        return None


class Resolution(NamedTuple):
    """The scales of a gridded field that an integrator must resolve.

    Attributes:
        spacing: the smallest node spacing.
        max_speed: the largest |f| over the nodes, the factor k included (bilinear
            interpolation never exceeds it).
    """

    spacing: float
    max_speed: float


def _grid_resolution(values, spacing, k, component_axis: int) -> Resolution | None:
    """The smallest node spacing and the largest k |f| over gridded values whose
    ``component_axis`` holds (f_x, f_y); None if any of them is traced."""
    values, spacing, k = (_checks.concrete(v) for v in (values, spacing, k))
    if values is None or spacing is None or k is None:
        return None
    fx, fy = np.moveaxis(values.astype(np.float64), component_axis, 0)
    return Resolution(spacing=float(np.min(spacing)),
                      max_speed=float(np.max(np.abs(k)) * np.hypot(fx, fy).max()))


def _node_coordinates(shape, lower, spacing) -> tuple[Array, Array]:
    nx, ny = shape
    lower, spacing = jnp.asarray(lower), jnp.asarray(spacing)
    return lower[0] + spacing[0] * jnp.arange(nx), lower[1] + spacing[1] * jnp.arange(ny)


def _components(fx: Array, fy: Array) -> Array:
    return jnp.stack(jnp.broadcast_arrays(fx, fy), axis=-1)


@pytree_dataclass
class LinearFlow(Field):
    """The linear flow f(r) = (k x, 0).

    Attributes:
        k: strength (shear rate) in units of v0 per unit length.
    """

    k: Any

    def __call__(self, r: Array, t=0.0) -> Array:
        r = jnp.asarray(r)
        return _components(self.k * r[..., 0], jnp.zeros_like(r[..., 1]))


@pytree_dataclass
class ShearFlow(Field):
    """The plane Poiseuille (shear) flow f(r) = (k (1 - y^2), 0), walls at y = +-1.

    Attributes:
        k: centre-line speed in units of v0 (negative: the flow runs towards -x).
    """

    k: Any

    def __call__(self, r: Array, t=0.0) -> Array:
        r = jnp.asarray(r)
        return _components(self.k * (1.0 - r[..., 1] ** 2), jnp.zeros_like(r[..., 0]))


@pytree_dataclass
class TaylorGreenFlow(Field):
    """The Taylor-Green vortex array u = U sin(pi x / L) cos(pi y / L),
    v = -U cos(pi x / L) sin(pi y / L): counter-rotating vortices in square cells of side L.

    Attributes:
        speed: U, the largest speed (in units of v0).
        cell: L, the side of one vortex cell.
    """

    speed: Any
    cell: Any

    def __call__(self, r: Array, t=0.0) -> Array:
        r = jnp.asarray(r)
        phase_x, phase_y = jnp.pi * r[..., 0] / self.cell, jnp.pi * r[..., 1] / self.cell
        return _components(self.speed * jnp.sin(phase_x) * jnp.cos(phase_y),
                           -self.speed * jnp.cos(phase_x) * jnp.sin(phase_y))


@pytree_dataclass
class LambOseenVortex(Field):
    """A Lamb-Oseen vortex: azimuthal speed Gamma / (2 pi r) (1 - exp(-r^2 / a^2)) about a
    centre, counter-clockwise for Gamma > 0; a rigid rotation in the core, a point vortex
    far from it.

    Attributes:
        circulation: Gamma.
        core_radius: a, the core's radius (> 0).
        center: (2,) the vortex's centre.
    """

    circulation: Any
    core_radius: Any
    center: Any

    def __call__(self, r: Array, t=0.0) -> Array:
        offset = jnp.asarray(r) - jnp.asarray(self.center)
        squared = jnp.sum(offset**2, axis=-1)
        # Gamma (1 - e^{-s}) / (2 pi s) with s = rho^2 / a^2, written to stay finite at rho = 0.
        scaled = squared / self.core_radius**2
        factor = jnp.where(scaled > 1e-6, -jnp.expm1(-scaled) / jnp.maximum(scaled, 1e-6),
                           1.0 - scaled / 2)
        swirl = self.circulation / (2 * jnp.pi * self.core_radius**2) * factor
        return _components(-swirl * offset[..., 1], swirl * offset[..., 0])


@pytree_dataclass
class CylinderFlow(Field):
    """Potential flow past a cylinder, uniform speed U along +x far away:
    u - i v = U (1 - a^2 / z^2) with z = (x - x_c) + i (y - y_c). Inside the cylinder the
    formula continues (a mirror flow); keep paths outside, e.g. with the domain.

    Attributes:
        speed: U, the far-field speed along +x.
        radius: a, the cylinder's radius (> 0).
        center: (2,) the cylinder's centre.
    """

    speed: Any
    radius: Any
    center: Any

    def __call__(self, r: Array, t=0.0) -> Array:
        offset = jnp.asarray(r) - jnp.asarray(self.center)
        x, y = offset[..., 0], offset[..., 1]
        squared = jnp.maximum(x**2 + y**2, 1e-30)
        # Re(a^2 / z^2) = a^2 (x^2 - y^2) / |z|^4, Im(a^2 / z^2) = -2 a^2 x y / |z|^4.
        ratio = self.radius**2 / squared**2
        return _components(self.speed * (1.0 - ratio * (x**2 - y**2)),
                           -self.speed * ratio * 2.0 * x * y)


@pytree_dataclass
class GridField(Field):
    """A field known at the nodes of a regular grid, bilinearly interpolated in between.

    The value at r is ``k`` times the bilinear interpolation of ``values`` (node (i, j) sits at
    ``lower + (i, j) * spacing``). Outside the grid the field is periodic when ``periodic``
    is true, and otherwise continues with the value of the nearest edge node.

    Attributes:
        values: array (2, nx, ny) of the field at the nodes, before the factor ``k``;
            ``values[0]`` is f_x, ``values[1]`` is f_y, indexed [i_x, i_y].
        lower: array (2,), the position of node (0, 0).
        spacing: array (2,), the node spacing in x and y (> 0).
        k: overall strength multiplying ``values``.
        potential: optional array (nx, ny): the potential U with values = -grad U, kept for
            plots (None for flows).
        periodic: whether the grid tiles the plane periodically (a GRF does).
    """

    values: Any
    lower: Any
    spacing: Any
    k: Any = 1.0
    potential: Any = None
    periodic: bool = static(default=False)

    def __post_init__(self):
        values = _checks.concrete(self.values)
        if values is not None:
            if values.ndim != 3 or values.shape[0] != 2 or min(values.shape[1:]) < 2:
                raise ValueError(
                    "GridField.values must have shape (2, nx, ny) with nx, ny >= 2, "
                    f"got {values.shape}"
                )
            _checks.finite("GridField.values", values)
            potential = _checks.concrete(self.potential)
            if potential is not None and potential.shape != values.shape[1:]:
                raise ValueError(
                    f"GridField.potential must have shape {values.shape[1:]} like the values, "
                    f"got {potential.shape}"
                )
        _checks.positive("GridField.spacing", self.spacing)
        _checks.finite("GridField.lower", self.lower)
        _checks.finite("GridField.k", self.k)

    @property
    def shape(self) -> tuple[int, int]:
        """The number of nodes (nx, ny)."""
        return tuple(np.shape(self.values)[1:])

    def resolution(self) -> Resolution | None:
        """The node spacing and the largest |f| on the nodes (None if values are traced)."""
        return _grid_resolution(self.values, self.spacing, self.k, component_axis=0)

    def node_coordinates(self) -> tuple[Array, Array]:
        """Returns the 1-D node coordinates (x of shape (nx,), y of shape (ny,))."""
        return _node_coordinates(self.shape, self.lower, self.spacing)

    def _interpolate(self, grid: Array, r: Array) -> Array:
        coordinates = (r - jnp.asarray(self.lower)) / jnp.asarray(self.spacing)
        mode = "wrap" if self.periodic else "nearest"
        return map_coordinates(
            grid, [coordinates[..., 0], coordinates[..., 1]], order=1, mode=mode
        )

    def __call__(self, r: Array, t=0.0) -> Array:
        r = jnp.asarray(r)
        values = jnp.asarray(self.values)
        return self.k * _components(
            self._interpolate(values[0], r), self._interpolate(values[1], r)
        )

    def potential_at(self, r: Array) -> Array:
        """Interpolates ``k`` times the stored potential at r (shape (2,) or (..., 2))."""
        if self.potential is None:
            raise ValueError("this GridField has no potential (it was made from field values)")
        return self.k * self._interpolate(jnp.asarray(self.potential), jnp.asarray(r))


@pytree_dataclass
class CallableField(Field):
    """A field given by a user's jittable function.

    Attributes:
        fn: ``fn(r)`` or, when ``params`` is not None, ``fn(r, params)``, taking one position
            of shape (2,) and returning f(r) of shape (2,); with ``time_dependent``,
            ``fn(r, t)`` or ``fn(r, t, params)``. Static: a new function compiles anew.
        params: a pytree of parameters (vmappable, e.g. a strength to sweep), or None.
        time_dependent: whether ``fn`` takes the time (static).
    """

    fn: Callable = static()
    params: Any = None
    time_dependent: bool = static(default=False)

    @property
    def steady(self) -> bool:
        return not self.time_dependent

    def _single(self, r: Array, t=0.0) -> Array:
        arguments = (r, t) if self.time_dependent else (r,)
        if self.params is not None:
            arguments += (self.params,)
        return self.fn(*arguments)

    def __call__(self, r: Array, t=0.0) -> Array:
        r = jnp.asarray(r)
        if r.ndim == 1:
            return self._single(r, t)
        flat = r.reshape(-1, 2)
        return jax.vmap(self._single, in_axes=(0, None))(flat, t).reshape(r.shape)


@pytree_dataclass
class DoubleGyreFlow(Field):
    """The periodically forced double gyre (Shadden, Lekien & Marsden 2005) on [0, 2] x [0, 1]:
    the stream function psi = A sin(pi g(x, t)) sin(pi y) with
    g = epsilon sin(omega t) x^2 + (1 - 2 epsilon sin(omega t)) x, u = -dpsi/dy, v = dpsi/dx.
    Two counter-rotating gyres whose dividing line x = 1 + epsilon sin(omega t) sways.

    Attributes:
        amplitude: A, the velocity scale (the largest speed is pi A at epsilon = 0).
        epsilon: the sway's amplitude.
        omega: its angular frequency.
    """

    steady: ClassVar[bool] = False

    amplitude: Any
    epsilon: Any
    omega: Any

    def __call__(self, r: Array, t=0.0) -> Array:
        r = jnp.asarray(r)
        x, y = r[..., 0], r[..., 1]
        a = self.epsilon * jnp.sin(self.omega * t)
        g = a * x**2 + (1.0 - 2.0 * a) * x
        dg_dx = 2.0 * a * x + 1.0 - 2.0 * a
        swirl = jnp.pi * self.amplitude
        return _components(-swirl * jnp.sin(jnp.pi * g) * jnp.cos(jnp.pi * y),
                           swirl * jnp.cos(jnp.pi * g) * jnp.sin(jnp.pi * y) * dg_dx)


@pytree_dataclass
class GridSeries(Field):
    """A field known at the nodes of a regular grid at a sequence of times (CFD snapshots),
    interpolated linearly in time and bilinearly in space.

    Between snapshots the value is the linear blend of the two around ``t``; before the first
    and after the last it holds the nearest snapshot when ``t`` is traced, and a concrete
    ``t`` outside ``time_range()`` is a ``ValueError`` (environments and solvers check their
    horizon against it before tracing).

    Attributes:
        values: array (nt, 2, nx, ny): ``values[n]`` is the snapshot at ``times[n]``, laid out
            as ``GridField.values``.
        times: array (nt,), strictly increasing.
        lower, spacing, k, periodic: as ``GridField`` (periodic in space only).
    """

    steady: ClassVar[bool] = False

    values: Any
    times: Any
    lower: Any
    spacing: Any
    k: Any = 1.0
    periodic: bool = static(default=False)

    def __post_init__(self):
        values, times = _checks.concrete(self.values), _checks.concrete(self.times)
        if values is not None:
            if values.ndim != 4 or values.shape[1] != 2 or min(values.shape[2:]) < 2:
                raise ValueError("GridSeries.values must have shape (nt, 2, nx, ny) with "
                                 f"nx, ny >= 2, got {values.shape}")
            _checks.finite("GridSeries.values", values)
        if times is not None:
            _check_times(times, None if values is None else values.shape[0])
        _checks.positive("GridSeries.spacing", self.spacing)
        _checks.finite("GridSeries.lower", self.lower)
        _checks.finite("GridSeries.k", self.k)

    @property
    def shape(self) -> tuple[int, int]:
        """The number of nodes (nx, ny) of one snapshot."""
        return tuple(np.shape(self.values)[2:])

    def time_range(self) -> tuple[float, float] | None:
        times = _checks.concrete(self.times)
        return None if times is None else (float(times[0]), float(times[-1]))

    def resolution(self) -> Resolution | None:
        """The node spacing and the largest |f| over all snapshots (None if traced)."""
        return _grid_resolution(self.values, self.spacing, self.k, component_axis=1)

    def node_coordinates(self) -> tuple[Array, Array]:
        """Returns the 1-D node coordinates (x of shape (nx,), y of shape (ny,))."""
        return _node_coordinates(self.shape, self.lower, self.spacing)

    def _time_coordinate(self, t) -> Array:
        """The fractional snapshot index of time t, clipped to the series."""
        times = jnp.asarray(self.times)
        t = jnp.clip(jnp.asarray(t, times.dtype), times[0], times[-1])
        before = jnp.clip(jnp.searchsorted(times, t, side="right") - 1, 0, times.shape[0] - 2)
        blend = (t - times[before]) / (times[before + 1] - times[before])
        return before + jnp.clip(blend, 0.0, 1.0)

    def __call__(self, r: Array, t=0.0) -> Array:
        concrete_t, window = _checks.concrete(t), self.time_range()
        if concrete_t is not None and window is not None:
            low, high = float(np.min(concrete_t)), float(np.max(concrete_t))
            if low < window[0] or high > window[1]:
                raise ValueError(f"t = {low if low < window[0] else high:g} lies outside the "
                                 f"series' times [{window[0]:g}, {window[1]:g}]")
        r = jnp.asarray(r)
        values = jnp.asarray(self.values)
        coordinates = (r - jnp.asarray(self.lower)) / jnp.asarray(self.spacing)
        frame = jnp.broadcast_to(self._time_coordinate(t), coordinates.shape[:-1])
        # Trilinear in (snapshot, x, y) is linear in time times bilinear in space; the time
        # coordinate is clipped into the series, so "wrap" only ever wraps space.
        mode = "wrap" if self.periodic else "nearest"

        def component(grid):
            return map_coordinates(grid, [frame, coordinates[..., 0], coordinates[..., 1]],
                                   order=1, mode=mode)

        return self.k * _components(component(values[:, 0]), component(values[:, 1]))


def _check_times(times, count) -> None:
    times = np.asarray(times, dtype=np.float64)
    if times.ndim != 1 or times.size < 2:
        raise ValueError(f"t must be a 1-D array of at least 2 snapshot times, got shape "
                         f"{times.shape}")
    _checks.finite("t", times)
    if not np.all(np.diff(times) > 0):
        where = int(np.argmin(np.diff(times)))
        raise ValueError(f"t must be strictly increasing; t[{where + 1}] = {times[where + 1]:g} "
                         f"follows t[{where}] = {times[where]:g}")
    if count is not None and count != times.size:
        raise ValueError(f"t has {times.size} times but the data {count} snapshots")


def linear(k: float) -> LinearFlow:
    """The linear flow f = (k x, 0) of the paper (Fig. 3a, b).

    Args:
        k: strength in units of v0 per unit length (any real number).

    Returns:
        A ``LinearFlow``.
    """
    _checks.finite("k", k)
    return LinearFlow(k=k)


def shear(k: float) -> ShearFlow:
    """The shear flow f = (k (1 - y^2), 0) of the paper (Fig. 3c, d).

    Args:
        k: centre-line speed in units of v0 (the paper uses k < 0).

    Returns:
        A ``ShearFlow``.
    """
    _checks.finite("k", k)
    return ShearFlow(k=k)


def taylor_green(speed: float, cell: float = 1.0) -> TaylorGreenFlow:
    """The Taylor-Green vortex array (the classic of flow-navigation benchmarks).

    Args:
        speed: U, the largest flow speed (in units of v0; any real number).
        cell: L, the side of one vortex cell (> 0).

    Returns:
        A ``TaylorGreenFlow``.
    """
    _checks.finite("speed", speed)
    _checks.positive("cell", cell)
    return TaylorGreenFlow(speed=speed, cell=cell)


def lamb_oseen(circulation: float, core_radius: float, center=(0.0, 0.0)) -> LambOseenVortex:
    """A Lamb-Oseen vortex (a viscous vortex: finite speed in its core).

    Args:
        circulation: Gamma (> 0 counter-clockwise; any real number).
        core_radius: a, the core's radius (> 0); the largest speed, about 0.10 Gamma / a,
            is reached at about 1.12 a.
        center: (x, y) of the vortex.

    Returns:
        A ``LambOseenVortex``.
    """
    _checks.finite("circulation", circulation)
    _checks.positive("core_radius", core_radius)
    return LambOseenVortex(circulation=circulation, core_radius=core_radius,
                           center=_point("center", center))


def cylinder(speed: float, radius: float, center=(0.0, 0.0)) -> CylinderFlow:
    """Potential flow past a cylinder, uniform along +x far from it.

    Args:
        speed: U, the far-field speed (any real number; negative: towards -x).
        radius: a, the cylinder's radius (> 0); the speed reaches 2 |U| at its poles.
        center: (x, y) of the cylinder.

    Returns:
        A ``CylinderFlow``.
    """
    _checks.finite("speed", speed)
    _checks.positive("radius", radius)
    return CylinderFlow(speed=speed, radius=radius, center=_point("center", center))


# The name the field's peers use for a single vortex.
vortex = lamb_oseen


def double_gyre(A: float = 0.1, epsilon: float = 0.25, omega: float = 2 * np.pi / 10
                ) -> DoubleGyreFlow:
    """The time-periodic double gyre of Shadden et al. (2005), the classic unsteady flow.

    Defined on [0, 2] x [0, 1] (its walls are streamlines); the defaults are Shadden's.

    Args:
        A: velocity amplitude (any real number; the largest speed is about pi A).
        epsilon: amplitude of the dividing line's sway (>= 0; 0 is the steady double gyre).
        omega: angular frequency of the sway (any real number).

    Returns:
        A ``DoubleGyreFlow`` (unsteady: call it as ``field(r, t)``).
    """
    _checks.finite("A", A)
    _checks.non_negative("epsilon", epsilon)
    _checks.finite("omega", omega)
    return DoubleGyreFlow(amplitude=A, epsilon=epsilon, omega=omega)


def _point(name: str, value) -> tuple[float, float]:
    point = np.asarray(value, dtype=np.float64)
    if point.shape != (2,):
        raise ValueError(f"{name} must be a point (x, y), got {value!r}")
    _checks.finite(name, point)
    return float(point[0]), float(point[1])


def _node_axes(x, y) -> tuple[np.ndarray, np.ndarray]:
    axes = []
    for name, coordinate in (("x", x), ("y", y)):
        coordinate = np.asarray(coordinate, dtype=np.float64)
        if coordinate.ndim != 1 or coordinate.size < 2:
            raise ValueError(
                f"{name} must be a 1-D array of at least 2 node coordinates, "
                f"got shape {coordinate.shape}"
            )
        _checks.finite(name, coordinate)
        steps = np.diff(coordinate)
        if not np.all(steps > 0) or not np.allclose(steps, steps[0], rtol=1e-6, atol=0):
            raise ValueError(f"{name} must be strictly increasing with uniform spacing")
        axes.append(coordinate)
    return axes[0], axes[1]


def _grid_arrays(names, arrays, x, y) -> list[np.ndarray]:
    expected = (len(x), len(y))
    out = []
    for name, array in zip(names, arrays, strict=True):
        array = np.asarray(array, dtype=np.float64)
        if array.shape != expected:
            raise ValueError(
                f"{name} must have shape (len(x), len(y)) = {expected} (indexing [i_x, i_y], "
                f"i.e. meshgrid(x, y, indexing='ij')), got {array.shape}"
            )
        _checks.finite(name, array)
        out.append(array)
    return out


def from_grid(fx, fy, x, y, *, t=None, k: float = 1.0, periodic: bool = False
              ) -> GridField | GridSeries:
    """A field sampled on a regular grid, e.g. PIV or CFD velocity data, steady or a time
    series of snapshots.

    Args:
        fx: array (len(x), len(y)) of f_x at the nodes, indexed [i_x, i_y]; with ``t``, an
            array (len(t), len(x), len(y)) of snapshots.
        fy: f_y, shaped like ``fx``.
        x: 1-D increasing, uniformly spaced node coordinates along x (at least 2).
        y: 1-D increasing, uniformly spaced node coordinates along y (at least 2).
        t: optional 1-D strictly increasing snapshot times (at least 2; any spacing).
        k: factor multiplying the data (vmappable).
        periodic: treat the data as one period of a periodic field in space (then the node
            after the last one is the first one again).

    Returns:
        A ``GridField`` interpolating the data bilinearly, or with ``t`` a ``GridSeries``
        interpolating linearly in time as well.

    Raises:
        ValueError: mismatched shapes, non-uniform coordinates, times not increasing, or
            NaN/inf in the data.
    """
    x, y = _node_axes(x, y)
    _checks.finite("k", k)
    lower = jnp.asarray([x[0], y[0]], dtype=jnp.float32)
    spacing = jnp.asarray([x[1] - x[0], y[1] - y[0]], dtype=jnp.float32)
    if t is None:
        fx, fy = _grid_arrays(("fx", "fy"), (fx, fy), x, y)
        return GridField(values=jnp.asarray(np.stack([fx, fy]), dtype=jnp.float32),
                         lower=lower, spacing=spacing, k=k, periodic=periodic)
    times = np.asarray(t, dtype=np.float64)
    _check_times(times, None)
    snapshots = []
    for name, series in (("fx", fx), ("fy", fy)):
        series = np.asarray(series, dtype=np.float64)
        if series.ndim != 3 or series.shape[0] != times.size:
            raise ValueError(f"{name} must have shape (len(t), len(x), len(y)) = "
                             f"{(times.size, len(x), len(y))} with t given, got {series.shape}")
        snapshots.append(_grid_arrays([f"{name}[{n}]" for n in range(len(series))],
                                      series, x, y))
    return GridSeries(values=jnp.asarray(np.stack(snapshots, axis=1), dtype=jnp.float32),
                      times=jnp.asarray(times, dtype=jnp.float32), lower=lower,
                      spacing=spacing, k=k, periodic=periodic)


def _minus_gradient(potential: np.ndarray, spacing, periodic: bool) -> np.ndarray:
    """-grad U by second-order central differences (one-sided at open edges)."""
    if periodic:
        return -np.stack(
            [
                (np.roll(potential, -1, axis) - np.roll(potential, 1, axis)) / (2 * step)
                for axis, step in enumerate(spacing)
            ]
        )
    return -np.stack(np.gradient(potential, *spacing, edge_order=2))


def from_potential(
    potential,
    x,
    y,
    *,
    k: float = 1.0,
    periodic: bool = False,
    gradient_units: str = "length",
) -> GridField:
    """The force f = -k grad U of a potential U sampled on a regular grid.

    Args:
        potential: array (len(x), len(y)) of U at the nodes, indexed [i_x, i_y].
        x: 1-D increasing, uniformly spaced node coordinates along x.
        y: 1-D increasing, uniformly spaced node coordinates along y.
        k: force strength (vmappable).
        periodic: the potential is one period of a periodic function (central differences
            wrap around; interpolation wraps too).
        gradient_units: ``"length"`` takes derivatives per unit length of the domain (the
            physical force); ``"node"`` takes them per grid node (differences of neighbouring
            values), which is weaker by the node spacing.

    Returns:
        A ``GridField`` that keeps ``potential`` for plotting.
    """
    _checks.one_of("gradient_units", gradient_units, GRADIENT_UNITS)
    x, y = _node_axes(x, y)
    (potential,) = _grid_arrays(("potential",), (potential,), x, y)
    _checks.finite("k", k)
    spacing = np.array([x[1] - x[0], y[1] - y[0]])
    derivative_spacing = spacing if gradient_units == "length" else np.ones(2)
    force = _minus_gradient(potential, derivative_spacing, periodic)
    return GridField(
        values=jnp.asarray(force, dtype=jnp.float32),
        lower=jnp.asarray([x[0], y[0]], dtype=jnp.float32),
        spacing=jnp.asarray(spacing, dtype=jnp.float32),
        k=k,
        potential=jnp.asarray(potential, dtype=jnp.float32),
        periodic=periodic,
    )


def from_file(path, *, k: float = 1.0, periodic: bool = False) -> GridField:
    """A gridded field from a ``.npz`` file: ``fx, fy, x, y`` (a flow or force, as
    ``from_grid``) or ``U, x, y`` (a potential, f = -k grad U per unit length, as
    ``from_potential``).

    Raises:
        ValueError: the file is missing or not an ``.npz`` archive, lacks an array, or its
            arrays do not fit together (the message names the file and the array).
    """
    name = str(path)
    try:
        with np.load(path, allow_pickle=False) as archive:
            arrays = {key: np.asarray(archive[key]) for key in archive.files}
    except (OSError, ValueError) as error:
        raise ValueError(f"{name}: not a readable .npz file of field arrays ({error})") from error
    missing = [key for key in ("x", "y") if key not in arrays]
    if "U" in arrays:
        kind, needed = "potential", ("U",)
    else:
        kind, needed = "flow", ("fx", "fy")
        missing += [key for key in needed if key not in arrays]
    if missing:
        raise ValueError(f"{name}: missing array(s) {', '.join(missing)}; a field file holds "
                         f"fx, fy, x, y (a flow or force) or U, x, y (a potential); found "
                         f"{', '.join(sorted(arrays)) or 'none'}")
    try:
        if kind == "potential":
            return from_potential(arrays["U"], arrays["x"], arrays["y"], k=k, periodic=periodic)
        return from_grid(arrays["fx"], arrays["fy"], arrays["x"], arrays["y"], k=k,
                         periodic=periodic)
    except ValueError as error:
        raise ValueError(f"{name}: {error}") from error


def gaussian_random_potential(alpha: float, seed: int, n: int = 500) -> np.ndarray:
    """A periodic Gaussian random potential on an n x n grid, rescaled to [-1, 1].

    The SI's recipe: white Gaussian noise, Fourier transformed, multiplied by the square root
    of the power spectrum P(q) ~ q^-alpha (the q = 0 mode removed), transformed back, and
    rescaled affinely so that its minimum is -1 and its maximum +1.

    Args:
        alpha: spectral exponent (> 0); larger alpha gives smoother potentials.
        seed: integer seed of NumPy's default generator; the same seed gives the same
            potential on every machine.
        n: nodes per side (>= 2).

    Returns:
        A float64 array (n, n), indexed [i_x, i_y].
    """
    _checks.positive("alpha", alpha)
    _checks.integer_at_least("seed", seed, 0)
    _checks.integer_at_least("n", n, 2)
    noise = np.random.default_rng(seed).standard_normal((n, n))
    frequency = np.fft.fftfreq(n)
    q = np.hypot(frequency[:, None], frequency[None, :])
    amplitude = np.zeros_like(q)
    amplitude[q > 0] = q[q > 0] ** (-alpha / 2.0)
    potential = np.real(np.fft.ifft2(np.fft.fft2(noise) * amplitude))
    low, high = potential.min(), potential.max()
    return 2.0 * (potential - low) / (high - low) - 1.0


def grf(
    alpha: float,
    k: float,
    seed: int,
    n: int = 500,
    domain: tuple[float, float, float, float] = (0.0, 10.0, 0.0, 10.0),
    gradient_units: str = "length",
) -> GridField:
    """The force f = -k grad U of a Gaussian random potential, as in the paper (Fig. 3e, f).

    U is made by ``gaussian_random_potential(alpha, seed, n)`` and laid periodically over the
    domain: node (i, j) sits at (x_min + i Lx / n, y_min + j Ly / n), so the n nodes span one
    period. The force is taken by central finite differences.

    Args:
        alpha: spectral exponent of the power spectrum ~ q^-alpha (paper: 2 and 4).
        k: force strength (vmappable).
        seed: integer seed; the same seed gives the same potential.
        n: nodes per side (paper: 500).
        domain: (x_min, x_max, y_min, y_max) covered by one period.
        gradient_units: ``"length"`` (default; the physical force -k dU/dx) or ``"node"``
            (differences per node, weaker by the spacing Lx / n). The SI does not say which it
            used; see ``from_potential``.

    Returns:
        A periodic ``GridField`` whose ``potential`` holds U in [-1, 1].
    """
    x_min, x_max, y_min, y_max = (float(v) for v in domain)
    if not (x_max > x_min and y_max > y_min):
        raise ValueError(
            f"domain must be (x_min, x_max, y_min, y_max) with max > min, got {domain}"
        )
    potential = gaussian_random_potential(alpha, seed, n)
    x = x_min + (x_max - x_min) / n * np.arange(n)
    y = y_min + (y_max - y_min) / n * np.arange(n)
    return from_potential(
        potential, x, y, k=k, periodic=True, gradient_units=gradient_units
    )


def from_callable(fn: Callable, params: Any = None, *, time_dependent: bool = False
                  ) -> CallableField:
    """A field from any jittable function.

    Args:
        fn: ``fn(r)`` (or ``fn(r, params)`` when ``params`` is given) mapping a position of
            shape (2,) to f(r) of shape (2,), written with ``jax.numpy``; with
            ``time_dependent``, ``fn(r, t)`` (or ``fn(r, t, params)``), t a scalar time.
        params: optional pytree of parameters passed to ``fn`` (vmappable).
        time_dependent: whether ``fn`` takes the time (an unsteady field).

    Returns:
        A ``CallableField``.

    Raises:
        TypeError: ``fn`` is not callable or does not return an array of shape (2,).
    """
    if not callable(fn):
        raise TypeError(f"fn must be callable, got {type(fn).__name__}")
    if not isinstance(time_dependent, bool):
        raise TypeError(f"time_dependent must be a bool, got {type(time_dependent).__name__}")
    field = CallableField(fn=fn, params=params, time_dependent=time_dependent)
    signature = "(r, t)" if time_dependent else "(r)"
    try:
        out = jax.eval_shape(field._single, jax.ShapeDtypeStruct((2,), jnp.float32),
                             jax.ShapeDtypeStruct((), jnp.float32))
    except Exception as error:  # the user's function failed to trace: say where
        message = f"fn{signature} could not be evaluated on a position of shape (2,): {error}"
        raise TypeError(message) from error
    shape = getattr(out, "shape", out)
    if shape != (2,):
        raise TypeError(f"fn must return an array of shape (2,), got {shape}")
    return field
