"""The fastest path that is proven flyable, by several independent methods.

On rough fields (a GRF at the node scale, a user's PIV/CFD grid) no single solver's claimed
optimum can be trusted: HJ's WENO5 front creates spurious reachable islands there and its
first-order front is slow. ``certified`` runs several methods, flies each one's path in the
true field (``apnjax.optimal.flight``: RK4 substeps that resolve the field, first entry into
the ball), and returns the fastest flown one with every method's claimed and flown time:

    graph: a lattice whose edges are straight segments with exactly integrated times
        (``apnjax.optimal.lattice``), solved on a global lattice and then on corridors
        around the best path at half the spacing, repeatedly; its path is flown with a
        feedback that keeps the particle on the polyline.
    transcription: the best flown path so far (the graph's, or HJ's) optimised as a
        polyline (``apnjax.optimal.transcription.optimise_path``): vertices move off the
        lattice, the time is the same exact quadrature; flown like the graph's path.
    hj low / hj very_high: ``apnjax.optimal.hj``, judged only by its flown feedback path.
    shooting: for unsteady fields, the best flight so far (HJ's) refined as an open-loop
        heading schedule through the field's time (``apnjax.optimal.shooting``), flown open
        loop.
    exact: for ``LinearFlow`` and ``ShearFlow``, Zermelo's exact optimum, its headings flown
        open loop.

A flown time is the time of a real trajectory of the dynamics, so it is an upper bound on
the optimum up to the integrator's error (substeps of at most 1.5 node spacings at the top
speed on gridded fields, measured to agree with 4x finer flights to about 1e-4).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from apnjax import _checks
from apnjax import obstacles as obstacle_shapes
from apnjax.fields import Field, LinearFlow, ShearFlow
from apnjax.optimal import flight as flights
from apnjax.optimal import lattice, shooting, transcription
from apnjax.optimal.hamilton_jacobi import _domain_box

METHODS = ("graph", "transcription", "hj", "shooting", "exact")
AGREEMENT = 5e-3  # two methods agree when their flown times are this close (relative)
_GLOBAL_NODES = 40_000  # most nodes of the global lattice
_ANALYTIC_NODES = 12_000  # nodes of the global lattice of an analytic field
_MAX_GLOBAL_NODES = 300_000  # most nodes of a global lattice halved for want of a path
_CORRIDOR_SPACINGS = 4.0  # corridor half-width, in the coarser lattice's spacings
_EXACT_SAMPLES = 2001


class CertifiedSolution(NamedTuple):
    """The fastest flown path among several methods.

    Attributes:
        time: the certified time: the flown time of the best method's path (inf if no
            method's flight arrived).
        path: (n, 2) the flown path, from the start to where it enters the target ball;
            (0, 2) if unreachable.
        headings: (n - 1,) the heading psi (radians) held over each flight substep.
        durations: (n - 1,) each flight substep's duration.
        method: the method whose flight is certified ("" if none arrived).
        methods: method -> (claimed time, flown time); inf where it found no path or its
            flight did not arrive.
        converged: whether two methods' flown times agree within 0.5%.
        reachable: whether some method's flight arrived.
        convergence: ((spacing, flown time), ...) of the graph method, coarse to fine.
        notes: short human-readable remarks (methods that failed, convergence).
    """

    time: float
    path: np.ndarray
    headings: np.ndarray
    durations: np.ndarray
    method: str
    methods: dict
    converged: bool
    reachable: bool
    convergence: tuple
    notes: tuple


def _global_spacing(field: Field, lower, upper) -> float:
    area = float(np.prod(upper - lower))
    resolution = field.resolution()
    if resolution is None:
        return math.sqrt(area / _ANALYTIC_NODES)
    return max(4.0 * resolution.spacing, math.sqrt(area / _GLOBAL_NODES))


def _nodes(lower, upper, spacing) -> int:
    return int(np.prod(np.floor((upper - lower) / spacing) + 1))


def _check_finite(field, lower, upper, start, spacing, obstacles) -> float:
    """The largest |f| on the lattice's nodes outside the obstacles (where paths go; inside
    one the field may be anything, e.g. a cylinder flow's singular centre)."""
    values = lattice.node_values(field, lower, upper, start, spacing)
    values = values[obstacle_shapes.free_nodes(obstacles, *lattice.lattice_axes(
        lower, upper, start, spacing))]
    bad = int(np.sum(~np.all(np.isfinite(values), axis=-1)))
    if bad:
        raise ValueError(
            f"field must be finite on the lattice; it is NaN or inf at {bad} lattice node(s)"
        )
    return float(np.max(np.linalg.norm(values, axis=-1)))


def _fly_schedule(field, psi, interval, start, lower, upper, target, radius, v0, h,
                  obstacles=()) -> flights.Flight:
    """Flies headings ``psi`` held for ``interval`` each, open loop in substeps of at most
    ``h``, with room to arrive a little late: the last heading is held on for 2% more."""
    extra = max(1, len(psi) // 50)
    psi = np.concatenate([psi, np.full(extra, psi[-1])])
    substeps = max(1, math.ceil(interval / h))
    return flights.fly_headings(field, psi, interval * len(psi), start, lower, upper, target,
                                radius, v0=v0, substeps=substeps, obstacles=obstacles)


def certified(
    field: Field,
    domain,
    start,
    target,
    *,
    radius: float,
    v0: float = 1.0,
    methods=METHODS,
    spacing: float | None = None,
    refinements: int = 3,
    segments: int | None = None,
    hj_grid=201,
    hj_accuracies=("low", "very_high"),
    obstacles=(),
) -> CertifiedSolution:
    """The fastest path from ``start`` into the target ball that is proven by its flight.

    Args:
        field: any ``apnjax.fields`` field.
        domain: (x_min, x_max, y_min, y_max); paths and flights stay inside it.
        start: (x, y) inside the domain.
        target: (x, y) centre of the target ball, inside the domain.
        radius: the target ball's radius (> 0).
        v0: self-propulsion speed (> 0).
        methods: which of ``METHODS`` to run ("transcription" needs "graph"; "shooting"
            runs only for unsteady fields, "exact" only for linear and shear flows).
        spacing: the global lattice's spacing (default: 4 node spacings of a gridded field,
            or about 12,000 nodes over the domain for an analytic one).
        refinements: corridor refinements, each at half the previous spacing (3: on the GRF
            presets the graph then comes within 0.25% of the transcription, with 2 it was
            0.7-1.6% above).
        segments: polyline segments of the transcription (default: about one per node
            spacing of a gridded field along the path; 400 for analytic fields).
        hj_grid: nodes per side of the HJ grid (see ``apnjax.optimal.hj``).
        hj_accuracies: the HJ schemes to run.
        obstacles: a tuple of ``apnjax.obstacles`` every path must avoid: lattice nodes
            inside them and edges into them are dropped, the transcription keeps a small
            clearance, HJ takes them as a state constraint, and a flight that enters one
            does not arrive. "exact" is skipped (Zermelo's closed form knows no obstacles).

    An unsteady field (``field.steady`` false, the particle leaving at t = 0) is certified by
    HJ, its front run from the start (see ``apnjax.optimal.hj``), and by shooting from HJ's
    best flight: "graph" and "transcription" are skipped with a note.

    Returns:
        A ``CertifiedSolution``.

    Raises:
        ValueError: bad domain/start/target/radius/v0/methods/spacing, a start or target
            inside an obstacle, or a field that is NaN or inf at a lattice node.
        TypeError: ``obstacles`` is not a tuple of obstacles.
    """
    lower, upper = _domain_box(domain)
    _checks.point_in_box("start", start, lower, upper)
    _checks.point_in_box("target", target, lower, upper)
    _checks.target_radius("radius", radius)
    _checks.positive("v0", v0)
    for method in methods:
        _checks.one_of("methods", method, METHODS)
    _checks.integer_at_least("refinements", refinements, 0)
    obstacles = obstacle_shapes.check(obstacles)
    obstacle_shapes.check_outside("start", start, obstacles)
    obstacle_shapes.check_outside("target", target, obstacles)
    start = np.asarray(start, dtype=np.float64)
    target = np.asarray(target, dtype=np.float64)
    radius, v0 = float(radius), float(v0)
    if spacing is None:
        spacing = _global_spacing(field, lower, upper)
    _checks.positive("spacing", spacing)
    fastest = _check_finite(field, lower, upper, start, spacing, obstacles)

    if np.linalg.norm(start - target) <= radius:
        return CertifiedSolution(0.0, start[None].copy(), np.zeros(0), np.zeros(0), "start",
                                 {}, True, True, (), ("the start lies inside the target ball",))

    h = flights.flight_step(field, lower, upper, v0, fastest)
    # The flights give up after this long (a path slower than a few straight crossings at
    # the slowest sensible speed is no candidate).
    horizon = 8.0 * float(np.linalg.norm(upper - lower)) / v0
    results: dict[str, tuple[float, float]] = {}
    flown: dict[str, flights.Flight] = {}
    notes: list[str] = []
    convergence: list[tuple[float, float]] = []

    def record(name, claimed, flight):
        results[name] = (float(claimed), flight.time if flight is not None else math.inf)
        if flight is not None:
            flown[name] = flight
        if math.isfinite(claimed) and (flight is None or not flight.arrived):
            notes.append(f"{name}: flown path does not arrive (claimed {claimed:.6g})")
        elif not math.isfinite(claimed):
            notes.append(f"{name}: no admissible path (a segment where no heading keeps to it)")

    def fly_path(path, claimed):
        limit = min(horizon, 2.0 * claimed + 16 * h) if math.isfinite(claimed) else horizon
        return flights.fly_polyline(field, path, lower, upper, target, radius, v0=v0, h=h,
                                    max_time=limit, obstacles=obstacles)

    best_graph = None
    graph_paths: list[np.ndarray] = []
    if not field.steady:
        # Lattice edges and polyline times integrate a frozen field; only HJ's front and its
        # flight follow the field in time.
        for name in ("graph", "transcription"):
            if name in methods:
                notes.append(f"{name}: skipped (static edges cannot time an unsteady field)")
    if "graph" in methods and field.steady:
        reference, width, current = None, math.inf, spacing
        resolution = field.resolution()
        finest = 0.5 * resolution.spacing if resolution is not None else 0.0
        for level in range(refinements + 1):
            solution = lattice.solve_lattice(field, lower, upper, start, target, radius,
                                             current, v0=v0, reference=reference, width=width,
                                             obstacles=obstacles)
            # No path on the global lattice: its edges may be too long to pass between
            # spots where the field outruns v0; halve it (down to half a node spacing).
            while (not math.isfinite(solution.time) and reference is None
                   and current / 2.0 >= finest and _nodes(lower, upper, current / 2.0)
                   <= _MAX_GLOBAL_NODES):
                notes.append(f"graph: no lattice path at spacing {current:.4g}; halved")
                current /= 2.0
                solution = lattice.solve_lattice(field, lower, upper, start, target, radius,
                                                 current, v0=v0, obstacles=obstacles)
            if not math.isfinite(solution.time):
                if level == 0:
                    notes.append("graph: no admissible lattice path to the target")
                    results["graph"] = (math.inf, math.inf)
                break
            flight = fly_path(solution.path, solution.time)
            convergence.append((current, flight.time))
            best_graph = (solution, flight)
            graph_paths.append(solution.path)
            reference, width = solution.path, _CORRIDOR_SPACINGS * current
            current /= 2.0
        if best_graph is not None:
            record("graph", best_graph[0].time, best_graph[1])
            times = [t for _, t in convergence]
            if len(times) >= 2 and all(math.isfinite(t) for t in times[-2:]):
                change = abs(times[-1] - times[-2]) / times[-1]
                if change > AGREEMENT:
                    notes.append(f"graph: still moving by {100 * change:.1f}% per lattice "
                                 "halving")

    if "hj" in methods:
        try:
            from apnjax.optimal.hamilton_jacobi import hj
        except ImportError as error:  # pragma: no cover - hj_reachability missing
            notes.append(f"hj: not run ({error})")
        else:
            for accuracy in hj_accuracies:
                solution = hj(field, domain, start, target, radius=radius, grid=hj_grid, v0=v0,
                              accuracy=accuracy, flight_step=h, obstacles=obstacles)
                name = f"hj {accuracy}"
                flight = None
                if solution.reachable and math.isfinite(solution.flown_time):
                    steps = len(solution.headings)
                    durations = np.full(steps, h)
                    durations[-1] = solution.flown_time - h * (steps - 1)
                    flight = flights.Flight(solution.flown_time, True, solution.path,
                                            solution.headings, durations)
                results[name] = (solution.time, solution.flown_time)
                if flight is not None:
                    flown[name] = flight
                elif solution.reachable:
                    extra = " (spurious reachable islands on rough fields)" \
                        if accuracy != "low" and field.resolution() is not None else ""
                    notes.append(f"{name}: flown path does not arrive{extra}")
                else:
                    notes.append(f"{name}: the front did not reach the start")

    if "transcription" in methods and field.steady:
        if best_graph is None:
            notes.append("transcription: skipped (no lattice path to seed it)")
        else:
            # Seeded with the best flown path so far (HJ's where it arrives) and with the two
            # finest graph paths: path optimisation finds the local optimum near its seed.
            seeds = {name: f for name, f in flown.items() if f.arrived and name != "graph"}
            candidates = graph_paths[-2:]
            if seeds:
                candidates.append(seeds[min(seeds, key=lambda name: seeds[name].time)].path)
            resolution = field.resolution()
            best_transcription = None
            for seed in candidates:
                if segments is None:
                    length = float(np.sum(np.linalg.norm(np.diff(seed, axis=0), axis=1)))
                    count = 400 if resolution is None else round(length / resolution.spacing)
                else:
                    count = int(segments)
                _checks.integer_at_least("segments", count, 2)
                optimum = transcription.optimise_path(field, seed, target, radius, v0=v0,
                                                      segments=count, obstacles=obstacles)
                flight = fly_path(optimum.path, optimum.time) if math.isfinite(optimum.time) \
                    else None
                flown_time = flight.time if flight is not None else math.inf
                if best_transcription is None or flown_time < best_transcription[2]:
                    best_transcription = (optimum, flight, flown_time)
            optimum, flight, _ = best_transcription
            record("transcription", optimum.time, flight)

    if "shooting" in methods and not field.steady:
        seeds = {name: f for name, f in flown.items() if f.arrived}
        if not seeds:
            notes.append("shooting: skipped (no flight arrived to seed it)")
        else:
            seed = seeds[min(seeds, key=lambda name: seeds[name].time)]
            solution = shooting.shoot(field, start, target, radius, seed.headings,
                                      seed.durations, v0=v0, lower=lower, upper=upper,
                                      obstacles=obstacles)
            flight = None
            if math.isfinite(solution.time):
                interval = solution.time / len(solution.headings)
                flight = _fly_schedule(field, solution.headings, interval, start, lower,
                                       upper, target, radius, v0, h, obstacles)
            record("shooting", solution.time, flight)

    if "exact" in methods and isinstance(field, (LinearFlow, ShearFlow)) and obstacles:
        notes.append("exact: skipped (Zermelo's closed form knows no obstacles)")
    elif "exact" in methods and isinstance(field, (LinearFlow, ShearFlow)):
        from apnjax.optimal.zermelo import exact

        solution = exact(field, start, target, v0=v0, radius=radius, samples=_EXACT_SAMPLES)
        flight = None
        if solution.reachable:
            psi = np.unwrap(solution.headings)
            psi = 0.5 * (psi[1:] + psi[:-1])
            interval = solution.time / (len(solution.headings) - 1)
            flight = _fly_schedule(field, psi, interval, start, lower, upper, target, radius,
                                   v0, h)
        record("exact", solution.time, flight)

    arrived = {name: f for name, f in flown.items() if f.arrived}
    if not arrived:
        missing = ", ".join(sorted(results)) or "none"
        notes.append(f"unreachable: no method's flight arrived ({missing})")
        return CertifiedSolution(math.inf, np.zeros((0, 2)), np.zeros(0), np.zeros(0), "",
                                 results, False, False, tuple(convergence), tuple(notes))
    winner = min(arrived, key=lambda name: arrived[name].time)
    best = arrived[winner]
    agreeing = sorted(name for name, f in arrived.items()
                      if name != winner and f.time <= best.time * (1 + AGREEMENT))
    converged = bool(agreeing)
    if converged:
        notes.append(f"converged: {winner} agrees with {', '.join(agreeing)} within 0.5%")
    else:
        runner = sorted((f.time, name) for name, f in arrived.items() if name != winner)
        if runner:
            gap = runner[0][0] / best.time - 1.0
            notes.append(f"not converged: the next best flown time ({runner[0][1]}) is "
                         f"{100 * gap:.2f}% slower than {winner}")
    return CertifiedSolution(
        time=best.time,
        path=best.path,
        headings=best.headings,
        durations=best.durations,
        method=winner,
        methods=results,
        converged=converged,
        reachable=True,
        convergence=tuple(convergence),
        notes=tuple(notes),
    )
