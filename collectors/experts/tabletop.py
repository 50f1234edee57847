"""The scripted expert of ``zoo:tabletop`` (MT3's task family): one demo per task, with its bottleneck.

Each skill is a bottleneck pose and a short interaction, both written in the reference object's
frame (its position and yaw; see :mod:`robozoo.envs.tabletop`) from the instance's dimensions,
and carried to the world by the object's pose at the start (``object_poses``, the only
privileged input). The expert reaches the bottleneck by MT3's own alignment path
(:func:`~robozoo.collectors.retrieval.demo.alignment_waypoints`: above, then down), so a demo's
alignment phase is what MT3Policy will reproduce, and then runs the interaction:

==========  ============================================  ===========================================
skill       bottleneck (object frame)                     interaction
==========  ============================================  ===========================================
pick box    centre, fingers across the narrower side       close, lift 12 cm
pick mug    on the rim opposite the handle, across it      close, lift 12 cm
pick peg    2 cm below its top                             close, lift 12 cm
push        2.5 cm behind it against the push direction    sweep 12 cm along the direction
insert      the held peg's tip 1.5 cm above the opening    lower it 3 cm, open, rise
place       the held object 2 cm above the rim, centred    lower it into the receptacle, open, rise
open        on the drawer's handle bar, across it          close, pull 8 cm, open
==========  ============================================  ===========================================

A parallel gripper turned by π is the same grasp, so every pose is folded to the wrist yaw
nearest zero (:func:`~robozoo.collectors.retrieval.demo.flip_gripper`).
"""

from __future__ import annotations

import math

import numpy as np
from tensordict import TensorDictBase

from ...envs.objects import HANDLE_OUT, make_object
from ...envs.tabletop import DIRECTIONS, TabletopTask, topdown_pose
from ..mimicgen.poses import interpolate_poses
from ..retrieval.demo import PlanFollower, alignment_waypoints, flip_gripper

__all__ = ["TabletopExpert", "skill_keypoints"]

LIFT, PUSH, PULL = 0.12, 0.12, 0.08


def _frame(ref: np.ndarray) -> tuple[np.ndarray, float]:
    """Position and yaw of a reference object's pose ``[4, 4]`` (objects rest upright)."""
    return ref[:3, 3].copy(), math.atan2(ref[1, 0], ref[0, 0])


def skill_keypoints(task: TabletopTask, ref: np.ndarray) -> tuple[np.ndarray, list[tuple[np.ndarray, bool, int]]]:
    """The bottleneck pose (world) and the interaction keypoints ``(pose, close, steps)`` of ``task``
    for the reference object at ``ref`` (``[4, 4]``, world)."""
    centre, yaw = _frame(ref)
    c, s = math.cos(yaw), math.sin(yaw)

    def at(x: float, y: float, z: float, turn: float = 0.0) -> np.ndarray:  # a pose in the object's frame
        return topdown_pose(centre + [c * x - s * y, s * x + c * y, z], yaw + turn)

    p = make_object(task.obj, task.seed).params
    if task.skill == "pick":
        if task.obj == "box":
            B = at(0, 0, max(p["sz"], 0.012), 0.0 if p["sy"] <= p["sx"] else math.pi / 2)
        elif task.obj == "mug":
            B = at(-(p["radius"] - 0.004), 0, p["height"] - 0.012, math.pi / 2)
        else:
            B = at(0, 0, p["height"] - 0.02)
        up = B.copy()
        up[2, 3] += LIFT
        return B, [(B, True, 8), (up, True, 12), (up, True, 4)]
    if task.skill == "push":
        d = np.array(DIRECTIONS[task.direction])
        local = np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1]])  # the direction in the object's frame
        extent = abs(local[0]) * p["sx"] + abs(local[1]) * p["sy"] if task.obj == "box" else p["radius"]
        back = -local * (extent + 0.025)
        B = at(back[0], back[1], 0.015, math.atan2(local[1], local[0]))
        end = B.copy()
        end[:2, 3] += d * PUSH
        return B, [(end, True, 14), (end, True, 4)]
    if task.skill == "open":
        q = p
        B = at(q["depth"] / 2 + HANDLE_OUT, 0, 0.03, math.pi / 2)
        out = B.copy()
        out[:2, 3] += PULL * np.array([c, s])  # the tray slides along the drawer's x
        return B, [(B, True, 8), (out, True, 12), (out, False, 4)]
    o = make_object(task.other, task.other_seed).params
    depth = p["sz"] if task.obj == "box" else p["height"] - 0.02  # grip site below the held object's top
    if task.skill == "insert":
        B = at(0, 0, o["height"] + 0.015 + depth)
        down = at(0, 0, o["height"] - 0.015 + depth)
    else:
        B = at(0, 0, o["height"] + 0.02 + depth)
        down = at(0, 0, 0.008 + 0.012 + depth)
    up = down.copy()
    up[2, 3] += 0.06
    return B, [(down, True, 12), (down, False, 5), (up, False, 5)]


class TabletopExpert(PlanFollower):
    """Bottleneck by MT3's alignment path, then the skill's interaction (module docstring).

    After an episode, ``self.poses`` / ``self.close`` hold the plan and ``self.bottleneck_index``
    where its interaction starts: what :class:`~robozoo.collectors.retrieval.demo.MT3Demo` cuts.
    """

    def __init__(self, task: TabletopTask | str) -> None:
        super().__init__()
        self.task = task if isinstance(task, TabletopTask) else TabletopTask.parse(task)
        self.bottleneck_index = 0

    def plan(self, td: TensorDictBase) -> tuple[np.ndarray, np.ndarray]:
        poses = td.get("object_poses").detach().cpu().numpy().astype(np.float64)
        obs = td.get("observation").detach().cpu().numpy().astype(np.float64)
        B, interaction = skill_keypoints(self.task, poses[1] if self.task.held else poses[0])
        keys = flip_gripper(np.stack([B] + [T for T, _, _ in interaction]))  # fold to the short wrist turn
        B = keys[0]
        start = topdown_pose(obs[6:9], float(obs[9]))
        align = alignment_waypoints(start, B)
        out, close = [align], [np.full(len(align), bool(obs[10] > 0))]
        prev = B
        for T, (_, c, n) in zip(keys[1:], interaction):
            out.append(interpolate_poses(prev, T, n) if not np.allclose(prev, T) else np.repeat(T[None], n, 0))
            close.append(np.full(n, c))
            prev = T
        plan = np.concatenate(out)
        self.bottleneck_index = len(align) - 1
        self.poses, self.close = plan, np.concatenate(close)
        return self.poses, self.close

