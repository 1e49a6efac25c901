"""Exact minimum-time paths for the linear and the shear flow (Zermelo's navigation problem).

Along a time-optimal path the heading psi obeys Zermelo's law, which for a flow (u(r), 0)
along x reads dpsi/dt = sin psi cos psi du/dx - cos^2 psi du/dy. Its first integrals are

    linear flow (k x, 0):          tan psi(t) = tan psi0 e^{k t},
                                   sin psi / (v0 + k x cos psi) is constant;
    shear flow (k (1 - y^2), 0):   v0 / cos psi + u(y) is constant.

Every extremal is fixed by its initial heading psi0, so a point target is a root-finding
problem in psi0 alone: follow each extremal until it crosses the target's line y = y_target
and bracket the heading at which it crosses at the target (scipy's ``brentq``). Several
extremals can reach the target (at different crossings of that line); the fastest is the
optimum. A ball target is the minimum, over psi0, of the time an extremal first enters it.

The linear flow's extremals are closed forms; the shear flow's are integrated with
``scipy.integrate.solve_ivp`` (DOP853, tolerances 1e-12) after a vectorised RK4 scan that
finds the brackets.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import brentq, minimize_scalar

from apnjax import _checks
from apnjax.fields import LinearFlow, ShearFlow

_ODE_TOLERANCE = 1e-12
# Headings scanned for brackets: clustered at the ends of the linear flow's interval, where
# the extremals turn fastest.
_EDGE_FRACTIONS = np.logspace(-13, -1, 160)
_SHEAR_SCAN_HEADINGS = 720
_SHEAR_SCAN_STEPS = 2000  # at least
_SCAN_STEP_LENGTH = 0.005  # at most, in units of the channel's half-width
_BALL_SCAN_HEADINGS = 721
_BOUNDARY_ANGLES = 16  # boundary points scanned when the ball scan finds no extremal
_ENTRY_REFINEMENTS = 3  # coarse local minima of the entry time refined per ball solve
_LARGEST_EXPONENT = 700.0  # e^700 ~ 1e304: the largest growth of the linear flow held


class ExactSolution(NamedTuple):
    """A minimum-time path.

    Attributes:
        time: the minimum travel time T* (inf if the target cannot be reached).
        path: (n, 2) positions at ``times``; the first is the start and the last the arrival
            point (the target itself for a point target). Empty (0, 2) if unreachable.
        reachable: whether the target can be reached.
        initial_heading: psi0 in radians (nan if unreachable).
        headings: (n,) optimal heading psi at ``times`` (radians).
        times: (n,) sample times, from 0 to T* inclusive.
    """

    time: float
    path: np.ndarray
    reachable: bool
    initial_heading: float
    headings: np.ndarray
    times: np.ndarray


class _NoCrossing(Exception):
    """The extremal does not make the requested crossing of the target line."""


def _unreachable() -> ExactSolution:
    empty = np.zeros((0,))
    return ExactSolution(math.inf, np.zeros((0, 2)), False, math.nan, empty, empty)


class _LinearRays:
    """The extremals of the linear flow (k x, 0), k != 0, in closed form."""

    # x at the crossing is continuous in psi0: every sign change brackets a root, however
    # ill-conditioned (x grows like e^{k T}).
    continuous = True

    def __init__(self, k: float, v0: float, start: np.ndarray, target: np.ndarray):
        self.k, self.v0, self.start, self.target = k, v0, start, target
        if k * abs(target[1] - start[1]) / v0 > _LARGEST_EXPONENT:
            raise ValueError(
                "k |target_y - start_y| / v0 must be <= 700 for the linear flow with k > 0: "
                "the optimal path's x would grow like e^(k T) beyond floating point"
            )

    def states(self, psi0, t):
        """Positions (..., 2) and headings (...) at times t; psi0 and t broadcast."""
        k, v0 = self.k, self.v0
        c0, s0 = np.cos(psi0), np.sin(psi0)
        growth = np.exp(k * t)
        norm = np.hypot(c0, s0 * growth)
        # Written without differences of large numbers so psi0 -> +-pi/2 and small k t hold.
        x = growth * self.start[0] + v0 * c0 * np.expm1(2 * k * t) / (k * (growth + norm))
        log_ratio = np.log1p(
            (s0**2 * np.expm1(2 * k * t) / (norm + 1) + np.abs(s0) * np.expm1(k * t))
            / (1 + np.abs(s0))
        )
        y = self.start[1] + v0 / k * np.sign(s0) * log_ratio
        return np.stack(np.broadcast_arrays(x, y), axis=-1), np.arctan2(s0 * growth, c0)

    def scan_headings(self) -> np.ndarray:
        rise = self.target[1] - self.start[1]
        if rise == 0:
            return np.zeros((0,))
        # For k < 0 the heading turns towards the x axis and the rise saturates:
        # only |sin psi0| > tanh(|k rise| / v0) reach the target's height.
        lowest = math.asin(math.tanh(abs(self.k * rise) / self.v0)) if self.k < 0 else 0.0
        fractions = np.concatenate(
            [_EDGE_FRACTIONS, np.linspace(0.1, 0.9, 801), 1 - _EDGE_FRACTIONS[::-1]]
        )
        return math.copysign(1.0, rise) * (lowest + (math.pi - 2 * lowest) * fractions)

    def crossings(self, psi0) -> tuple[np.ndarray, np.ndarray]:
        """Time and x of the extremals' crossing of y = y_target: arrays (n, 1), nan if none."""
        psi0 = np.atleast_1d(np.asarray(psi0, dtype=np.float64))
        k, v0 = self.k, self.v0
        c0, s0 = np.cos(psi0), np.sin(psi0)
        rise = self.target[1] - self.start[1]
        kappa = k * abs(rise) / v0
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            # e^{k T} from the closed form of y(T) = y_target (inf: too far to represent).
            growth_minus_one = 2 * np.sinh(kappa / 2) ** 2 + np.sinh(kappa) / np.abs(s0)
            ok = (np.sign(s0) == np.sign(rise)) & (growth_minus_one > -1)
            growth = 1 + growth_minus_one
            time = np.log1p(growth_minus_one) / k
            norm = np.hypot(c0, s0 * growth)
            x = growth * self.start[0] + v0 * c0 * growth_minus_one * (growth + 1) / (
                k * (growth + norm)
            )
        return np.where(ok, time, np.nan)[:, None], np.where(ok, x, np.nan)[:, None]

    def crossing(self, psi0: float, index: int) -> tuple[float, float]:
        time, x = self.crossings(psi0)
        if index != 0 or not np.isfinite(x[0, 0]):
            raise _NoCrossing
        return float(time[0, 0]), float(x[0, 0])

    def horizontal_candidates(self):
        """(T, psi0) of the horizontal extremals psi = 0, pi that reach a target at y_start."""
        if self.target[1] != self.start[1]:
            return []
        candidates = []
        for psi0, direction in ((0.0, 1.0), (math.pi, -1.0)):
            # x(T) = e^{kT} (x0 + d v0/k) - d v0/k, d = cos psi0.
            offset = direction * self.v0 / self.k
            ratio = (self.target[0] + offset) / (self.start[0] + offset)
            if ratio > 0 and math.log(ratio) / self.k > 0:
                candidates.append((math.log(ratio) / self.k, psi0))
        return candidates

    def ball_horizon(self, center: np.ndarray, radius: float) -> float:
        """A time by which the fastest extremal has entered the ball (inf if none does)."""
        angles = np.linspace(0, 2 * math.pi, 8, endpoint=False)
        points = [center] + [center + radius * np.array([math.cos(a), math.sin(a)]) for a in angles]
        times = [_point_extremal(_LinearRays(self.k, self.v0, self.start, p))[0] for p in points]
        return min(times)

    def coarse_states(self, psi0s: np.ndarray, horizon: float, n_times: int):
        t = np.linspace(0.0, horizon, n_times + 1)
        positions, _ = self.states(psi0s[:, None], t[None, :])
        return t, positions

    def first_entry(self, psi0: float, center, radius: float, horizon: float) -> float:
        t = np.linspace(0.0, horizon, 4001)
        positions, _ = self.states(psi0, t)
        gap = np.sum((positions - center) ** 2, axis=-1) - radius**2
        inside = np.nonzero(gap <= 0)[0]
        if inside.size == 0:
            return math.inf
        i = inside[0]
        if i == 0:
            return 0.0

        def squared_gap(s):
            return float(np.sum((self.states(psi0, s)[0] - center) ** 2) - radius**2)

        return brentq(squared_gap, t[i - 1], t[i], xtol=1e-15, rtol=4 * np.finfo(float).eps)

    def sample(self, psi0: float, times: np.ndarray):
        return self.states(psi0, times)


class _ShearRays:
    """The extremals of the shear flow (k (1 - y^2), 0), k != 0, integrated numerically."""

    # The j-th crossing can jump where crossings appear in pairs: check each root.
    continuous = False

    def __init__(self, k: float, v0: float, start: np.ndarray, target: np.ndarray):
        self.k, self.v0, self.start, self.target = k, v0, start, target
        self.horizon = 1.01 * self.wall_bound(target)

    def wall_bound(self, point: np.ndarray) -> float:
        """The time of a feasible path: straight up or down to a wall (where the flow stops),
        along it at speed v0, and straight to ``point``. T* is never larger."""
        k, v0 = self.k, self.v0

        def drift(y_from, y_to):  # x drift while moving straight across from y_from to y_to
            antiderivative = k * (y_to - y_to**3 / 3) - k * (y_from - y_from**3 / 3)
            return math.copysign(1.0, y_to - y_from) * antiderivative / v0

        best = math.inf
        for wall in (-1.0, 1.0):
            x_at_end = self.start[0] + drift(self.start[1], wall) + drift(wall, point[1])
            best = min(
                best,
                (abs(wall - self.start[1]) + abs(wall - point[1]) + abs(point[0] - x_at_end)) / v0,
            )
        return best

    def _rhs(self, t, state):
        x, y, psi = state
        cos_psi = np.cos(psi)
        return np.array(
            [
                self.v0 * cos_psi + self.k * (1 - y**2),
                self.v0 * np.sin(psi),
                2 * self.k * y * cos_psi**2,  # Zermelo's law; keeps v0/cos psi + u(y) fixed
            ]
        )

    def _solve(self, psi0: float, horizon: float, **kwargs):
        return solve_ivp(
            self._rhs,
            (0.0, horizon),
            [self.start[0], self.start[1], psi0],
            method="DOP853",
            rtol=_ODE_TOLERANCE,
            atol=_ODE_TOLERANCE,
            **kwargs,
        )

    def _rk4_states(self, psi0s: np.ndarray, horizon: float, n_steps: int):
        """Vectorised RK4 over many initial headings: yields (t, states (3, n)) per step."""
        h = horizon / n_steps
        state = np.stack(
            [np.full_like(psi0s, self.start[0]), np.full_like(psi0s, self.start[1]), psi0s]
        )
        yield 0.0, state
        for step in range(1, n_steps + 1):
            k1 = self._rhs(0.0, state)
            k2 = self._rhs(0.0, state + 0.5 * h * k1)
            k3 = self._rhs(0.0, state + 0.5 * h * k2)
            k4 = self._rhs(0.0, state + h * k3)
            state = state + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            yield step * h, state

    def scan_headings(self) -> np.ndarray:
        return np.linspace(-math.pi, math.pi, _SHEAR_SCAN_HEADINGS + 1)

    def crossings(self, psi0s) -> tuple[np.ndarray, np.ndarray]:
        """Times and x of all crossings of y = y_target: arrays (n, J), nan where absent."""
        psi0s = np.asarray(psi0s, dtype=np.float64)
        # Steps of at most _SCAN_STEP_LENGTH at the fastest speed the paths can meet.
        reach = max(1.0, abs(self.start[1]), abs(self.target[1]))
        fastest = self.v0 + abs(self.k) * reach**2
        n_steps = max(_SHEAR_SCAN_STEPS, math.ceil(self.horizon * fastest / _SCAN_STEP_LENGTH))
        found = [[] for _ in psi0s]
        previous_t, previous = None, None
        for t, state in self._rk4_states(psi0s, self.horizon, n_steps):
            if previous is not None:
                before, after = previous[1] - self.target[1], state[1] - self.target[1]
                # A strict sign change; a start on the line (0 at t = 0) is no crossing.
                for ray in np.nonzero(before * after < 0)[0]:
                    fraction = before[ray] / (before[ray] - after[ray])
                    found[ray].append(
                        (
                            previous_t + fraction * (t - previous_t),
                            previous[0, ray] + fraction * (state[0, ray] - previous[0, ray]),
                        )
                    )
            previous_t, previous = t, state
        count = max(len(events) for events in found)
        times = np.full((len(psi0s), count), np.nan)
        xs = np.full((len(psi0s), count), np.nan)
        for ray, events in enumerate(found):
            for j, (time, x) in enumerate(events):
                times[ray, j], xs[ray, j] = time, x
        return times, xs

    def crossing(self, psi0: float, index: int) -> tuple[float, float]:
        def on_line(t, state):
            return state[1] - self.target[1]

        solution = self._solve(psi0, self.horizon, events=on_line)
        times, states = solution.t_events[0], solution.y_events[0]
        later = times > 1e-9 * self.horizon  # not the start itself when it lies on the line
        times, states = times[later], states[later]
        if index >= len(times):
            raise _NoCrossing
        return float(times[index]), float(states[index, 0])

    def horizontal_candidates(self):
        """(T, psi0) of the horizontal extremals along the centre line y = 0."""
        if not (self.start[1] == self.target[1] == 0.0):
            return []
        candidates = []
        for psi0, direction in ((0.0, 1.0), (math.pi, -1.0)):
            speed = direction * self.v0 + self.k
            run = self.target[0] - self.start[0]
            if speed != 0 and run / speed > 0:
                candidates.append((run / speed, psi0))
        return candidates

    def ball_horizon(self, center: np.ndarray, radius: float) -> float:
        return self.wall_bound(center)

    def coarse_states(self, psi0s: np.ndarray, horizon: float, n_times: int):
        times, states = zip(*self._rk4_states(psi0s, horizon, n_times), strict=True)
        return np.array(times), np.stack(states, axis=-1)[:2].transpose(1, 2, 0)

    def first_entry(self, psi0: float, center, radius: float, horizon: float) -> float:
        def ball(t, state):
            return (state[0] - center[0]) ** 2 + (state[1] - center[1]) ** 2 - radius**2

        ball.terminal = True
        ball.direction = -1
        solution = self._solve(psi0, horizon, events=ball)
        return float(solution.t_events[0][0]) if len(solution.t_events[0]) else math.inf

    def sample(self, psi0: float, times: np.ndarray):
        solution = self._solve(psi0, float(times[-1]), t_eval=times)
        return solution.y[:2].T, solution.y[2]


def _point_extremal(rays) -> tuple[float, float]:
    """(T*, psi0) of the fastest extremal through the point target; (inf, nan) if none."""
    target_x = rays.target[0]
    scale = 1.0 + float(np.max(np.abs(np.concatenate([rays.start, rays.target]))))
    candidates = list(rays.horizontal_candidates())
    headings = rays.scan_headings()
    if headings.size:
        _, xs = rays.crossings(headings)
        for index in range(xs.shape[1]):
            miss = xs[:, index] - target_x
            known = np.isfinite(miss)
            brackets = np.nonzero(
                known[:-1] & known[1:] & (np.sign(miss[:-1]) != np.sign(miss[1:]))
            )[0]
            for i in brackets:

                def miss_at(psi0, index=index):
                    return rays.crossing(psi0, index)[1] - target_x

                try:
                    psi0 = brentq(
                        miss_at,
                        headings[i],
                        headings[i + 1],
                        xtol=1e-15,
                        rtol=4 * np.finfo(float).eps,
                    )
                    time, x = rays.crossing(psi0, index)
                except (_NoCrossing, ValueError):
                    continue  # the crossing vanished inside the bracket: no root there
                if rays.continuous or abs(x - target_x) <= 1e-6 * scale:  # a root, not a jump
                    candidates.append((time, psi0))
    if not candidates:
        return math.inf, math.nan
    return min(candidates)


def _capped(objective, cap: float):
    """``objective`` with anything above ``cap`` (a miss: inf) replaced by ``cap``, which lies
    above the minimum sought: a bounded Brent search's parabolic step would otherwise compute
    inf - inf."""
    return lambda x: min(objective(x), cap)


def _ball_extremal(rays, center: np.ndarray, radius: float) -> tuple[float, float]:
    """(T*, psi0) of the fastest extremal into the ball; (inf, nan) if none enters it."""
    # With a margin, so that extremals entering just after the bound are still resolved.
    horizon = 1.05 * rays.ball_horizon(center, radius)
    if not math.isfinite(horizon):
        return math.inf, math.nan
    psi0s = np.linspace(-math.pi, math.pi, _BALL_SCAN_HEADINGS)
    path_length = np.linalg.norm(center - rays.start) + radius
    n_times = int(np.clip(20 * path_length / radius, 400, 4000))
    t, positions = rays.coarse_states(psi0s, horizon, n_times)
    gap = np.sum((positions - center) ** 2, axis=-1) - radius**2
    inside = gap <= 0
    # First sample inside, and the entry interpolated from the one before (ranks headings
    # finer than the time samples do).
    first = np.argmax(inside, axis=1)
    before = np.maximum(first - 1, 0)
    rows = np.arange(len(psi0s))
    g0, g1 = gap[rows, before], gap[rows, first]
    fraction = np.where(first > 0, g0 / np.where(g0 > g1, g0 - g1, 1.0), 0.0)
    entry = np.where(inside.any(axis=1), t[before] + fraction * (t[first] - t[before]), math.inf)
    # Refine the best few local minima of the (coarse) entry time over psi0.
    local = np.nonzero(
        (entry <= np.roll(entry, 1)) & (entry <= np.roll(entry, -1)) & np.isfinite(entry)
    )[0]
    best = (math.inf, math.nan)
    step = psi0s[1] - psi0s[0]
    entry_time = _capped(lambda psi0: rays.first_entry(psi0, center, radius, horizon),
                         2.0 * horizon)  # every entry lies within the horizon
    for i in local[np.argsort(entry[local])][:_ENTRY_REFINEMENTS]:
        search = minimize_scalar(
            entry_time,
            bounds=(psi0s[i] - step, psi0s[i] + step),
            method="bounded",
            options={"xatol": 1e-12},
        )
        time = rays.first_entry(search.x, center, radius, horizon)
        best = min(best, (time, float(search.x)))
    return best


def _ball_by_boundary(make_rays, k: float, v0: float, start: np.ndarray, center: np.ndarray,
                      radius: float) -> tuple[float, float]:
    """(T*, psi0) into the ball as the fastest point target on its boundary circle.

    Any path into the ball first touches the circle, so this is the ball optimum. It is the
    slow but robust fallback for small balls that the coarse ray scan of ``_ball_extremal``
    misses (seen for shear flows at radius 0.025), and cheap for linear flows.
    """

    def point_time(angle: float) -> tuple[float, float]:
        point = center + radius * np.array([math.cos(angle), math.sin(angle)])
        return _point_extremal(make_rays(k, v0, start, point))

    angles = np.linspace(-math.pi, math.pi, _BOUNDARY_ANGLES, endpoint=False)
    times = np.array([point_time(angle)[0] for angle in angles])
    if not np.isfinite(times).any():
        return math.inf, math.nan
    best = int(np.argmin(times))
    step = angles[1] - angles[0]
    search = minimize_scalar(
        _capped(lambda angle: point_time(angle)[0], 2.0 * float(np.max(times[np.isfinite(times)]))),
        bounds=(angles[best] - step, angles[best] + step),
        method="bounded",
        options={"xatol": 1e-7, "maxiter": 25},
    )
    refined = point_time(float(search.x))
    return min(refined, (float(times[best]), point_time(angles[best])[1]))


def _validated_point(name: str, value) -> np.ndarray:
    point = np.asarray(value, dtype=np.float64)
    if point.shape != (2,):
        raise ValueError(f"{name} must be a point (x, y) of shape (2,), got shape {point.shape}")
    _checks.finite(name, point)
    return point


def _straight_line(start, target, v0, radius, samples) -> ExactSolution:
    """No flow: straight at the target (to the ball's near edge)."""
    offset = target - start
    distance = float(np.linalg.norm(offset))
    run = distance - radius
    psi0 = math.atan2(offset[1], offset[0])
    times = np.linspace(0.0, run / v0, samples)
    path = start + np.outer(times * v0, offset / distance)
    path[-1] = target if radius == 0 else start + run * offset / distance
    return ExactSolution(run / v0, path, True, psi0, np.full(samples, psi0), times)


def exact(
    field, start, target, v0: float = 1.0, radius: float = 0.0, samples: int = 501
) -> ExactSolution:
    """The minimum-time path of dr/dt = v0 n(psi) + f(r) for the linear or the shear flow.

    Exact up to root-finding and ODE tolerances (about 1e-10 in time). The plane is
    unbounded: the path may leave any domain an environment would impose. In the linear flow
    nearby extremals separate like e^{k t}: for k T beyond about 30 the time stays exact but
    the sampled path loses digits (rounding of psi0 times e^{k T}).

    Args:
        field: a ``LinearFlow`` or ``ShearFlow`` (``apnjax.fields.linear`` / ``shear``) with a
            concrete scalar ``k``.
        start: (x, y) start.
        target: (x, y) target point, or the centre of the target ball.
        v0: self-propulsion speed (> 0).
        radius: radius of the target ball (>= 0); 0 is a point target. For a ball the time
            is that of first entry and the path ends on the ball's boundary.
        samples: number of path samples (>= 2), evenly spaced in time from 0 to T*.

    Returns:
        An ``ExactSolution``; ``reachable`` is false and ``time`` inf when no path reaches
        the target (e.g. upstream of where the linear flow outruns v0).

    Raises:
        TypeError: ``field`` is not a linear or shear flow (use ``apnjax.optimal.hj``).
        RuntimeError: the bracket scan missed every shear-flow extremal (not seen in tests).
        ValueError: a non-finite or misshapen start/target/k, v0 <= 0, radius < 0,
            samples < 2.
    """
    if not isinstance(field, (LinearFlow, ShearFlow)):
        raise TypeError(
            "exact solves only LinearFlow and ShearFlow (apnjax.fields.linear / shear); got "
            f"{type(field).__name__}. Use apnjax.optimal.hj for any other field."
        )
    if np.ndim(field.k) != 0:
        raise ValueError(f"field.k must be a scalar, got shape {np.shape(field.k)}")
    k = float(field.k)
    _checks.finite("field.k", k)
    start = _validated_point("start", start)
    target = _validated_point("target", target)
    _checks.positive("v0", v0)
    v0 = float(v0)
    _checks.target_radius("radius", radius, point_allowed=True)
    radius = float(radius)
    _checks.integer_at_least("samples", samples, 2)

    if np.linalg.norm(target - start) <= radius:
        return ExactSolution(
            0.0, start[None].copy(), True, math.nan, np.full(1, math.nan), np.zeros(1)
        )
    if k == 0:
        return _straight_line(start, target, v0, radius, samples)
    rays = (_LinearRays if isinstance(field, LinearFlow) else _ShearRays)(k, v0, start, target)
    if radius == 0:
        time, psi0 = _point_extremal(rays)
    else:
        time, psi0 = _ball_extremal(rays, target, radius)
        if isinstance(rays, _LinearRays):
            # Linear-flow rays part like e^{k t}, so the coarse scan misses small balls (seen
            # at k = 1, radius 0.03); the boundary's point targets are cheap here.
            time, psi0 = min((time, psi0),
                             _ball_by_boundary(_LinearRays, k, v0, start, target, radius))
        elif not math.isfinite(time):
            time, psi0 = _ball_by_boundary(_ShearRays, k, v0, start, target, radius)
    if not math.isfinite(time):
        if isinstance(rays, _ShearRays):  # never unreachable: the wall path always arrives
            raise RuntimeError(
                "exact found no shear-flow extremal to the target; use apnjax.optimal.hj"
            )
        return _unreachable()
    times = np.linspace(0.0, time, samples)
    path, headings = rays.sample(psi0, times)
    path = np.array(path)
    path[0] = start
    if radius == 0:
        path[-1] = target
    return ExactSolution(time, path, True, psi0, np.asarray(headings), times)
