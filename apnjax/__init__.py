"""apnjax: learn and certify minimum-time paths of active particles in flow and force fields."""

from apnjax import baselines, dynamics, env, fields, optimal
from apnjax.presets import PRESETS, Preset, preset

__all__ = ["PRESETS", "Preset", "baselines", "dynamics", "env", "fields", "optimal", "preset"]
__version__ = "0.1.0"
