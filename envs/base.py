"""The keys every robozoo environment speaks, and their specs, built in one place.

Every env in :mod:`robozoo.envs` is a :class:`torchrl.envs.EnvBase` whose steps carry
the keys of DESIGN.md:

=====================  =====================================  ==========================================
key                    dtype / shape (after the batch dims)   meaning
=====================  =====================================  ==========================================
``observation``        float32 ``[D]``                        flat, what agents see
``pixels``             uint8 ``[C, H, W]`` (optional)         camera image
``eef_pose``           float32 ``[n_arms, 4, 4]``             end-effector pose per arm, world frame
``object_poses``       float32 ``[n_objects, 4, 4]``          pose per object (or target), world frame
``gripper``            float32 ``[n_arms, G]`` (optional)     gripper joint positions per arm
``subtask_signals``    bool ``[n_signals]``                   MimicGen-style subtask signals (e.g. grasp)
``state``              float64 ``[S]``                        simulator state, to reset a demo's step
``success``            bool ``[1]``                           task solved at this state
``action``             float32 ``[A]`` (int64 one-hot for     the command
                       discrete tasks)
``next/reward``        float32 ``[1]``
``next/done``,         bool ``[1]``                           ``done = terminated | truncated``
``next/terminated``,
``next/truncated``
=====================  =====================================  ==========================================

``success`` and the pose keys are observation entries, so they appear both at the root
(the current state) and under ``next`` (the state after the step), as TorchRL does with
every observation. The names behind the vectors (``subtask_names``, ``object_names``),
the task's ``language`` string and the ``env_args`` needed to rebuild the env are plain
attributes, written into demo files by :mod:`robozoo.replay.hdf5`.
"""

from __future__ import annotations

from typing import Any, Sequence

import torch
from torchrl.data import Binary, Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

__all__ = ["RobozooEnv", "EnvOptionError"]


class EnvOptionError(ValueError):
    """A bad env spec or option: the message names the bad value and the valid choices."""


class RobozooEnv(EnvBase):
    """Base class: stores the metadata attributes and builds the DESIGN.md specs.

    Subclasses set ``spec`` (the string given to :func:`robozoo.envs.make_env`), call
    :meth:`_build_specs` once in ``__init__``, and implement ``_reset``, ``_step`` and
    ``_set_seed`` as any TorchRL env does.
    """

    #: The spec string this env was made from, e.g. ``"zoo:reach-2dof"``.
    spec: str = ""
    #: Whether ``success`` means something for this task (it is ``False`` throughout otherwise).
    has_success: bool = True
    #: One sentence describing the task, stored with demos (MT3 retrieves by it).
    language: str = ""
    #: Names of the entries of ``subtask_signals``.
    subtask_names: tuple[str, ...] = ()
    #: Names of the entries of ``object_poses``.
    object_names: tuple[str, ...] = ()
    #: Names of the arms, in the order of ``eef_pose`` and ``gripper``.
    arm_names: tuple[str, ...] = ()
    #: The options given to :func:`make_env`; with ``spec`` they rebuild this env.
    options: dict[str, Any]

    def _build_specs(
        self,
        *,
        obs_dim: int,
        action_low: torch.Tensor | float | None = None,
        action_high: torch.Tensor | float | None = None,
        action_dim: int | None = None,
        num_discrete_actions: int | None = None,
        state_dim: int,
        gripper_dim: int = 0,
        pixels_shape: Sequence[int] | None = None,
    ) -> None:
        """Set observation, action, reward and done specs for the DESIGN.md keys.

        Args:
            obs_dim: length D of the flat float32 ``observation``.
            action_low, action_high, action_dim: a continuous box action in ``[low, high]^A``.
            num_discrete_actions: instead of a box, a discrete action with this many choices
                (TorchRL one-hot encoding, as DQN expects).
            state_dim: length S of the simulator ``state`` vector.
            gripper_dim: G, gripper joints per arm (0 leaves ``gripper`` out).
            pixels_shape: ``(C, H, W)`` of ``pixels``, or ``None`` for no camera.
        """
        B = tuple(self.batch_size)
        n_arms, n_obj, n_sig = len(self.arm_names), len(self.object_names), len(self.subtask_names)
        obs = {
            "observation": Unbounded(shape=(*B, obs_dim), dtype=torch.float32),
            "eef_pose": Unbounded(shape=(*B, n_arms, 4, 4), dtype=torch.float32),
            "object_poses": Unbounded(shape=(*B, n_obj, 4, 4), dtype=torch.float32),
            "subtask_signals": Binary(n=n_sig, shape=(*B, n_sig), dtype=torch.bool),
            "state": Unbounded(shape=(*B, state_dim), dtype=torch.float64),
            "success": Binary(n=1, shape=(*B, 1), dtype=torch.bool),
        }
        if gripper_dim:
            obs["gripper"] = Unbounded(shape=(*B, n_arms, gripper_dim), dtype=torch.float32)
        if pixels_shape is not None:
            obs["pixels"] = Bounded(0, 255, shape=(*B, *pixels_shape), dtype=torch.uint8)
        self.observation_spec = Composite(obs, shape=B)
        if num_discrete_actions is not None:
            from torchrl.data import OneHot

            self.action_spec = OneHot(num_discrete_actions, shape=(*B, num_discrete_actions), dtype=torch.int64)
        else:
            self.action_spec = Bounded(
                low=action_low, high=action_high, shape=(*B, action_dim), dtype=torch.float32
            )
        self.reward_spec = Unbounded(shape=(*B, 1), dtype=torch.float32)
        flag = lambda: Categorical(2, shape=(*B, 1), dtype=torch.bool)  # noqa: E731
        self.done_spec = Composite(done=flag(), terminated=flag(), truncated=flag(), shape=B)

    def env_args(self) -> dict[str, Any]:
        """What a demo file stores to rebuild this env: ``make_env(**env_args())`` does.

        Follows robomimic's ``env_args`` attribute (``env_name``, ``type``, ``env_kwargs``).
        """
        return {"env_name": self.spec, "type": "robozoo", "env_kwargs": dict(self.options)}

    def dataset_meta(self) -> dict[str, Any]:
        """Metadata the HDF5 writer stores beside the demos (names behind each vector)."""
        return {
            "env_args": self.env_args(),
            "language": self.language,
            "subtask_names": list(self.subtask_names),
            "object_names": list(self.object_names),
            "arm_names": list(self.arm_names),
        }

    def render_frame(self) -> "numpy.ndarray":  # noqa: F821
        """An RGB ``[H, W, 3]`` uint8 frame of the (first) env, for videos."""
        raise NotImplementedError(
            f"{type(self).__name__} cannot render: pass a rendering option when making it "
            "(see its docstring) or evaluate without video"
        )
