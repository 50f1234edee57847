"""MimicGen (Mandlekar et al., CoRL 2023) as a collector: a few source demos -> many.

- :mod:`.poses`: commanded pose <-> delta action (robosuite 1.5's base frame), the object
  transform, the interpolation bridge, the pose distance.
- :mod:`.spec`: :class:`Subtask` / :class:`TaskSpec` and the built-in robosuite :data:`TASKS`.
- :mod:`.source`: source demos' datagen info, subtask boundaries, :func:`prepare` for
  robomimic files recorded elsewhere.
- :mod:`.generate`: :class:`MimicGenPolicy` (select, re-target, stitch, execute) and one attempt.
- :mod:`.datagen`: :func:`collect_sources`, :func:`generate` (worker processes or Ray) and the
  Demo-Noise baseline.
- :mod:`.multiarm`: DexMimicGen's multi-arm generation: :class:`MultiArmSpec` (per-arm subtasks,
  coordination and ordering constraints), the :class:`Scheduler`, :class:`MultiArmPolicy`.

It reads only the env's TensorDict keys, ``controller_frames()`` and ``reset``/``reset_to``,
so any env that provides them can be augmented.
"""

from .datagen import GenerationShortfall, collect_sources, demo_noise_attempt, generate, progress_logger, sources_file
from .generate import Attempt, MimicGenPolicy, end_episode, generate_attempt, rollout
from .multiarm import (MULTI_ARM_TASKS, Coordination, MultiArmPolicy, MultiArmSpec, Ordering, Scheduler,
                       multi_arm_spec, simulate_schedule)
from .poses import (ControllerFrame, action_from_target, interpolate_poses, pose_distance, target_from_action,
                    transform_poses)
from .source import SourceDemo, SourceError, add_target_poses, load_sources, prepare, subtask_ends
from .spec import SELECTION_STRATEGIES, TASKS, Subtask, TaskSpec, task_spec

__all__ = [
    "GenerationShortfall",
    "collect_sources", "generate", "demo_noise_attempt", "progress_logger", "sources_file", "Attempt", "MimicGenPolicy", "end_episode", "generate_attempt",
    "rollout",
    "ControllerFrame", "action_from_target", "interpolate_poses", "pose_distance", "target_from_action",
    "transform_poses", "SourceDemo", "SourceError", "add_target_poses", "load_sources", "prepare", "subtask_ends",
    "SELECTION_STRATEGIES", "TASKS", "Subtask", "TaskSpec", "task_spec",
    "MULTI_ARM_TASKS", "Coordination", "MultiArmPolicy", "MultiArmSpec", "Ordering", "Scheduler", "multi_arm_spec",
    "simulate_schedule",
]
