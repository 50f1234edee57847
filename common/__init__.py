"""What every recipe shares: typed configs and their CLI, seeding, and the run folder.

- :mod:`robozoo.common.config`: :class:`RunConfig` (``--out --seed --smoke --resume
  --logger``), :func:`parse_config` (the CLI generated from a frozen dataclass with
  tyro), :func:`config_to_dict`, :func:`seed_everything`, :func:`global_rng_state` /
  :func:`set_global_rng_state` (checkpointable RNG states).
- :mod:`robozoo.common.run`: :class:`RunOutputs` (config.json, metrics.csv, torchrl
  logger, progress bar, atomic checkpoint.pt with resume, summary.json,
  learning_curve.png).
- :mod:`robozoo.common.cluster`: Ray start-up (a dead address named in seconds, workers at nice 0).
"""

from .config import (RunConfig, apply_smoke, config_to_dict, global_rng_state, parse_config, parse_env_options,
                     override_defaults, resolve_device, seed_everything, set_global_rng_state, to_jsonable)
from .run import NAMESPACES, RunOutputs, atomic_write

__all__ = [
    "RunConfig",
    "parse_config",
    "apply_smoke",
    "resolve_device",
    "override_defaults",
    "parse_env_options",
    "config_to_dict",
    "to_jsonable",
    "seed_everything",
    "global_rng_state",
    "set_global_rng_state",
    "RunOutputs",
    "NAMESPACES",
    "atomic_write",
]
