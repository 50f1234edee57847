"""``dmc:<domain>-<task>``: a lean TorchRL wrapper over the dm_control suite.

Written directly on :func:`dm_control.suite.load` rather than on torchrl's
``DMControlEnv``, so that each step costs little over the suite's own ``env.step``: the
observation ``OrderedDict`` is flattened into one float32 buffer through precomputed
slices, poses are read from the raw ``MjData`` by precomputed geom ids, each step's
TensorDict is built with tensordict's unchecked constructor from a handful of fresh
tensors, and EnvBase's per-step reshaping of the reward and done keys is skipped (see
:meth:`DMCEnv._step_proc_data`). ``benchmarks/env_step.py`` measures the ratio.

Keys are those of :mod:`robozoo.envs.base`. ``reacher`` tasks also fill the robot-state
keys: ``eef_pose`` is the finger's pose ``[1, 4, 4]``, ``object_poses`` the target's
``[1, 4, 4]``, ``subtask_signals`` is ``("reached",)`` and ``success`` is "the finger
touches the target" (the suite's reward is > 0). Other domains have no arms, objects,
signals or success (``has_success`` is ``False``): their pose keys are ``[0, 4, 4]``.

>>> from robozoo.envs import make_env
>>> env = make_env("dmc:reacher-easy", max_steps=5)
>>> td = env.rollout(10)
>>> td["observation"].shape, td["next", "truncated"][-1].item()
(torch.Size([5, 6]), True)
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from dm_control import suite
from tensordict import TensorDict, TensorDictBase

from .base import EnvOptionError, RobozooEnv

__all__ = ["DMCEnv", "DOMAINS"]

_EMPTY = torch.Size([])


@dataclass(frozen=True)
class _DomainInfo:
    """What robozoo knows about a domain beyond the suite: poses, success, language."""

    language: str
    arm_geoms: tuple[str, ...] = ()  # geom giving each arm's end-effector pose
    object_geoms: tuple[str, ...] = ()  # geom giving each object's pose
    has_success: bool = False  # success == (suite reward > 0), reward being binary
    model_geoms: tuple[str, ...] = ()  # geoms the task re-places in the *model* at reset (part of the state)


#: Domains with robot-state keys; the others get the generic entry of :func:`_info`.
DOMAINS: dict[str, _DomainInfo] = {
    "reacher": _DomainInfo(
        language="move the finger tip into the red target",
        arm_geoms=("finger",),
        object_geoms=("target",),
        has_success=True,
        model_geoms=("target",),  # reacher moves model.geom_pos["target"] at each reset
    ),
}


def _info(domain: str, task: str) -> _DomainInfo:
    return DOMAINS.get(domain, _DomainInfo(language=f"dm_control {domain.replace('_', ' ')}: {task.replace('_', ' ')}"))


class DMCEnv(RobozooEnv):
    """One dm_control suite task as an unbatched (``batch_size=[]``) robozoo env.

    Args:
        name: ``"<domain>-<task>"`` from ``dm_control.suite.ALL_TASKS``, e.g. ``"reacher-easy"``,
            ``"cheetah-run"``, ``"ball_in_cup-catch"`` (unknown ones raise :class:`EnvOptionError`
            listing the valid ones).
        from_pixels: also return ``pixels`` uint8 ``[3, pixels_size, pixels_size]``.
        pixels_size: height and width of ``pixels``.
        camera_id: the camera of ``pixels`` and :meth:`render_frame`.
        max_steps: episode length in env steps; it replaces the suite's time limit
            (``None`` keeps the suite's: 1000 control steps for most tasks, divided by
            ``frame_skip``).
        sparse: reward ``float(success)``; only for tasks with a success (reacher).
        frame_skip: control steps per env step with the same action; rewards are summed.
        device: where the output tensors live.
    """

    # frame_skip is done inside _step; tells TorchRL not to wrap the env in a
    # FrameSkipTransform, which it does for any env with a ``frame_skip`` attribute.
    _has_frame_skip = True

    def __init__(
        self,
        name: str,
        *,
        from_pixels: bool = False,
        pixels_size: int = 84,
        camera_id: int = 0,
        max_steps: int | None = None,
        sparse: bool = False,
        frame_skip: int = 1,
        device: Any = "cpu",
    ):
        tasks = suite.TASKS_BY_DOMAIN
        domain, _, task = name.partition("-")
        if domain not in tasks:
            raise EnvOptionError(
                f"unknown dm_control domain {domain!r} in 'dmc:{name}': expected 'dmc:<domain>-<task>' "
                f"with domain one of {sorted(tasks)}"
            )
        if task not in tasks[domain]:
            raise EnvOptionError(
                f"unknown task {task!r} for dm_control domain {domain!r} in 'dmc:{name}': valid tasks are "
                f"{[f'dmc:{domain}-{t}' for t in tasks[domain]]}"
            )
        for opt, val in (("pixels_size", pixels_size), ("frame_skip", frame_skip), ("max_steps", max_steps)):
            if val is not None and (not isinstance(val, int) or isinstance(val, bool) or val < 1):
                raise EnvOptionError(f"{opt} must be a positive int, got {val!r}")
        if sparse and not _info(domain, task).has_success:
            with_success = [f"dmc:{d}-{t}" for d in DOMAINS if DOMAINS[d].has_success for t in tasks[d]]
            raise EnvOptionError(
                f"sparse=True needs a task with a success signal; 'dmc:{name}' has none. "
                f"Tasks with one: {with_success}; or drop sparse=True"
            )
        super().__init__(device=device, batch_size=[])
        info = _info(domain, task)
        self.spec = f"dmc:{domain}-{task}"
        self.options = dict(
            from_pixels=from_pixels, pixels_size=pixels_size, camera_id=camera_id,
            max_steps=max_steps, sparse=sparse, frame_skip=frame_skip,
        )
        self.language, self.has_success = info.language, info.has_success
        self.arm_names = ("arm",) if info.arm_geoms else ()
        self.object_names = info.object_geoms
        self.subtask_names = ("reached",) if info.has_success else ()
        self.from_pixels, self.pixels_size, self.camera_id = from_pixels, pixels_size, camera_id
        self.max_steps, self.sparse, self.frame_skip = max_steps, sparse, frame_skip

        task_kwargs = {} if max_steps is None else {"time_limit": float("inf")}
        self._env = suite.load(domain, task, task_kwargs=task_kwargs)
        self._physics = self._env.physics
        self._geom_ids = np.array(
            [self._physics.model.name2id(g, "geom") for g in info.arm_geoms + info.object_geoms], dtype=np.int64
        )
        self._n_arms = len(info.arm_geoms)
        self._slices, start = [], 0
        for key, spec in self._env.observation_spec().items():
            size = int(np.prod(spec.shape))
            self._slices.append((key, slice(start, start + size)))
            start += size
        self._obs_dim, self._t = start, 0
        # state = physics state (qpos, qvel, act) + the model positions the task randomises
        self._model_geom_ids = np.array([self._physics.model.name2id(g, "geom") for g in info.model_geoms], dtype=np.int64)
        self._physics_dim = int(self._physics.get_state().shape[0])
        act, self._state_dim = self._env.action_spec(), self._physics_dim + 3 * len(self._model_geom_ids)
        self._build_specs(
            obs_dim=self._obs_dim,
            action_low=torch.from_numpy(np.broadcast_to(act.minimum, act.shape).astype(np.float32)),
            action_high=torch.from_numpy(np.broadcast_to(act.maximum, act.shape).astype(np.float32)),
            action_dim=int(act.shape[0]),
            state_dim=self._state_dim,
            pixels_shape=(3, pixels_size, pixels_size) if from_pixels else None,
        )
        self._on_cpu = self.device is None or torch.device(self.device).type == "cpu"
        self._mjdata = self._physics.data.ptr  # the raw mujoco.MjData
        self._no_poses, self._no_signals = torch.zeros(0, 4, 4), torch.zeros(0, dtype=torch.bool)

    # -- TorchRL API -----------------------------------------------------------------
    def _set_seed(self, seed: int | None) -> None:
        # The same as suite.load(..., task_kwargs={"random": seed}): all of a suite task's
        # randomness (initial state, target) comes from task.random.
        self._env.task._random = np.random.RandomState(seed)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        timestep = self._env.reset()
        self._t = 0
        out = self._observe(timestep.observation, self._success_now())
        out["done"] = torch.zeros(1, dtype=torch.bool)
        out["terminated"] = torch.zeros(1, dtype=torch.bool)
        out["truncated"] = torch.zeros(1, dtype=torch.bool)
        return self._wrap(out)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get("action")
        action = (action if self._on_cpu else action.cpu()).numpy()
        reward = 0.0
        for _ in range(self.frame_skip):
            timestep = self._env.step(action)
            reward += timestep.reward or 0.0  # None if stepped past the end (suite auto-reset)
            if timestep.step_type == 2:  # dm_env.StepType.LAST
                break
        self._t += 1
        terminated = timestep.step_type == 2 and timestep.discount == 0.0
        truncated = not terminated and (
            timestep.step_type == 2 or (self.max_steps is not None and self._t >= self.max_steps)
        )
        success = self.has_success and (timestep.reward or 0.0) > 0.0
        if self.sparse:
            reward = float(success)
        out = self._observe(timestep.observation, success)
        out["reward"] = torch.full((1,), reward, dtype=torch.float32)
        out["terminated"] = torch.full((1,), terminated, dtype=torch.bool)
        out["truncated"] = torch.full((1,), truncated, dtype=torch.bool)
        out["done"] = torch.full((1,), terminated or truncated, dtype=torch.bool)
        return self._wrap(out)

    def _step_proc_data(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        # EnvBase reshapes the reward and fills missing done keys here (~20 µs a step);
        # _step already returns every key in its spec's shape, so skip it unless type checks are on.
        if self.run_type_checks:
            return super()._step_proc_data(next_tensordict)
        return next_tensordict

    # -- helpers ---------------------------------------------------------------------
    def _success_now(self) -> bool:
        """Success at the current state (reset has no reward to read it from)."""
        return self.has_success and self._env.task.get_reward(self._physics) > 0.0

    def _observe(self, observation: dict[str, np.ndarray], success: bool) -> dict[str, torch.Tensor]:
        """The observation entries, as fresh tensors (a rollout keeps every step's)."""
        obs = np.empty(self._obs_dim, dtype=np.float32)
        for key, sl in self._slices:
            obs[sl] = np.ravel(observation[key])
        d = self._mjdata
        flag = torch.full((1,), success, dtype=torch.bool)
        out = {
            "observation": torch.from_numpy(obs),
            "success": flag,
            # = physics.get_state() (read from the raw MjData: dm_control's accessors are
            # slower) + the model positions the task randomised (reacher's target)
            "state": torch.from_numpy(
                np.concatenate((d.qpos, d.qvel, d.act, self._physics.model.ptr.geom_pos[self._model_geom_ids].ravel()))
            ),
        }
        if len(self._geom_ids):
            poses = np.zeros((len(self._geom_ids), 4, 4), dtype=np.float32)
            poses[:, :3, :3] = d.geom_xmat[self._geom_ids].reshape(-1, 3, 3)
            poses[:, :3, 3] = d.geom_xpos[self._geom_ids]
            poses[:, 3, 3] = 1.0
            poses = torch.from_numpy(poses)
            out["eef_pose"], out["object_poses"] = poses[: self._n_arms], poses[self._n_arms :]
        else:  # zero-element tensors hold no data, so one instance can serve every step
            out["eef_pose"], out["object_poses"] = self._no_poses, self._no_poses
        out["subtask_signals"] = flag.clone() if self.subtask_names else self._no_signals
        if self.from_pixels:
            frame = self._physics.render(self.pixels_size, self.pixels_size, camera_id=self.camera_id)
            out["pixels"] = torch.from_numpy(np.ascontiguousarray(frame.transpose(2, 0, 1)))
        return out

    def _wrap(self, out: dict[str, torch.Tensor]) -> TensorDictBase:
        # The device must be set: torchrl moves (copies) every tensordict whose device differs.
        if self._on_cpu:
            return TensorDict._new_unsafe(out, batch_size=_EMPTY, device=self.device)
        return TensorDict(out, batch_size=_EMPTY, device=self.device)

    def reset_to(self, state: torch.Tensor | np.ndarray) -> TensorDictBase:
        """Set the physics to a stored ``state`` ``[S]`` (e.g. a demo's) and observe it.

        The physics state (qpos, qvel, act) and the model positions the task randomises
        (reacher's target) are restored.

        Returns:
            the observation entries (no done flags) of the restored state.
        """
        state = np.asarray(state, dtype=np.float64).reshape(-1)
        if state.shape[0] != self._state_dim:
            raise ValueError(
                f"{self.spec} has a state of {self._state_dim} floats "
                f"(qpos, qvel, act, randomised model positions), got {state.shape[0]}: "
                "pass a 'state' entry recorded on this task"
            )
        with self._physics.reset_context():
            if len(self._model_geom_ids):
                self._physics.model.ptr.geom_pos[self._model_geom_ids] = state[self._physics_dim :].reshape(-1, 3)
            self._physics.set_state(state[: self._physics_dim])
        # A new episode for the suite's counters too; else, after a time limit, its next
        # step would reset the physics itself.
        self._env._reset_next_step, self._env._step_count, self._t = False, 0, 0
        return self._wrap(self._observe(self._env.task.get_observation(self._physics), self._success_now()))

    def render_frame(self, height: int = 240, width: int = 320) -> np.ndarray:
        """An RGB ``[height, width, 3]`` uint8 frame from camera ``camera_id``, for videos."""
        return self._physics.render(height, width, camera_id=self.camera_id)
