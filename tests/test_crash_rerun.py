"""tests/crash_rerun.py: a test whose xdist worker crashes runs once more, and only once."""

import shutil
from pathlib import Path

pytest_plugins = ["pytester"]

CRASHING = '''
import os
import signal
from pathlib import Path

def test_crashes_once(tmp_path_factory):
    mark = Path(os.environ["CRASH_MARK"])
    if not mark.exists():
        mark.write_text("crashed")
        os.kill(os.getpid(), signal.SIGSEGV)

def test_always_crashes():
    os.kill(os.getpid(), signal.SIGSEGV)

def test_fails_by_its_assertion(tmp_path_factory):
    count = Path(os.environ["CRASH_MARK"]).with_suffix(".failures")
    count.write_text(count.read_text() + "x" if count.exists() else "x")
    assert False
'''


def test_a_crashed_test_runs_once_more_and_a_failed_one_does_not(pytester, monkeypatch,
                                                                 tmp_path):
    shutil.copy(Path(__file__).with_name("crash_rerun.py"), pytester.path)
    pytester.makeconftest("import crash_rerun\n\n\ndef pytest_configure(config):\n"
                          "    crash_rerun.register(config)\n")
    pytester.makepyfile(test_inner=CRASHING)
    mark = tmp_path / "crash.mark"
    monkeypatch.setenv("CRASH_MARK", str(mark))
    result = pytester.runpytest_subprocess("-n", "2", "-p", "no:cacheprovider")
    outcomes = result.parseoutcomes()
    assert outcomes.get("passed") == 1  # test_crashes_once, on its second run
    assert outcomes.get("failed") == 2  # the second crash, and the assertion
    assert outcomes.get("rerun") == 2  # each crashing test's first crash
    assert mark.with_suffix(".failures").read_text() == "x"  # a plain failure runs once
    assert result.ret == 1
