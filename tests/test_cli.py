import numpy as np
import pytest

from apnjax import cli, load, optimal, polishing, preset


def test_demo_prints_where_and_when_it_ends(capsys):
    assert cli.main(["demo"]) == 0
    out = capsys.readouterr().out
    assert "left the domain after 40 steps, t = 4.0000" in out


def test_optimal_writes_the_exact_path(tmp_path, capsys):
    path = tmp_path / "best.csv"
    assert cli.main(["optimal", "linear-I", "--out", str(path)]) == 0
    params = preset("linear-I").env
    best = optimal.exact(params.field, params.start, params.target,
                         radius=params.target_radius)
    assert f"T* = {best.time:.6f}" in capsys.readouterr().out
    np.testing.assert_allclose(np.loadtxt(path, delimiter=",", skiprows=1), best.path)


def test_default_command_trains_and_saves(tmp_path, capsys):
    assert cli.main(["--updates", "2", "--seeds", "1", "--quiet", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "preset linear-I, fast recipe (PPO), 1 seeds, 2 updates" in out
    assert (tmp_path / "linear-I" / "result.apnjax").is_file()


def test_polish_polishes_the_result_it_saves(tmp_path, capsys, monkeypatch):
    # polish_policies itself is tested in test_polishing; here: the CLI saves its output.
    def mark(result):
        return result._replace(wall_seconds=result.wall_seconds + 1000.0)

    monkeypatch.setattr(polishing, "polish_policies", mark)
    assert cli.main(["--updates", "2", "--seeds", "1", "--quiet", "--out", str(tmp_path),
                     "--polish"]) == 0
    assert ("preset linear-I, fast recipe (PPO), 1 seeds, 2 updates, reward per time used, "
            "then polished by exact flights") in capsys.readouterr().out
    assert load(tmp_path / "linear-I" / "result.apnjax").wall_seconds[-1] > 1000.0


def test_errors_are_messages_not_tracebacks(tmp_path, capsys):
    assert cli.main(["figure", "fig3a", "--from", str(tmp_path / "missing")]) == 2
    assert "no training result for linear-I" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        cli.main(["train", "linear-3"])
    with pytest.raises(SystemExit):
        cli.main(["train", "--seeds", "0"])


# In the slow suite (pytest -m slow): a subprocess training killed and resumed;
# tests/test_io.py checks resuming from a checkpoint folder in-process
@pytest.mark.slow
def test_a_killed_training_resumes_from_its_checkpoint_exactly(tmp_path):
    import os
    import signal
    import subprocess
    import sys
    import time

    from test_train import _host, _leaves_equal

    from apnjax import storage, training

    folder = tmp_path / "checkpoints"
    command = [sys.executable, "-m", "apnjax", "train", "--updates", "60", "--seeds", "2",
               "--quiet", "--checkpoint", str(folder), "--checkpoint-every", "20"]
    process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    second = folder / "update-00000040.apnjax"
    deadline = time.monotonic() + 300
    while not second.exists() and process.poll() is None and time.monotonic() < deadline:
        time.sleep(0.02)
    os.kill(process.pid, signal.SIGKILL)
    assert process.wait() == -signal.SIGKILL, process.stderr.read().decode()
    saved = [path.name for path in storage.checkpoints(folder)]
    assert saved[-1] == second.name and "update-00000060.apnjax" not in saved

    out = tmp_path / "runs"
    assert cli.main(["train", "--resume", str(folder), "--quiet", "--out", str(out)]) == 0
    resumed = storage.load_result(out, "linear-I")
    whole = training.train(storage.load(second).config, seeds=2, key=0, progress=False)
    _leaves_equal(_host((resumed.state, resumed.curves, resumed.greedy)),
                  _host((whole.state, whole.curves, whole.greedy)))
    assert [p.name for p in storage.checkpoints(folder)][-1] == "update-00000060.apnjax"


def test_checkpoint_options_that_would_lose_or_mix_runs_are_refused(tmp_path, capsys):
    folder = tmp_path / "checkpoints"
    assert cli.main(["train", "--updates", "20", "--seeds", "1", "--quiet",
                     "--checkpoint", str(folder)]) == 0
    before = sorted(p.name for p in folder.iterdir())
    # A second run into the same folder would overwrite the first one's checkpoints.
    assert cli.main(["train", "--updates", "20", "--seeds", "1", "--quiet",
                     "--checkpoint", str(folder)]) == 2
    assert "already holds checkpoints" in capsys.readouterr().err
    # Resuming with options of another run is refused, naming the option.
    assert cli.main(["train", "shear-II", "--resume", str(folder), "--quiet"]) == 2
    assert "preset = 'linear-I', not 'shear-II'" in capsys.readouterr().err
    assert cli.main(["train", "--resume", str(tmp_path), "--quiet"]) == 2
    assert "not a checkpoint folder" in capsys.readouterr().err
    assert sorted(p.name for p in folder.iterdir()) == before


def test_every_command_line_option_has_a_help_text():
    import argparse

    parser = cli._parser()
    commands = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    for name, sub in commands.choices.items():
        for action in sub._actions:
            if isinstance(action, argparse._HelpAction):
                continue
            assert action.help, f"apnjax {name} {action.option_strings or action.dest}"


def _field_file(path, **arrays):
    np.savez(path, **arrays)
    return str(path)


# In the slow suite (pytest -m slow): a training and a certified optimum; the --field file's checks
# are the default suite's
@pytest.mark.slow
def test_your_own_field_from_the_command_line_trains_and_gets_its_optimum(tmp_path, capsys):
    x = np.linspace(0.0, 2.0, 21)
    y = np.linspace(0.0, 1.0, 11)
    flow = _field_file(tmp_path / "flow.npz", fx=np.full((21, 11), 0.3), fy=np.zeros((21, 11)),
                       x=x, y=y)
    places = ["--start", "0.3", "0.5", "--target", "1.5", "0.5", "--dt", "0.1"]
    assert cli.main(["optimal", "--field", flow, *places, "--grid", "41"]) == 0
    out = capsys.readouterr().out
    # A uniform flow along the line: T* = (distance - radius) / (v0 + 0.3).
    time = float(out.split("T* = ")[1].split()[0])
    assert time == pytest.approx((1.2 - 0.1) / 1.3, rel=2e-3)
    assert cli.main(["train", "--field", flow, *places, "--updates", "2", "--seeds", "1",
                     "--quiet", "--out", str(tmp_path / "runs")]) == 0
    assert "field " in capsys.readouterr().out
    assert (tmp_path / "runs" / "flow" / "result.apnjax").is_file()


def test_a_bad_field_file_gets_a_one_line_error_naming_it(tmp_path, capsys):
    x, y = np.linspace(0, 1, 5), np.linspace(0, 1, 4)
    places = ["--start", "0.2", "0.2", "--target", "0.8", "0.8"]
    missing = _field_file(tmp_path / "missing.npz", fx=np.zeros((5, 4)), x=x, y=y)
    assert cli.main(["optimal", "--field", missing, *places]) == 2
    err = capsys.readouterr().err
    assert "missing.npz: missing array(s) fy" in err and len(err.strip().splitlines()) == 1
    shapes = _field_file(tmp_path / "shapes.npz", fx=np.zeros((4, 5)), fy=np.zeros((4, 5)),
                         x=x, y=y)
    assert cli.main(["optimal", "--field", shapes, *places]) == 2
    assert "shapes.npz: " in capsys.readouterr().err
    (tmp_path / "text.npz").write_text("not numpy")
    assert cli.main(["optimal", "--field", str(tmp_path / "text.npz"), *places]) == 2
    assert "text.npz: not a readable .npz" in capsys.readouterr().err
    assert cli.main(["optimal", "--field", missing]) == 2
    assert "--field needs --start" in capsys.readouterr().err


def _tensorboard_scalars(folder):
    """(tag, step, value) of every scalar in the TensorBoard event files of ``folder``."""
    import struct

    from tensorboardX.proto import event_pb2

    found = []
    for path in sorted(folder.glob("events.out.tfevents.*")):
        data = path.read_bytes()
        offset = 0
        while offset < len(data):  # TFRecord: length, its CRC, the record, its CRC
            (length,) = struct.unpack("<Q", data[offset:offset + 8])
            event = event_pb2.Event.FromString(data[offset + 12:offset + 12 + length])
            offset += 16 + length
            for value in event.summary.value:
                found.append((value.tag, event.step, value.simple_value))
    return found


def test_training_curves_go_to_tensorboard(tmp_path):
    pytest.importorskip("tensorboardX")
    from test_train import _fast

    from apnjax import training
    from apnjax.curve_log import tensorboard

    logdir = tmp_path / "tb"
    log = tensorboard(logdir)
    training.train(_fast(), seeds=2, progress=False, on_curve=log)  # curve points at 2 and 4
    log.close()
    scalars = _tensorboard_scalars(logdir)
    steps = sorted({step for tag, step, _ in scalars if tag == "greedy/reached_fraction"})
    assert steps == [2, 4]
    with pytest.raises(SystemExit):  # the command line takes the folder too
        cli.main(["train", "--tensorboard"])
    tags = {tag for tag, _, _ in scalars}
    assert {"episodes/mean_return", "rollout/agent_steps", "greedy/reached_fraction"} <= tags
    fractions = [v for tag, _, v in scalars if tag == "greedy/reached_fraction"]
    assert all(0.0 <= v <= 1.0 for v in fractions)
