"""Test-session set-up shared by every test file."""
import os
import shutil
import tempfile

# The tests' programs are tiny and most of the suite's time is XLA compiling them (1,087 of
# 1,753 test-seconds on the 2-core CPU, measured with jax.monitoring, 2026-12-17). Emitting
# each program as one LLVM module instead of several compiles a few-update training
# program's XLA part in 8.9 s instead of 11.7 s, with bit-identical results (LLVM's -O1
# would save more but changes rounding, and test_io checks files of older versions bit for
# bit). Set before JAX starts its backend; subprocesses inherit it. The library itself
# runs with XLA's defaults.
_FAST_COMPILE = ("--xla_cpu_parallel_codegen_split_count=1",)
_flags = os.environ.get("XLA_FLAGS", "")
os.environ["XLA_FLAGS"] = " ".join(
    [_flags] + [flag for flag in _FAST_COMPILE if flag.split("=")[0] not in _flags]).strip()

import jax  # noqa: E402

# One XLA compilation cache per pytest run, shared by its xdist workers (they share
# PYTEST_XDIST_TESTRUNUID): a program one worker compiled the other loads instead of
# compiling it again (about 8% of the compile time). Per run, so a run never reads programs
# compiled by another version of the code.
_RUN = os.environ.get("PYTEST_XDIST_TESTRUNUID", f"solo-{os.getpid()}")
_CACHE = os.path.join(tempfile.gettempdir(), f"apnjax-test-xla-{_RUN}")
jax.config.update("jax_compilation_cache_dir", _CACHE)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)


def pytest_unconfigure(config):
    # Only the controlling process (not an xdist worker) removes the run's cache.
    if not hasattr(config, "workerinput"):
        shutil.rmtree(_CACHE, ignore_errors=True)
