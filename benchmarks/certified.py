"""apnjax.optimal.certified on the eight presets: every method's claimed and flown time.

    python benchmarks/certified.py [preset ...]

Prints, per preset, each method's claimed time (its own figure) and flown time (its path
flown in the true field, the certificate), the graph method's flown time per lattice
spacing, the certified time, whether two methods agree within 0.5%, the notes and the
seconds (compilation included). Analytic presets also print the exact optimum.
"""

from __future__ import annotations

import math
import os
import platform
import sys
import time

import jax

import apnjax
from apnjax.optimal import certified, exact

GRF = ("grf4-I", "grf4-II", "grf2-I", "grf2-II")
ANALYTIC = ("linear-I", "linear-II", "shear-I", "shear-II")


def _format(value: float) -> str:
    return "inf" if not math.isfinite(value) else f"{value:.5f}"


def main(names) -> None:
    machine = platform.processor() or platform.machine()
    print(f"jax {jax.__version__}, {os.cpu_count()} CPUs, {machine}, "
          f"python {platform.python_version()}")
    for name in names:
        env = apnjax.preset(name).env
        began = time.perf_counter()
        solution = certified(env.field, env.domain, env.start, env.target,
                             radius=env.target_radius, v0=env.v0)
        seconds = time.perf_counter() - began
        print(f"\n## {name}: certified {_format(solution.time)} by {solution.method or '-'}, "
              f"converged {solution.converged}, {seconds:.1f} s")
        if name in ANALYTIC:
            optimum = exact(env.field, env.start, env.target, radius=env.target_radius).time
            print(f"exact {optimum:.6f}; certified - exact: {solution.time / optimum - 1:+.2e}")
        print("| method | claimed | flown |")
        print("|---|---|---|")
        for method, (claimed, flown) in solution.methods.items():
            print(f"| {method} | {_format(claimed)} | {_format(flown)} |")
        print("graph flown per spacing: " + ", ".join(
            f"{spacing:.4g}: {_format(flown)}" for spacing, flown in solution.convergence))
        for note in solution.notes:
            print(f"- {note}")
        sys.stdout.flush()


if __name__ == "__main__":
    main(sys.argv[1:] or GRF + ANALYTIC)
