"""``controller="MINK_IK"``: a delta-pose arm controller for robosuite robots by mink differential IK.

DexMimicGen drives humanoid (GR1) arms by IK on end-effector targets. robosuite 1.5.2 offers two
composite controllers for it; neither works here:

- ``WHOLE_BODY_MINK_IK`` (GR1FixedLowerBody's default) is not registered: robosuite imports it
  only with its own pinned mink 0.0.5, which robozoo does not install (it pins numpy < 2);
- ``WHOLE_BODY_IK`` (GR1ArmsOnly's default) drifts: holding both grip sites at their own pose
  for 30 steps (1.5 s) moved them ~40 cm up (measured on TwoArmLift; recorded in docs/RESULTS.md).

So the arms' joint-position controllers (``JOINT_POSITION``, absolute) take joint targets that
this class solves with mink (the library robozoo's own arms use, ``envs/kinova.py``,
``envs/tabletop.py``), and the action each arm takes is **the same 6-D delta as OSC_POSE**: the
grip site's goal is ``p* = p + R_b (s_pos a_pos)``, ``R* = exp([R_b s_rot a_rot]_x) R`` from its
pose ``(p, R)`` when the step starts, ``R_b`` the robot base's world rotation, ``s_pos = 0.05``
m and ``s_rot = 0.5`` rad (OSC_POSE's scales). So everything that reads ``controller_frames()``
(MimicGen's target poses and actions) works unchanged on a humanoid; grippers and hands keep
robosuite's own commands. Each step: ``iterations`` QP solves (solver ``daqp``) of one
:class:`mink.FrameTask` per arm plus a light posture task towards where the joints are, from
the sim's joint angles, on mink's own copy of the data; only the arms' joints are read back.
"""

from __future__ import annotations

from typing import Any

import mink
import numpy as np
from scipy.spatial.transform import Rotation

__all__ = ["MinkArms", "POS_SCALE", "ROT_SCALE"]

POS_SCALE, ROT_SCALE = 0.05, 0.5  # OSC_POSE's output_max: metres / radians per unit action


class MinkArms:
    """Maps robozoo's per-arm delta-pose actions to the robosuite action of ``rs_env`` (see the module docstring).

    The robozoo action keeps robosuite's part order (e.g. GR1: ``right``, ``left``,
    ``right_gripper``, ``left_gripper``) with each arm's joint targets replaced by its 6-D delta.
    """

    def __init__(self, rs_env: Any, *, iterations: int = 8, dt: float = 0.05, posture_cost: float = 1e-3):
        model = rs_env.sim.model._model
        self.configuration = mink.Configuration(model)
        self.iterations, self.dt = int(iterations), float(dt)
        self.arms: list[dict[str, Any]] = []  # one per arm: site, qpos indices, slices in/out
        self.layout: list[tuple[slice, slice, bool]] = []  # (robozoo slice, robosuite slice, is_arm)
        ext = rs_off = 0
        for robot in rs_env.robots:
            cc = robot.composite_controller
            base = rs_env.sim.data.body_xmat[model.body(robot.robot_model.root_body).id].reshape(3, 3).copy()
            grippers = {}
            for part, (start, end) in cc._action_split_indexes.items():
                arm = part in robot.arms
                size = 6 if arm else end - start
                self.layout.append((slice(ext, ext + size), slice(rs_off + start, rs_off + end), arm))
                if arm:
                    site = model.site(robot.eef_site_id[part]).name
                    self.arms.append(dict(site=site, site_id=robot.eef_site_id[part], base_rotation=base,
                                          qpos=np.asarray(cc.part_controllers[part].qpos_index), ext=ext, part=part,
                                          rs=slice(rs_off + start, rs_off + end),
                                          task=mink.FrameTask(site, "site", position_cost=1.0, orientation_cost=1.0,
                                                              lm_damping=1e-3)))
                elif part.endswith("_gripper"):
                    grippers[part.removesuffix("_gripper")] = [ext, ext + size]
                ext += size
            for a in self.arms[len(self.arms) - len(robot.arms):]:  # this robot's arms: each its own gripper
                a["gripper"] = grippers.get(a["part"])
            rs_off += robot.action_dim
        self.action_dim, self.rs_action_dim = ext, rs_off
        self.posture = mink.PostureTask(model, cost=posture_cost)
        self.limits = [mink.ConfigurationLimit(model)]

    def action_bounds(self, rs_low: np.ndarray, rs_high: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The robozoo action's bounds: ``[-1, 1]`` for the arms, robosuite's own for the rest."""
        low, high = -np.ones(self.action_dim), np.ones(self.action_dim)
        for ext, rs, is_arm in self.layout:
            if not is_arm:
                low[ext], high[ext] = rs_low[rs], rs_high[rs]
        return low, high

    def frames(self) -> list[dict[str, Any]]:
        """``controller_frames()`` entries (pose / gripper slices in the robozoo action, base rotation, scales)."""
        return [dict(pose=[a["ext"], a["ext"] + 6], gripper=a["gripper"], base_rotation=a["base_rotation"].tolist(),
                     pos_scale=POS_SCALE, rot_scale=ROT_SCALE) for a in self.arms]

    def to_robosuite(self, action: np.ndarray, data: Any) -> np.ndarray:
        """The robosuite action (arm joint targets) for the robozoo ``action`` from the sim's ``data``."""
        action = np.asarray(action, dtype=np.float64)
        out = np.zeros(self.rs_action_dim)
        cfg = self.configuration
        cfg.update(np.asarray(data.qpos).copy())
        self.posture.set_target(cfg.q)  # the null space: stay where the joints are
        tasks = [self.posture]
        for arm in self.arms:
            a = np.clip(action[arm["ext"]:arm["ext"] + 6], -1.0, 1.0)
            R_b = arm["base_rotation"]
            p = np.asarray(data.site_xpos[arm["site_id"]])
            R = np.asarray(data.site_xmat[arm["site_id"]]).reshape(3, 3)
            goal = np.eye(4)
            goal[:3, 3] = p + R_b @ (POS_SCALE * a[:3])  # p* = p + R_b (s_pos a_pos)
            goal[:3, :3] = Rotation.from_rotvec(R_b @ (ROT_SCALE * a[3:6])).as_matrix() @ R  # exp([R_b s a_rot]x) R
            arm["task"].set_target(mink.SE3.from_matrix(goal))
            tasks.append(arm["task"])
        for _ in range(self.iterations):
            v = mink.solve_ik(cfg, tasks, self.dt, "daqp", damping=1e-3, limits=self.limits)
            cfg.integrate_inplace(v, self.dt)
        for ext, rs, is_arm in self.layout:
            if not is_arm:  # grippers and hands: robosuite's own commands, passed through
                out[rs] = action[ext]
        for arm in self.arms:
            out[arm["rs"]] = cfg.q[arm["qpos"]]
        return out
