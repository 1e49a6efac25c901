"""Grid convergence of the HJ ground truth against the exact optima of the four analytic cases.

For each grid and scheme it prints the HJ time T_hj, its error against the exact ball optimum
T*, the certificate (the HJ feedback heading flown in the true field with RK4: the time it
really takes, inf if it missed the ball) and the wall-clock seconds of the call, JIT
compilation included (one compilation per field type, grid and scheme).

    python benchmarks/optimal_convergence.py
    python benchmarks/optimal_convergence.py --grids 101 201 --accuracies high very_high
"""

from __future__ import annotations

import argparse
import time

from apnjax import fields
from apnjax.optimal import ACCURACIES, exact, hj

RADIUS = 0.1
LINEAR_BOX = (-0.15, 5.15, -0.15, 5.15)
SHEAR_BOX = (-0.475, 0.475, -1.075, 1.075)
CASES = {
    "linear k=0.6": (fields.linear(0.6), LINEAR_BOX, (0.0, 0.0), (5.0, 5.0)),
    "linear k=1.0": (fields.linear(1.0), LINEAR_BOX, (0.0, 0.0), (5.0, 5.0)),
    "shear k=-0.5": (fields.shear(-0.5), SHEAR_BOX, (0.0, -1.0), (0.0, 1.0)),
    "shear k=-0.8": (fields.shear(-0.8), SHEAR_BOX, (0.0, -1.0), (0.0, 1.0)),
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--grids", type=int, nargs="+", default=[51, 101, 151, 201, 301])
    parser.add_argument("--accuracies", nargs="+", default=["very_high"], choices=ACCURACIES)
    parser.add_argument("--cases", nargs="+", default=list(CASES), choices=list(CASES))
    args = parser.parse_args()

    optima = {
        name: exact(field, start, target, radius=RADIUS).time
        for name, (field, _, start, target) in CASES.items()
        if name in args.cases
    }
    print(f"target radius {RADIUS}; error = T / T* - 1; seconds include JIT compilation")
    header = (
        f"{'case':<13} {'accuracy':<9} {'grid':>5} {'T*':>9} {'T_hj':>9} {'error':>9} "
        f"{'flown':>9} {'error':>9} {'seconds':>8}"
    )
    print(header)
    print("-" * len(header))
    for accuracy in args.accuracies:
        for grid in args.grids:
            for name in args.cases:
                field, box, start, target = CASES[name]
                began = time.perf_counter()
                solution = hj(
                    field, box, start, target, radius=RADIUS, grid=grid, accuracy=accuracy
                )
                seconds = time.perf_counter() - began
                optimum = optima[name]
                print(
                    f"{name:<13} {accuracy:<9} {grid:>5} {optimum:9.5f} {solution.time:9.5f} "
                    f"{solution.time / optimum - 1:+9.2e} {solution.flown_time:9.5f} "
                    f"{solution.flown_time / optimum - 1:+9.2e} {seconds:8.1f}",
                    flush=True,
                )


if __name__ == "__main__":
    main()
