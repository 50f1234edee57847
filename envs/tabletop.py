"""``zoo:tabletop``: MT3's task family — a Panda, one procedurally generated object (or two), five skills.

Each task is a skill × object instance(s) (:class:`TabletopTask`), named by MT3's templates
(:mod:`robozoo.collectors.retrieval.language`):

===========  ===============================  ==========================================  ==========================
skill        name                             start                                       success
===========  ===============================  ==========================================  ==========================
``pick``     pick up the box|mug|peg          object on the table                         lifted ≥ 5 cm
``push``     push the box|bowl to the <dir>   object on the table, gripper closed         moved ≥ 6 cm along <dir>
``insert``   insert the peg into the hole     peg held, hole fixed on the table           peg ≥ 1 cm into the opening, released
``place``    place the box|peg in the         object held, receptacle on the table        inside the receptacle, released
             bowl|mug
``open``     open the drawer                  drawer fixed on the table, facing the robot  tray pulled out ≥ 5 cm
===========  ===============================  ==========================================  ==========================

Directions are the world's as the robot sees it: left = +y, right = −y, back = +x (away), front
= −x. The *reference object* is the one whose pose fixes where the interaction starts: the
manipulated object for pick/push/open, the receptacle for insert/place. Its segmented point
cloud (``cloud``, world frame, rendered by the fixed ``front`` RGB-D camera at reset) is what
MT3 retrieves and estimates pose from; ``object_poses`` holds the ground truth (manipulated
object first, then the receptacle), for experts and for measuring pose error, never for MT3.

* **Robot.** robosuite's Panda MJCF and Panda gripper (files only; robosuite is not imported),
  joint position servos with gravity compensation, 2 ms physics, 20 Hz control (25 substeps).
* **Action** ``[-1, 1]^5``: the commanded grip-site target moves by ``a[:3] · 3 cm`` (world
  frame) and turns by ``a[3] · 0.25 rad`` about world z; ``a[4] > 0`` closes the gripper. The
  hand stays pointing down (x, y, z, yaw: MT3's 4-DoF). Each step, mink differential IK
  (3 QP solves) turns the commanded pose into joint targets. :func:`action_towards` is the
  inverse: the action that moves the command to a given pose.
* **Observation** (float32, 12): grip-site position (3), sin/cos of its yaw (2), finger
  opening (1), commanded position (3) and yaw (1), gripper command (1), ``t / max_steps`` (1).
* **Episode.** The object is placed at ``x ∈ [0.45, 0.6], y ∈ [-0.12, 0.12]`` with yaw in
  ``±yaw_range`` (default ±π/4; drawers face the robot, ±π/6); held objects start in the hand
  30 cm up. Terminates on success, truncates after ``max_steps``.

``task_family`` lists the tasks: ``split="seen"`` uses instance seeds ``0..n-1``, ``"unseen"``
seeds from 1000 on (held-out instances of the same classes), as MT3 evaluates.

>>> from robozoo.envs import make_env
>>> env = make_env("zoo:tabletop", task="pick/box/3")
>>> td = env.reset()
>>> env.language, td["observation"].shape, td["cloud"].shape[-1], env.action_spec.shape
('pick up the box', torch.Size([12]), 3, torch.Size([5]))
"""

from __future__ import annotations

import importlib.util
import itertools
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import mink
import mujoco
import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Binary, Unbounded

from .base import EnvOptionError, RobozooEnv
from .camera import MujocoRGBDCamera
from .objects import add_object, make_object, object_geoms

__all__ = ["TabletopEnv", "TabletopTask", "task_family", "spread_tasks", "action_towards", "pose_yaw", "topdown_pose", "SKILL_OBJECTS",
           "DIRECTIONS", "POS_SCALE", "YAW_SCALE", "R_DOWN"]

#: skill -> the (manipulated class, receptacle class or None) pairs of the family.
SKILL_OBJECTS: dict[str, tuple[tuple[str, str | None], ...]] = {
    "pick": (("box", None), ("mug", None), ("peg", None)),
    "push": (("box", None), ("bowl", None)),
    "insert": (("peg", "hole"),),
    "place": (("box", "bowl"), ("peg", "mug")),
    "open": (("drawer", None),),
}
#: push direction -> unit vector in the world (robot's view: left = +y, back = away = +x).
DIRECTIONS = {"left": (0.0, 1.0), "right": (0.0, -1.0), "back": (1.0, 0.0), "front": (-1.0, 0.0)}
POS_SCALE, YAW_SCALE = 0.03, 0.25  # an action of 1: 3 cm, 0.25 rad per step
#: The grip site's rotation at yaw 0: fingers close along world y, hand pointing down.
R_DOWN = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
WORKSPACE = (np.array([0.25, -0.35, 0.005]), np.array([0.75, 0.35, 0.5]))
_HOME_QPOS = np.array([0.0, -0.2, 0.0, -2.3, 0.0, 2.1, math.pi / 4])
_JOINTS = tuple(f"joint{i}" for i in range(1, 8))
_KP = (4500, 4500, 3500, 3500, 2000, 2000, 2000)
_SUBSTEPS, _TIMESTEP = 25, 0.002
_FINGER_OPEN = 0.04
_UNSEEN = 1000  # first instance seed of the unseen split


def topdown_pose(position, yaw: float) -> np.ndarray:
    """``[4, 4]`` grip-site pose at ``position``, hand down, turned by ``yaw`` about world z."""
    c, s = math.cos(yaw), math.sin(yaw)
    T = np.eye(4)
    T[:3, :3] = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ R_DOWN
    T[:3, 3] = position
    return T


def pose_yaw(T: np.ndarray) -> float:
    """The yaw of a (roughly) top-down grip-site pose: the angle of its finger axis (x) from world y."""
    return math.atan2(-T[0, 0], T[1, 0])


def _wrap(angle: float) -> float:
    return (angle + math.pi) % (2 * math.pi) - math.pi


def action_towards(command_pos: np.ndarray, command_yaw: float, target: np.ndarray, close: bool) -> np.ndarray:
    """The action ``[5]`` moving the commanded pose to ``target`` ``[4, 4]`` (clipped to one step)."""
    a = np.empty(5, dtype=np.float32)
    a[:3] = np.clip((target[:3, 3] - command_pos) / POS_SCALE, -1.0, 1.0)
    a[3] = np.clip(_wrap(pose_yaw(target) - command_yaw) / YAW_SCALE, -1.0, 1.0)
    a[4] = 1.0 if close else -1.0
    return a


@dataclass(frozen=True)
class TabletopTask:
    """One task: ``skill`` on instance ``seed`` of class ``obj`` (and ``other``/``other_seed``, the
    receptacle of insert/place), with a push ``direction``. ``id`` is ``"pick/box/3"``,
    ``"push/box/3/left"``, ``"insert/peg/2/hole/7"``; ``name`` the templated language."""

    skill: str
    obj: str
    seed: int
    other: str | None = None
    other_seed: int | None = None
    direction: str | None = None

    def __post_init__(self):
        pairs = SKILL_OBJECTS.get(self.skill)
        if pairs is None:
            raise EnvOptionError(f"unknown skill {self.skill!r}; the skills are {sorted(SKILL_OBJECTS)}")
        if (self.obj, self.other) not in pairs:
            raise EnvOptionError(f"skill {self.skill!r} takes (object, receptacle) in {list(pairs)}, got "
                                 f"({self.obj!r}, {self.other!r})")
        if (self.skill == "push") != (self.direction is not None) or (
                self.direction is not None and self.direction not in DIRECTIONS):
            raise EnvOptionError(f"a push needs a direction in {sorted(DIRECTIONS)} (and only a push has one), got "
                                 f"{self.direction!r}")
        if (self.other is None) != (self.other_seed is None):
            raise EnvOptionError("other and other_seed go together")

    @property
    def id(self) -> str:
        parts = [self.skill, self.obj, str(self.seed)]
        if self.other is not None:
            parts += [self.other, str(self.other_seed)]
        if self.direction is not None:
            parts.append(self.direction)
        return "/".join(parts)

    @property
    def name(self) -> str:
        if self.skill == "pick":
            return f"pick up the {self.obj}"
        if self.skill == "push":
            return f"push the {self.obj} to the {self.direction}"
        if self.skill == "insert":
            return f"insert the {self.obj} into the {self.other}"
        if self.skill == "place":
            return f"place the {self.obj} in the {self.other}"
        return f"open the {self.obj}"

    @property
    def held(self) -> bool:
        """Whether the manipulated object starts in the hand (insert, place)."""
        return self.other is not None

    @classmethod
    def parse(cls, task_id: str) -> "TabletopTask":
        """The inverse of :attr:`id`."""
        parts = str(task_id).split("/")
        try:
            if parts[0] == "push" and len(parts) == 4:
                return cls(parts[0], parts[1], int(parts[2]), direction=parts[3])
            if len(parts) == 5:
                return cls(parts[0], parts[1], int(parts[2]), parts[3], int(parts[4]))
            if len(parts) == 3:
                return cls(parts[0], parts[1], int(parts[2]))
        except ValueError as e:
            if isinstance(e, EnvOptionError):
                raise
        raise EnvOptionError(f"bad task id {task_id!r}: expected 'skill/class/seed' (e.g. 'pick/box/3'), "
                             "'push/box/3/left' or 'insert/peg/2/hole/7'")


def _fits(obj, other) -> bool:
    """Whether instance ``obj`` goes into receptacle ``other`` with a few mm to spare."""
    p, q = obj.params, other.params
    if other.cls == "hole":
        return p["width"] + 0.004 <= q["opening"] <= p["width"] + 0.008
    width = max(p["sx"], p["sy"]) * 2 ** 0.5 if obj.cls == "box" else p["width"] / 2 * 2 ** 0.5
    return width + 0.012 <= q["radius"] - 0.004


def task_family(instances: int = 8, split: str = "seen") -> list[TabletopTask]:
    """Every task of the family on ``instances`` instances per class: seeds ``0..instances-1``
    (``"seen"``) or from 1000 (``"unseen"``). Receptacles are paired with the first instance
    seed (from the object's own) that fits. With 8 instances: 24 pick, 64 push, 8 insert,
    16 place, 8 open = 120 tasks."""
    if split not in ("seen", "unseen"):
        raise EnvOptionError(f"split must be 'seen' or 'unseen', got {split!r}")
    first = 0 if split == "seen" else _UNSEEN
    tasks = []
    for skill, pairs in SKILL_OBJECTS.items():
        for obj, other in pairs:
            for seed in range(first, first + instances):
                if skill == "push":
                    tasks += [TabletopTask(skill, obj, seed, direction=d) for d in DIRECTIONS]
                elif other is None:
                    tasks.append(TabletopTask(skill, obj, seed))
                else:
                    inst = make_object(obj, seed)
                    other_seed = next(s for s in range(seed, seed + 10_000) if _fits(inst, make_object(other, s)))
                    tasks.append(TabletopTask(skill, obj, seed, other, other_seed))
    return tasks


def spread_tasks(n: int, split: str = "seen") -> list[TabletopTask]:
    """``n`` tasks, round-robin over the skills (then objects, instances), so any ``n`` covers every skill."""
    family = task_family(max(1, math.ceil(n / 15)), split)
    by_skill: dict[str, list[TabletopTask]] = {}
    for t in family:
        by_skill.setdefault(t.skill, []).append(t)
    order = [t for group in itertools.zip_longest(*by_skill.values()) for t in group if t is not None]
    return order[:n]


def _robosuite_assets() -> Path:
    spec = importlib.util.find_spec("robosuite")
    if spec is None or not spec.submodule_search_locations:
        raise EnvOptionError("zoo:tabletop uses robosuite's Panda model files, but robosuite is not installed: "
                             "pip install --no-deps robosuite==1.5.2 (see docs/ARCHITECTURE.md, Pins)")
    return Path(spec.submodule_search_locations[0]) / "models/assets"


def tabletop_scene(task: TabletopTask, camera_size: tuple[int, int]) -> mujoco.MjModel:
    """Panda + gripper on servos, a table plane, the task's objects (``obj``, and ``receptacle`` for a
    receptacle; holes and drawers are mocap bodies, moved per episode) and the ``front`` camera."""
    assets = _robosuite_assets()
    spec = mujoco.MjSpec.from_file(str(assets / "robots/panda/robot.xml"))
    for actuator in list(spec.actuators):
        spec.delete(actuator)
    gripper = mujoco.MjSpec.from_file(str(assets / "grippers/panda_gripper.xml"))
    spec.body("right_hand").add_frame().attach_body(gripper.body("right_gripper"), "gripper/", "")
    spec.option.timestep, spec.option.integrator = _TIMESTEP, mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    for body in spec.bodies:
        body.gravcomp = 1.0  # the servos hold joint targets; gravity is compensated as on the real arm
    for joint, kp in zip(_JOINTS, _KP):
        spec.add_actuator(name=joint, target=joint, trntype=mujoco.mjtTrn.mjTRN_JOINT, gainprm=[kp] + [0] * 9,
                          biastype=mujoco.mjtBias.mjBIAS_AFFINE, biasprm=[0, -kp, -kp / 10] + [0] * 7)
    spec.visual.global_.offwidth, spec.visual.global_.offheight = camera_size
    world = spec.worldbody
    world.add_light(pos=[0.5, 0, 1.5], dir=[0, 0, -1])
    world.add_geom(name="table", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[1.5, 1.5, 0.01], rgba=[0.85, 0.85, 0.8, 1])
    world.add_camera(name="front", pos=[1.15, 0.0, 0.7], xyaxes=[0, 1, 0, -0.6, 0, 0.8])
    add_object(spec, make_object(task.obj, task.seed), "obj", (2.0, 0.0, 0.0), mocap=True)
    if task.other is not None:
        add_object(spec, make_object(task.other, task.other_seed), "receptacle", (2.0, 1.0, 0.0), mocap=True,
                   rgba=(0.2, 0.5, 0.8, 1.0))
    return spec.compile()


class TabletopEnv(RobozooEnv):
    """One task of the family (see the module docstring). Unbatched.

    Args:
        name: ``"tabletop"``.
        task: a :class:`TabletopTask` or its id, e.g. ``"pick/box/3"``.
        max_steps: episode length before truncation (20 Hz steps).
        yaw_range: object yaw is uniform in ``±yaw_range`` (rad) about its canonical pose.
        cloud_points: size of the ``cloud`` entry: the reference object's points, resampled to this many
            (``cloud_valid`` marks real ones; all ``False`` when the object is out of view).
        camera_size: ``(width, height)`` of the RGB-D camera.
    """

    def __init__(self, name: str = "tabletop", *, task: TabletopTask | str = "pick/box/0", max_steps: int = 150,
                 yaw_range: float = math.pi / 4, cloud_points: int = 512, camera_size: tuple[int, int] = (640, 480),
                 device: Any = "cpu"):
        if name != "tabletop":
            raise EnvOptionError(f"unknown tabletop task {name!r}: the env is 'zoo:tabletop' (pick one with task=...)")
        task = task if isinstance(task, TabletopTask) else TabletopTask.parse(task)
        if not isinstance(max_steps, int) or max_steps < 1:
            raise EnvOptionError(f"max_steps must be a positive int, got {max_steps!r}")
        super().__init__(device=device, batch_size=[])
        self.task, self.max_steps, self.yaw_range, self.cloud_points = task, max_steps, float(yaw_range), cloud_points
        self.spec = "zoo:tabletop"
        self.options = dict(task=task.id, max_steps=max_steps, yaw_range=yaw_range, cloud_points=cloud_points,
                            camera_size=tuple(camera_size))
        self.language = task.name
        self.arm_names, self.subtask_names = ("arm",), ("success",)
        self.object_names = ("obj",) + (("receptacle",) if task.other else ())
        self.reference = "receptacle" if task.held else "obj"
        self.obj, self.other = make_object(task.obj, task.seed), (make_object(task.other, task.other_seed)
                                                                  if task.other else None)
        m = self.model = tabletop_scene(task, tuple(camera_size))
        self.data = mujoco.MjData(m)
        self._site = m.site("gripper/grip_site").id
        self._arm_act = np.array([m.actuator(j).id for j in _JOINTS])
        self._finger_act = np.array([m.actuator(f"gripper/gripper_finger_joint{i}").id for i in (1, 2)])
        self._finger_q = np.array([m.jnt_qposadr[m.joint(f"gripper/finger_joint{i}").id] for i in (1, 2)])
        self._arm_q = np.array([m.jnt_qposadr[m.joint(j).id] for j in _JOINTS])
        self._obj_body = m.body("obj").id
        self._slide_q = (int(m.jnt_qposadr[m.joint("obj/slide").id]) if task.obj == "drawer" else None)
        self._ref_body = m.body(self.reference).id
        self._ref_geoms = object_geoms(m, self.reference)
        # IK on its own MjData (mink's configuration), from the sim's joint angles each step
        self.configuration = mink.Configuration(m)
        self._frame_task = mink.FrameTask("gripper/grip_site", "site", position_cost=1.0, orientation_cost=1.0,
                                          lm_damping=1e-3)
        self._posture = mink.PostureTask(m, cost=1e-2)
        self._limits = [mink.ConfigurationLimit(m)]
        self._home = self.configuration.q.copy()
        self._home[self._arm_q] = _HOME_QPOS
        self._camera = None
        self._rng = np.random.default_rng()
        self._cmd_pos, self._cmd_yaw, self._grip = np.zeros(3), 0.0, -1.0
        self._start = np.zeros(3)  # the manipulated object's start position (success of pick/push)
        self._t = 0
        self._cloud = np.zeros((cloud_points, 3), np.float32), np.zeros(cloud_points, bool)
        self._state_dim = m.nq + m.nv + 7 * m.nmocap + 3 + 1 + 1 + 3
        self._build_specs(obs_dim=12, action_low=-1.0, action_high=1.0, action_dim=5, state_dim=self._state_dim,
                          gripper_dim=2)
        self.observation_spec["cloud"] = Unbounded(shape=(cloud_points, 3), dtype=torch.float32)
        self.observation_spec["cloud_valid"] = Binary(n=cloud_points, shape=(cloud_points,), dtype=torch.bool)

    # -- TorchRL API ------------------------------------------------------------------
    def _set_seed(self, seed: int | None) -> None:
        self._rng = np.random.default_rng(seed)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        self._sample_episode()
        self._t = 0
        self._cloud = self._render_cloud()
        return self._wrap(reward=False)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        a = np.clip(self.check_action(tensordict).detach().cpu().numpy().astype(np.float64), -1.0, 1.0)
        self._cmd_pos = np.clip(self._cmd_pos + a[:3] * POS_SCALE, *WORKSPACE)
        self._cmd_yaw = _wrap(self._cmd_yaw + a[3] * YAW_SCALE)
        self._grip = 1.0 if a[4] > 0 else -1.0
        self._servo(self._cmd_pos, self._cmd_yaw, self._grip)
        self._t += 1
        return self._wrap(reward=True)

    def _step_proc_data(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        return super()._step_proc_data(next_tensordict) if self.run_type_checks else next_tensordict

    # -- simulation ---------------------------------------------------------------------
    def _ik(self, pos: np.ndarray, yaw: float, iterations: int = 3) -> np.ndarray:
        cfg = self.configuration
        cfg.update(self.data.qpos.copy())
        self._posture.set_target(np.where(np.isin(np.arange(self.model.nq), self._arm_q), self._home, cfg.q))
        self._frame_task.set_target(mink.SE3.from_matrix(topdown_pose(pos, yaw)))
        for _ in range(iterations):
            v = mink.solve_ik(cfg, [self._frame_task, self._posture], 0.05, "daqp", damping=1e-3, limits=self._limits)
            cfg.integrate_inplace(v, 0.05)
        return cfg.q[self._arm_q]

    def _servo(self, pos: np.ndarray, yaw: float, grip: float, substeps: int = _SUBSTEPS) -> None:
        d = self.data
        d.ctrl[self._arm_act] = self._ik(pos, yaw)
        d.ctrl[self._finger_act] = (0.0, 0.0) if grip > 0 else (_FINGER_OPEN, -_FINGER_OPEN)
        mujoco.mj_step(self.model, d, nstep=substeps)

    def _place(self, body: str, pos, yaw: float) -> None:
        """Put a mocap body, or a free body (zero velocity), at ``pos`` turned by ``yaw``."""
        m, d = self.model, self.data
        quat = np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])
        b = m.body(body).id
        if m.body_mocapid[b] >= 0:
            d.mocap_pos[m.body_mocapid[b]], d.mocap_quat[m.body_mocapid[b]] = pos, quat
        else:
            adr, vadr = m.jnt_qposadr[m.body_jntadr[b]], m.jnt_dofadr[m.body_jntadr[b]]
            d.qpos[adr:adr + 3], d.qpos[adr + 3:adr + 7] = pos, quat
            d.qvel[vadr:vadr + 6] = 0.0

    def _sample_episode(self) -> None:
        m, d, rng, task = self.model, self.data, self._rng, self.task
        mujoco.mj_resetData(m, d)
        d.qpos[self._arm_q] = _HOME_QPOS
        yaw_range = math.pi / 6 if task.obj == "drawer" else self.yaw_range
        xy = rng.uniform([0.45, -0.12], [0.6, 0.12])
        yaw = float(rng.uniform(-yaw_range, yaw_range))
        if task.obj == "drawer":
            self._place("obj", [xy[0] + 0.05, xy[1], 0.0], math.pi + yaw)  # its tray slides out towards the robot
        elif task.held:
            self._place("receptacle", [xy[0], xy[1], 0.0], yaw)
        else:
            self._place("obj", [xy[0], xy[1], 0.0], yaw)
        mujoco.mj_forward(m, d)
        start = np.array([0.4, rng.uniform(-0.08, 0.08), 0.3]) if task.held else np.array([0.38, 0.0, 0.3])
        self._cmd_pos, self._cmd_yaw = start, 0.0
        self._grip = 1.0 if task.held or task.skill == "push" else -1.0
        for _ in range(20):  # reach the start pose kinematically
            d.qpos[self._arm_q] = self._ik(start, 0.0, iterations=5)
            mujoco.mj_kinematics(m, d)
        d.ctrl[self._arm_act] = d.qpos[self._arm_q]
        if task.held:  # the object in the closed hand: grip site 2 cm below its top (a box: at its middle)
            p = self.obj.params
            depth = p["sz"] if task.obj == "box" else p["height"] - 0.02
            half = p["sy"] if task.obj == "box" else p["width"] / 2
            self._place("obj", start - [0.0, 0.0, depth], 0.0)
            d.qpos[self._finger_q] = (half + 0.001, -half - 0.001)  # the fingers just clear the sides, then close
        self._settle()
        self._start = d.xpos[self._obj_body].copy()

    def _settle(self, substeps: int = 150) -> None:
        """Let the scene come to rest under the current command (objects drop onto the table or into the hand)."""
        for _ in range(substeps // _SUBSTEPS):
            self._servo(self._cmd_pos, self._cmd_yaw, self._grip)

    def _render_cloud(self) -> tuple[np.ndarray, np.ndarray]:
        if self._camera is None:
            w, h = self.options["camera_size"]
            self._camera = MujocoRGBDCamera(self.model, "front", w, h)
        points = self._camera.render(self.data).points(self._ref_geoms, max_depth=3.0)
        n = self.cloud_points
        cloud, valid = np.zeros((n, 3), np.float32), np.zeros(n, bool)
        if len(points):
            idx = self._rng.permutation(len(points))[:n] if len(points) >= n else np.arange(len(points))
            cloud[:len(idx)], valid[:len(idx)] = points[idx], True
        return cloud, valid

    def close(self, *, raise_if_closed: bool = True) -> None:
        """Free the camera's GL context (each env holds one; a long task loop must close its envs)."""
        if self._camera is not None:
            self._camera.close()
            self._camera = None
        super().close(raise_if_closed=raise_if_closed)

    def frame(self):
        """The ``front`` camera's current RGB-D frame (:class:`~robozoo.envs.camera.RGBDFrame`)."""
        if self._camera is None:
            self._render_cloud()
        return self._camera.render(self.data)

    # -- the task --------------------------------------------------------------------------
    def body_pose(self, body: str) -> np.ndarray:
        """World pose ``[4, 4]`` of a body (``"obj"``, ``"receptacle"``)."""
        b = self.model.body(body).id
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = self.data.xmat[b].reshape(3, 3), self.data.xpos[b]
        return T

    def is_success(self) -> bool:
        task, d, released = self.task, self.data, self._grip < 0
        pos = d.xpos[self._obj_body]
        if task.skill == "pick":
            return bool(pos[2] - self._start[2] >= 0.05)
        if task.skill == "push":
            return bool(np.dot(pos[:2] - self._start[:2], DIRECTIONS[task.direction]) >= 0.06)
        if task.skill == "open":
            return bool(d.qpos[self._slide_q] >= 0.05)
        base = d.xpos[self._ref_body]
        off = np.linalg.norm(pos[:2] - base[:2])
        if task.skill == "insert":
            return bool(released and pos[2] <= self.other.params["height"] - 0.01
                        and off < self.other.params["opening"] / 2)
        return bool(released and off < self.other.params["radius"] - 0.005 and pos[2] < self.other.params["height"])

    def eef_pose(self) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = self.data.site_xmat[self._site].reshape(3, 3), self.data.site_xpos[self._site]
        return T

    @property
    def command(self) -> tuple[np.ndarray, float, float]:
        """The commanded grip-site position, yaw and gripper command (> 0 closed)."""
        return self._cmd_pos.copy(), self._cmd_yaw, self._grip

    def _wrap(self, reward: bool) -> TensorDictBase:
        eef = self.eef_pose()
        yaw = pose_yaw(eef)
        fingers = self.data.qpos[self._finger_q]
        success = self.is_success()
        obs = np.concatenate([eef[:3, 3], [math.sin(yaw), math.cos(yaw), fingers[0] - fingers[1]], self._cmd_pos,
                              [self._cmd_yaw, self._grip, self._t / self.max_steps]]).astype(np.float32)
        poses = [self.body_pose("obj")] + ([self.body_pose("receptacle")] if self.task.other else [])
        truncated = reward and not success and self._t >= self.max_steps
        out = {
            "observation": obs, "eef_pose": eef[None].astype(np.float32),
            "object_poses": np.stack(poses).astype(np.float32), "gripper": fingers[None].astype(np.float32),
            "subtask_signals": np.array([success]), "success": np.array([success]), "state": self.get_state(),
            "cloud": self._cloud[0], "cloud_valid": self._cloud[1],
            "terminated": np.array([reward and success]), "truncated": np.array([truncated]),
            "done": np.array([reward and (success or truncated)]),
        }
        if reward:
            out["reward"] = np.array([float(success)], dtype=np.float32)
        return TensorDict._new_unsafe({k: torch.from_numpy(v) for k, v in out.items()}, batch_size=torch.Size([]),
                                      device=self.device)

    def get_state(self) -> np.ndarray:
        """``[qpos, qvel, mocap pos+quat, commanded pos (3), yaw, grip, object start (3)]`` float64."""
        d = self.data
        return np.concatenate([d.qpos, d.qvel, d.mocap_pos.ravel(), d.mocap_quat.ravel(), self._cmd_pos,
                               [self._cmd_yaw, self._grip], self._start])

    def reset_to(self, state) -> TensorDictBase:
        """Reset to a stored ``state`` (the step counter restarts; the cloud is re-rendered)."""
        state = np.asarray(state, dtype=np.float64).reshape(-1)
        if state.shape[0] != self._state_dim:
            raise ValueError(f"zoo:tabletop task {self.task.id!r} has a state of {self._state_dim} floats, got "
                             f"{state.shape[0]}: pass a 'state' recorded on the same task")
        m, d = self.model, self.data
        i = 0
        for arr, n in ((d.qpos, m.nq), (d.qvel, m.nv), (d.mocap_pos, 3 * m.nmocap), (d.mocap_quat, 4 * m.nmocap)):
            arr.reshape(-1)[:] = state[i:i + n]
            i += n
        self._cmd_pos, self._cmd_yaw, self._grip = state[i:i + 3].copy(), float(state[i + 3]), float(state[i + 4])
        self._start = state[i + 5:i + 8].copy()
        d.ctrl[self._arm_act] = d.qpos[self._arm_q]
        mujoco.mj_forward(m, d)
        self._t = 0
        self._cloud = self._render_cloud()
        return self._wrap(reward=False)
