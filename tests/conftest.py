"""Test-session set-up shared by every test file."""
import os

import crash_rerun

# The tests' programs are tiny and most of the suite's time is XLA compiling them (1,087 of
# 1,753 test-seconds on the 2-core CPU, measured with jax.monitoring, 2026-12-17). Two code-
# generation flags cut it; they change how XLA makes the machine code, not the program:
# - each program emitted as one LLVM module instead of several: a few-update training
#   program's XLA part compiles in 8.9 s instead of 11.7 s, with bit-identical results;
# - LLVM without its optimisation passes (backend optimisation level 0): tests/test_train.py
#   and tests/test_io.py (slow tests included) took 189 s instead of 315 s, and the default
#   suite 686 s instead of 992 s (2-core AMD EPYC, 2026-12-23; one timing-limited test
#   failed in that run and now measures a fixed phase). Their machine code likely
#   runs slower (not measured), but the tests' programs are tiny. Its floats may differ from
#   the default build's in the last bits, as they do between processors; the tests compare
#   runs made within one session, or files of other versions to rounding.
# Set before JAX starts its backend; subprocesses inherit them (tests/test_sharding.py passes
# them on). The library itself runs with XLA's defaults.
_FAST_COMPILE = ("--xla_cpu_parallel_codegen_split_count=1", "--xla_backend_optimization_level=0")
_flags = os.environ.get("XLA_FLAGS", "")
os.environ["XLA_FLAGS"] = " ".join(
    [_flags] + [flag for flag in _FAST_COMPILE if flag.split("=")[0] not in _flags]).strip()

# No persistent XLA compilation cache shared by the xdist workers: with one (per run, about
# 8% of the compile time), a worker crashed with a segmentation fault inside JAX's cache write
# (compilation_cache.put_executable_and_time) in test_optimal_certified.py's
# test_rough_potential_flown_path_arrives, in two of three clean-clone CI runs of 2026-12-25
# while other jobs shared the CPU.


def pytest_configure(config):
    crash_rerun.register(config)  # a crashed xdist worker's test runs once more: see there
