"""Learning curves to TensorBoard, as RL users expect: ``train(cfg, on_curve=tensorboard(DIR))``.

``tensorboard(logdir)`` returns a callable that ``apnjax.train`` / ``resume`` call with every
new curve point (an ``apnjax.training.Curves`` of host arrays, one entry per seed) while the
run goes on; it writes the seeds' summary as scalars at the point's update count:
``greedy/reached_fraction``, ``greedy/median_time`` (over the arriving seeds),
``greedy/best_time``, ``episodes/mean_return``, ``episodes/mean_length``,
``episodes/success_rate``, ``rollout/live_fraction`` and ``rollout/agent_steps``. Needs the
``tensorboardX`` package (the ``tensorboard`` extra); the core never imports this module.
"""

from __future__ import annotations

import math

import numpy as np


def summary(point) -> dict[str, float]:
    """The scalars of one curve point, summarised over the seeds."""
    times = np.asarray(point.greedy_time, dtype=float).ravel()
    arriving = times[np.isfinite(times)]

    def mean(values):
        values = np.asarray(values, dtype=float).ravel()
        values = values[np.isfinite(values)]
        return float(values.mean()) if values.size else math.nan

    return {
        "greedy/reached_fraction": float(np.mean(np.asarray(point.greedy_reached))),
        "greedy/median_time": float(np.median(arriving)) if arriving.size else math.nan,
        "greedy/best_time": float(arriving.min()) if arriving.size else math.nan,
        "episodes/mean_return": mean(point.mean_return),
        "episodes/mean_length": mean(point.mean_length),
        "episodes/success_rate": mean(point.success_rate),
        "rollout/live_fraction": mean(point.live_fraction),
        "rollout/agent_steps": float(np.sum(np.asarray(point.agent_steps))),
    }


class tensorboard:  # noqa: N801 -- used like a function: on_curve=tensorboard(DIR)
    """Writes each curve point's ``summary`` to TensorBoard event files in ``logdir``.

    Raises:
        ImportError: tensorboardX is not installed (``pip install apnjax[tensorboard]``).
    """

    def __init__(self, logdir):
        try:
            from tensorboardX import SummaryWriter
        except ImportError as error:
            raise ImportError("--tensorboard needs tensorboardX: pip install "
                              "'apnjax[tensorboard]' (or tensorboardX)") from error
        self.writer = SummaryWriter(str(logdir))

    def __call__(self, point) -> None:
        update = int(np.asarray(point.update).ravel()[0])
        for tag, value in summary(point).items():
            if math.isfinite(value):
                self.writer.add_scalar(tag, value, global_step=update)
        self.writer.flush()

    def close(self) -> None:
        self.writer.close()


__all__ = ["summary", "tensorboard"]
