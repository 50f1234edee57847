"""The MimicGen generator: re-target source subtask segments to a new scene, stitch, execute, filter.

One generation attempt (Mandlekar et al. 2023, Sec. 4; steps 2-7 of NVlabs/mimicgen's
``DataGenerator.generate``):

1. reset the env to a new initial state (its own reset distribution: D0);
2. for each subtask ``i``, when the previous one is done: pick a source demo
   (:meth:`MimicGenPolicy.select`), cut its segment ``[start, end)`` (the boundaries moved by
   the subtask's random offsets), and re-target the segment's commanded poses to the
   subtask object's pose *now*: ``T'_t = T_obj,now · T_obj,src[start]⁻¹ · T_src,t``;
3. bridge from the last commanded pose to the segment's first with
   ``num_interpolation_steps`` linear/slerp waypoints (plus ``num_fixed_steps`` holds);
4. execute every waypoint as a delta-pose action from the *current* end effector
   (:func:`~.poses.action_from_target`), plus Gaussian noise σ (not on the bridge unless
   asked), clipped to ``[-1, 1]``; the gripper command is copied from the source;
5. keep the attempt if the task's ``success`` was on at any step.

:class:`MimicGenPolicy` does 2-4 lazily, one waypoint per step, from the TensorDict alone
(``eef_pose``, ``object_poses``): an empty waypoint queue is refilled with the next
subtask, so the choices use the scene as it is when each subtask starts.
"""

from __future__ import annotations

import time
from collections import deque
from typing import Callable, Sequence

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.envs.utils import step_mdp

from .poses import ControllerFrame, action_from_target, interpolate_poses, pose_distance, transform_poses
from .source import SourceDemo, add_target_poses
from .spec import TaskSpec

__all__ = ["MimicGenPolicy", "generate_attempt", "rollout", "Attempt", "end_episode"]


def end_episode(episode: TensorDictBase) -> TensorDictBase:
    """Mark an episode's last step as its end (``done``; ``truncated`` unless it terminated):
    a generated or trimmed demo ends where its trajectory does, not at the env's horizon."""
    nxt = episode.get("next")
    if not bool(nxt.get("done")[-1].any()):
        nxt.get("truncated")[-1] = True
        nxt.get("done")[-1] = True
    return episode


class MimicGenPolicy(TensorDictModuleBase):
    """The waypoint-following policy of one generation attempt (see the module docstring).

    Args:
        sources: the source demos (:func:`~.source.load_sources`).
        spec: the task spec.
        object_names: the env's ``object_names`` (to find each subtask's object).
        frames: the env's ``controller_frames()``.
        action_dim: the env's action size (dims no arm of the spec drives stay 0).
        rng: the attempt's random generator (selection, offsets, noise).
    """

    in_keys = ["eef_pose", "object_poses"]
    out_keys = ["action"]

    def __init__(self, sources: Sequence[SourceDemo], spec: TaskSpec, object_names: Sequence[str],
                 frames: Sequence[dict], action_dim: int, rng: np.random.Generator):
        super().__init__()
        self.sources, self.spec, self.rng = list(sources), spec, rng
        self.object_index = [None if s.object is None else list(object_names).index(s.object) for s in spec.subtasks]
        f = frames[spec.arm]
        self.frame, self.pose_slice, self.grip_slice = ControllerFrame.from_dict(f), f["pose"], f["gripper"]
        self.action_dim = action_dim
        self.reset()

    def reset(self) -> None:
        """Start a new attempt: fresh subtask offsets, no source picked, empty queue."""
        self.bounds = [src.bounds(self.spec, self.rng) for src in self.sources]
        self.subtask, self.src, self.last_target = 0, None, None
        self.src_demo_inds: list[int] = []
        self.queue: deque = deque()
        self._executed, self._settling = None, 0  # the last (target, gripper) commanded, steps spent settling

    @property
    def finished(self) -> bool:
        """Every subtask executed."""
        return self.subtask >= len(self.spec.subtasks) and not self.queue

    # -- 2. selection --------------------------------------------------------------------
    def select(self, i: int, eef: np.ndarray, obj_now: np.ndarray | None) -> int:
        """The source demo for subtask ``i`` by its strategy (MimicGen's ``select_source_demo``)."""
        sub = self.spec.subtasks[i]
        if sub.selection == "random" or (sub.selection == "nearest_neighbor_object" and obj_now is None):
            return int(self.rng.integers(len(self.sources)))
        dists = []
        for j, src in enumerate(self.sources):
            start = self.bounds[j][i][0]
            if sub.selection == "nearest_neighbor_object":
                # d_j = w_p ||p_obj - p_j|| + w_r angle(R_obj, R_j), the object at the segment start
                dists.append(pose_distance(obj_now, src.object_poses[start, self.object_index[i]],
                                           sub.pos_weight, sub.rot_weight))
            else:  # nearest_neighbor_robot_distance: current eef to the transformed first target
                first = self._segment(j, i, obj_now)[0][0]
                dists.append(pose_distance(eef, first, sub.pos_weight, sub.rot_weight))
        nearest = np.argsort(np.asarray(dists), kind="stable")[: sub.nn_k]
        return int(nearest[self.rng.integers(len(nearest))])

    # -- 2. re-targeting -----------------------------------------------------------------
    def _segment(self, j: int, i: int, obj_now: np.ndarray | None,
                 delta: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Source ``j``'s subtask ``i``: re-targeted commanded poses ``[L, 4, 4]`` and gripper commands
        (``delta``: a given world transform instead of the object's, as a coordinated pair shares)."""
        src, (start, end), arm = self.sources[j], self.bounds[j][i], self.spec.arm
        poses = src.target_pose[start:end, arm]
        if delta is not None:
            poses = delta @ poses
        elif obj_now is not None:  # T'_t = T_obj,now · T_obj,src[start]⁻¹ · T_src,t
            poses = transform_poses(poses, src.object_poses[start, self.object_index[i]], obj_now)
        return poses, src.gripper_action[start:end, arm]

    def _plan(self, eef: np.ndarray, objects: np.ndarray, src: int | None = None,
              delta: np.ndarray | None = None) -> None:
        """Queue subtask ``self.subtask``: bridge + re-targeted segment (``src``/``delta`` forced by a
        multi-arm coordination, :mod:`.multiarm`)."""
        i, sub = self.subtask, self.spec.subtasks[self.subtask]
        obj_now = None if self.object_index[i] is None else objects[self.object_index[i]]
        if src is not None:
            self.src = src
        elif self.src is None or self.spec.select_src_per_subtask:
            self.src = self.select(i, eef, obj_now)
        self.src_demo_inds.append(self.src)
        poses, grip = self._segment(self.src, i, obj_now, delta)
        # 3. bridge: from the last commanded pose (or the current eef) to the segment's first
        start = self.last_target if self.spec.interpolate_from_last_target and self.last_target is not None else eef
        bridge = interpolate_poses(start, poses[0], sub.num_interpolation_steps)
        bridge = np.concatenate([bridge, np.repeat(poses[:1], sub.num_fixed_steps, 0)])
        hold = self._last_grip if self.last_target is not None else grip[0]  # keep the gripper as it is
        noisy = sub.noise_during_interpolation
        self.queue.extend((p, hold, sub.action_noise if noisy else 0.0) for p in bridge)
        self.queue.extend((p, g, sub.action_noise) for p, g in zip(poses, grip))
        self.last_target, self._last_grip = poses[-1], grip[-1]
        self.subtask += 1

    # -- 4. execution --------------------------------------------------------------------
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        eef = tensordict.get("eef_pose")[self.spec.arm].double().numpy()
        while not self.queue and self.subtask < len(self.spec.subtasks):
            self._plan(eef, tensordict.get("object_poses").double().numpy())
        action = np.zeros(self.action_dim)
        if self.queue:
            target, grip, sigma = self.queue[0]
            if self._must_settle(eef, grip):  # hold the previous waypoint until the arm is there
                target, grip, sigma = self._executed[0], self._executed[1], 0.0
                self._settling += 1
            else:
                self.queue.popleft()
                self._settling = 0
            self._executed = (target, grip)
            a = action_from_target(eef, target, self.frame)  # a_pos = R_b^T (p* - p)/s_pos, a_rot likewise
            a = np.clip(a, -1.0, 1.0)
            if sigma > 0:
                a = np.clip(a + sigma * self.rng.standard_normal(6), -1.0, 1.0)
            action[self.pose_slice[0] : self.pose_slice[1]] = a
            if self.grip_slice is not None:
                action[self.grip_slice[0] : self.grip_slice[1]] = grip
        return tensordict.set("action", torch.as_tensor(action, dtype=torch.float32))

    def _must_settle(self, eef: np.ndarray, grip) -> bool:
        tol = self.spec.settle_tolerance
        if tol is None or self._executed is None or self._settling >= self.spec.max_settle_steps:
            return False
        last_target, last_grip = self._executed
        changes = np.any(np.asarray(grip) != np.asarray(last_grip))
        return bool(changes) and float(np.linalg.norm(eef[:3, 3] - last_target[:3, 3])) > tol


class Attempt:
    """One finished attempt: the episode (batch ``[T]``), whether it succeeded, and its sources."""

    __slots__ = ("episode", "success", "src_demo_inds", "seconds")

    def __init__(self, episode, success, src_demo_inds, seconds):
        self.episode, self.success, self.src_demo_inds, self.seconds = episode, success, src_demo_inds, seconds


def rollout(env, act: Callable[[TensorDictBase], TensorDictBase], stop: Callable[[int, int | None], bool],
            *, reset: bool = True, max_steps: int = 10_000) -> tuple[TensorDictBase, bool]:
    """Step an unbatched env with ``act`` until ``stop(steps, first_success)`` (checked before
    each step; ``first_success`` is the index of the first successful step or ``None``), the
    env's ``done``, or ``max_steps``. Returns the episode (batch ``[T]``, its last step marked
    done) and whether ``success`` was on at some step."""
    td = env.reset() if reset else None
    steps, first = [], None
    while len(steps) < max_steps and not stop(len(steps), first):
        td = env.step(act(td))
        steps.append(td)
        nxt = td.get("next")
        if first is None and bool(nxt.get("success").any()):
            first = len(steps) - 1
        if bool(nxt.get("done").any()):
            break
        td = step_mdp(td)
    if not steps:
        raise RuntimeError("the rollout produced no step: the policy had nothing to execute")
    return end_episode(torch.stack(steps)), first is not None


def generate_attempt(env, policy: MimicGenPolicy, frames: Sequence[dict], max_steps: int = 10_000) -> Attempt:
    """Run one attempt of ``policy`` in ``env`` (unbatched) from a fresh reset.

    The attempt ends when the policy has executed every waypoint, or at the env's
    horizon (``done``), or after ``max_steps``. The episode gets its own ``target_pose``, so a
    generated demo can itself be a source.
    """
    t0 = time.perf_counter()
    policy.reset()
    episode, success = rollout(env, policy, lambda t, first: policy.finished, max_steps=max_steps)
    return Attempt(add_target_poses(episode, frames), success, list(policy.src_demo_inds), time.perf_counter() - t0)
