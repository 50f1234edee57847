"""TorchRL environments with robozoo's keys: dm_control, robosuite and robozoo's own arms.

>>> from robozoo.envs import make_env
>>> env = make_env("zoo:reach-2dof")
>>> sorted(env.reset().keys())[:3]
['done', 'eef_pose', 'object_poses']
"""

from .base import EnvOptionError, RobozooEnv, observation_index
from .demo_resets import DemoStateResets
from .registry import FAMILIES, make_env, parse_spec

__all__ = ["make_env", "parse_spec", "FAMILIES", "RobozooEnv", "EnvOptionError", "DemoStateResets", "observation_index"]
