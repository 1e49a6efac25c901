"""A pytest plugin for xdist runs: a test whose worker process crashes runs once more.

Why: in four clean-clone CI runs of 2026-12-25 an xdist worker died inside XLA (a
segmentation fault or an abort): twice in JAX's compilation-cache write in
test_optimal_certified.py, and twice, in two runs in a row, in ``backend_compile_and_load``
in test_optimal_exact.py; each test passed in the other runs, and the last one passes alone.
The cause is not known. A crash takes no assertion with it, so the test is scheduled once
more on a fresh worker and reported as "rerun"; a second crash of the same test fails it as
before. A test that fails by its own assertions is never rerun.
"""

from __future__ import annotations


class CrashRerun:
    """Reschedules each crashed test once (xdist's ``pytest_handlecrashitem``)."""

    def __init__(self):
        self.crashed: set[str] = set()

    def pytest_handlecrashitem(self, crashitem, report, sched):
        if crashitem in self.crashed:
            return
        self.crashed.add(crashitem)
        sched.mark_test_pending(crashitem)
        report.outcome = "rerun"

    def pytest_report_teststatus(self, report):
        if report.outcome == "rerun":
            return "rerun", "R", ("RERUN", {"yellow": True})
        return None


def register(config) -> None:
    """Registers ``CrashRerun`` where xdist distributes the tests (its hook exists)."""
    if config.pluginmanager.hasplugin("xdist"):
        config.pluginmanager.register(CrashRerun(), "apnjax-crash-rerun")
