"""apnjax: learn and certify minimum-time paths of active particles in flow and force fields."""

from apnjax import agents, baselines, config, dynamics, env, fields, obstacles, optimal
from apnjax.config import TrainConfig
from apnjax.evaluation import evaluate
from apnjax.polishing import polish
from apnjax.presets import PRESETS, WORLDS, Preset, preset
from apnjax.refinement import refine
from apnjax.storage import load, save
from apnjax.training import make_train, resume, sweep, train

__all__ = [
    "PRESETS", "Preset", "TrainConfig", "WORLDS", "agents", "baselines", "config", "dynamics",
    "env", "evaluate", "fields", "load", "make_train", "obstacles", "optimal", "polish", "preset",
    "refine", "resume", "save", "sweep", "train",
]
__version__ = "0.1.0"
