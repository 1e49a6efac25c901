import os
import pickle
import socket
import subprocess
import sys
from pathlib import Path

import jax
import pytest
from test_train import _fast, _host, _leaves_close

from apnjax import sharding, train

RUNNER = Path(__file__).with_name("multidevice_run.py")


def _environment(device_count: int | None = None) -> dict:
    """This process's environment on the CPU, with its XLA flags (conftest's code-generation
    ones) but for any device count, which ``device_count`` sets instead."""
    flags = [flag for flag in os.environ.get("XLA_FLAGS", "").split()
             if not flag.startswith("--xla_force_host_platform_device_count")]
    if device_count is not None:
        flags.append(f"--xla_force_host_platform_device_count={device_count}")
    return {**os.environ, "JAX_PLATFORMS": "cpu", "XLA_FLAGS": " ".join(flags)}


def test_seed_mesh_checks_its_arguments():
    assert sharding.seed_mesh(5).devices.tolist() == jax.devices()[:1]
    assert sharding.seed_mesh(4).axis_names == (sharding.SEED_AXIS,)
    with pytest.raises(ValueError, match="seeds"):
        sharding.seed_mesh(0)
    with pytest.raises(ValueError, match="at least one device"):
        sharding.seed_mesh(2, devices=[])
    with pytest.raises(TypeError, match="jax.Device"):
        sharding.seed_mesh(2, devices=["cpu"])


# The default suite checks one fast-recipe run on two devices against one device; the slow
# suite adds the paper recipe, a run resumed on other devices and a sweep.
@pytest.mark.parametrize(("modes", "extent"), [
    ("fast", "quick"), pytest.param("fast,paper", "full", marks=pytest.mark.slow)])
def test_two_devices_give_the_one_device_result(tmp_path, modes, extent):
    out = tmp_path / "ok"
    subprocess.run([sys.executable, str(RUNNER), "devices", str(out), modes, extent], check=True,
                   env=_environment(device_count=2),
                   cwd=RUNNER.parent, timeout=600)
    assert out.read_text() == "ok"


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("localhost", 0))
        return probe.getsockname()[1]


# In the slow suite (two fresh processes compile the run, about 80 s): jax.distributed over two
# processes. The default suite keeps the two-device run against one device above.
@pytest.mark.slow
def test_two_processes_give_the_one_process_result(tmp_path):
    out, port = tmp_path / "result.apnjax", str(_free_port())
    workers = [subprocess.Popen([sys.executable, str(RUNNER), "process", str(rank), "2", port,
                                 str(out)], env=_environment(), cwd=RUNNER.parent)
               for rank in range(2)]
    try:
        assert [worker.wait(timeout=600) for worker in workers] == [0, 0]
    finally:
        for worker in workers:
            worker.kill()
    with open(out, "rb") as file:
        together = pickle.load(file)
    alone = train(_fast(), seeds=4, key=3, progress=False)
    _leaves_close(together, _host((alone.state, alone.curves, alone.greedy)))
