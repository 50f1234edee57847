"""robozoo: a TorchRL-based zoo of robot-learning agents that learn from few
demonstrations and from prior data.

The repository root is the package. Its folders, each with one job:

- ``robozoo.envs``: TorchRL environments (dm_control, robosuite, robozoo's own arms).
- ``robozoo.collectors``: everything that produces trajectories (rollouts,
  evaluation, scripted experts, retrieval and augmentation policies).
- ``robozoo.replay``: buffers, samplers and dataset readers/writers.
- ``robozoo.agents``: losses, networks and update rules.
- ``robozoo.hardware``: cameras, detectors and arm drivers.
- ``robozoo.common``: typed configs, seeding and run outputs shared by every recipe.
"""

import os

# Offscreen rendering without a display (EGL); dm_control and robosuite read this at import.
os.environ.setdefault("MUJOCO_GL", "egl")

__version__ = "0.1.0"
