"""What the discretisation allows: the cell policy built from optima, at several levels.

For each preset and each level h = h_preset x factor (step, cell width and target radius
scaled together, as ``apnjax.refinement.scaled_env``): the optimum T* of that level's ball
(exact, or certified where no exact solution exists), the time of
``apnjax.optimal.cell_policy`` (every cell entered takes a heading from optima: the exact
optimum's from its entry point on the analytic flows, the best look-ahead over the
sampled-data time-to-go elsewhere; flown again at 16x the substeps), its gap, and the paper
reward's whole-step floor. On fields without an exact optimum (and with ``--step-policy``
everywhere) also ``apnjax.optimal.step_policy``: the fastest feedback on the true position
that holds a heading per step, flown likewise, and the time its grid claims. A learned
path's gap above the cell policy's is the learner's, not the discretisation's.

    python benchmarks/discretisation_bound.py                       # 4 presets x 3 levels
    python benchmarks/discretisation_bound.py --presets shear-II --factors 1 0.5 0.25
    python benchmarks/discretisation_bound.py --presets grf4-I grf4-II --factors 1
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import apnjax
from apnjax.optimal import cell_policy, step_policy
from apnjax.optimal.gap import whole_step_floor
from apnjax.refinement import scaled_env

PRESETS = ("linear-I", "linear-II", "shear-I", "shear-II")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--presets", nargs="+", default=list(PRESETS))
    parser.add_argument("--factors", nargs="+", type=float, default=[2.0, 1.0, 0.5],
                        help="h / h_preset of each level")
    parser.add_argument("--step-policy", action="store_true",
                        help="also solve step_policy on the analytic flows")
    args = parser.parse_args()
    print("| preset | h | cells | T* | cell policy | gap | step policy: flown (claimed) | "
          "gap | whole-step floor | cells entered | s |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for name in args.presets:
        preset_env = apnjax.preset(name).env
        for factor in args.factors:
            params = preset_env if factor == 1 else scaled_env(preset_env, factor)
            started = time.perf_counter()
            policy = cell_policy(params)
            step = policy.step_optimum
            if step is None and args.step_policy:
                step = step_policy(params)
            seconds = time.perf_counter() - started
            if step is None:
                step_text = "- | -"
            else:
                step_text = (f"{step.time:.4f} ({step.claimed:.4f}) | "
                             f"{100 * (step.time / policy.optimum - 1):+.2f}%")
            nx, ny = params.resolution
            floor = (whole_step_floor(policy.optimum, float(params.dt))
                     if np.isfinite(policy.optimum) else np.inf)
            print(f"| {name} | {float(params.dt):g} | {nx} x {ny} | {policy.optimum:.4f} | "
                  f"{policy.time:.4f} | {100 * policy.relative_gap:+.3f}% | {step_text} | "
                  f"{100 * floor:+.2f}% | "
                  f"{int((policy.table >= 0).sum())} | {seconds:.0f} |", flush=True)


if __name__ == "__main__":
    main()
