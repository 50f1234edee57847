"""``robosuite:<Env>``: a lean TorchRL wrapper over robosuite 1.5 manipulation tasks.

TorchRL has no robosuite wrapper, so this one is written directly on
:func:`robosuite.make`. It adds little to robosuite's own ``env.step``: the key order and
buffer slices are computed once, the float entries of a step are written into one float32
buffer, and each step's TensorDict is built with tensordict's unchecked constructor (no
spec checks on the hot path).

Keys (those of :mod:`robozoo.envs.base`):

- ``observation`` float32 ``[D]``: robosuite's ``robot<i>_proprio-state`` vectors, robot by
  robot, then ``object-state`` (when ``object_obs``). Each is robosuite's own concatenation
  of that modality's observables in its observable order (for a Panda: ``joint_pos``,
  ``joint_pos_cos``, ``joint_pos_sin``, ``joint_vel``, ``joint_acc``, ``eef_pos``,
  ``eef_quat``, ``eef_quat_site``, ``gripper_qpos``, ``gripper_qvel``; for Lift:
  ``cube_pos``, ``cube_quat``, ``gripper_to_cube_pos``). ``env.observation_layout`` lists
  ``(name, slice)`` for every piece, ``env.observation_groups`` ``(key, slice)`` for each of
  robosuite's concatenations (``robot0_proprio-state``, ..., ``object-state``).
- ``eef_pose`` float32 ``[n_arms, 4, 4]``: world-frame pose of each arm's ``grip_site``
  (``sim.data.site_xpos`` / ``site_xmat``), every arm of every robot, in ``arm_names`` order
  (``robot0_right``, then ``robot0_left`` for a bimanual robot, then ``robot1_right``...).
  Two-arm tasks (TwoArmLift, TwoArmHandover, TwoArmTransport, TwoArmPegInHole) have 2 arms.
- ``object_poses`` float32 ``[n_obj, 4, 4]``: world-frame pose of the root body of each of
  ``env.model.mujoco_objects`` (names in ``object_names``; visual-only target markers of
  PickPlace included).
- ``gripper`` float32 ``[n_arms, G]``: gripper joint qpos per arm (Panda: 2 fingers, about
  ``+-0.04`` open, ``0`` closed); absent when no arm has a gripper (Wipe, TwoArmPegInHole).
- ``subtask_signals`` bool: robosuite's own checks (names in ``subtask_names``), e.g. Lift's
  ``("grasp",)`` from ``_check_grasp(gripper, cube)``; see :data:`SUBTASK_SIGNALS`.
- ``state`` float64 ``[S]``: ``sim.get_state().flatten()`` = ``[time, qpos, qvel]``, what
  robomimic stores as ``states`` and :meth:`RobosuiteEnv.reset_to` takes.
- ``success`` bool ``[1]``: ``env._check_success()``.
- ``pixels`` uint8 ``[3 * n_cams, H, W]`` with ``camera_obs``: each camera's image, rendered
  offscreen once per step with ``sim.render`` as robosuite's camera observables do, and flipped
  upright (MuJoCo/OpenGL returns rows bottom-up); cameras stacked along channels.
- ``next/reward`` float32: sparse (1 on success for most tasks) unless ``reward_shaping``.
- ``terminated`` is ``False`` (robosuite tasks do not end on success; only Wipe's early
  termination sets it), ``truncated`` is set at ``horizon``.

>>> from robozoo.envs import make_env
>>> env = make_env("robosuite:Lift", horizon=3)
>>> td = env.rollout(5)
>>> td["eef_pose"].shape, td["next", "truncated"][-1].item(), env.subtask_names
(torch.Size([3, 1, 4, 4]), True, ('grasp',))
"""

from __future__ import annotations

from typing import Any, Callable, Sequence

import mujoco
import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase

from .base import EnvOptionError, RobozooEnv

__all__ = ["RobosuiteEnv", "make_robosuite_env", "SUBTASK_SIGNALS", "LANGUAGE", "BROKEN_CONTROLLERS"]

_EMPTY = torch.Size([])

#: One sentence per task (stored with demos; MT3 retrieves by it).
LANGUAGE: dict[str, str] = {
    "Lift": "lift the cube",
    "Stack": "stack the red cube on the green cube",
    "NutAssembly": "fit the square nut on the square peg and the round nut on the round peg",
    "NutAssemblySingle": "fit a nut on its peg",
    "NutAssemblySquare": "fit the square nut on the square peg",
    "NutAssemblyRound": "fit the round nut on the round peg",
    "PickPlace": "place each object in its bin",
    "PickPlaceSingle": "place the object in its bin",
    "PickPlaceMilk": "place the milk carton in its bin",
    "PickPlaceBread": "place the bread in its bin",
    "PickPlaceCereal": "place the cereal box in its bin",
    "PickPlaceCan": "place the can in its bin",
    "Door": "open the door",
    "Wipe": "wipe the markings off the table",
    "ToolHang": "insert the frame into the stand and hang the tool on it",
    "TwoArmLift": "lift the pot with both arms",
    "TwoArmPegInHole": "insert the peg into the hole",
    "TwoArmHandover": "hand the hammer over from one arm to the other",
    "TwoArmTransport": "move the payload into the target bin and the trash into the trash bin",
}

# A signal builder gets the robosuite env and the per-arm gripper models (arm order of
# ``arm_names``) and returns ``[(name, check)]``, each check a no-argument bool callable.
_Signals = list[tuple[str, Callable[[], bool]]]


def _grasp(env, gripper, obj) -> Callable[[], bool]:
    return lambda: bool(env._check_grasp(gripper=gripper, object_geoms=obj))


def _lift_signals(env, grippers) -> _Signals:
    return [("grasp", _grasp(env, env.robots[0].gripper, env.cube))]


def _stack_signals(env, grippers) -> _Signals:
    return [("grasp", _grasp(env, env.robots[0].gripper, env.cubeA))]


def _nut_signals(env, grippers) -> _Signals:
    return [(f"grasp_{nut.name}", _grasp(env, env.robots[0].gripper, nut)) for nut in env.nuts]


def _pick_place_signals(env, grippers) -> _Signals:
    return [(f"grasp_{obj.name}", _grasp(env, env.robots[0].gripper, obj)) for obj in env.objects]


def _tool_hang_signals(env, grippers) -> _Signals:
    return [
        ("frame_assembled", lambda: bool(env._check_frame_assembled())),
        ("grasp_tool", _grasp(env, env.robots[0].gripper, env.tool)),
        ("tool_on_frame", lambda: bool(env._check_tool_on_frame())),
    ]


def _hook(env, hand, geoms) -> Callable[[], bool]:
    """A dexterous hand's hook grasp: its four fingers (not the thumb) touch ``geoms`` while curled
    (mean finger joint past 0.3 rad). robosuite's ``_check_grasp`` wants the thumb on the object
    too, which a hook round a bar touches only by chance."""
    fingers = hand.important_geoms["right_finger"]
    joints = [env.sim.model.get_joint_qpos_addr(j) for j in hand.joints if "thumb" not in j]
    return lambda: bool(env.check_contact(fingers, geoms) and np.mean(env.sim.data.qpos[joints]) > 0.3)


def _two_arm_lift_signals(env, grippers) -> _Signals:
    grasp = [_hook if g.dof > 1 else _grasp for g in grippers]  # Inspire hands: 6 finger commands
    return [
        ("arm0_grasp_handle0", grasp[0](env, grippers[0], env.pot.handle0_geoms)),
        ("arm1_grasp_handle1", grasp[1](env, grippers[1], env.pot.handle1_geoms)),
    ]


def _handover_signals(env, grippers) -> _Signals:
    return [
        ("arm0_grasp_hammer", _grasp(env, grippers[0], env.hammer)),
        ("arm1_grasp_handle", _grasp(env, grippers[1], env.hammer.handle_geoms)),
    ]


def _transport_signals(env, grippers) -> _Signals:
    """Arm 0 takes the lid off the start bin and picks the payload (hammer) out of it while arm 1
    moves the trash into the trash bin; arm 0 hands the hammer to arm 1, which puts it in the
    target bin. The grasps are DexMimicGen's per-arm subtask ends; the two "in bin" checks are
    robosuite's (contact with the bin's base)."""
    t = env.transport
    grasp0 = _grasp(env, grippers[0], t.payload)
    return [
        ("arm0_grasp_lid", _grasp(env, grippers[0], t.objects["lid"])),
        ("arm0_grasp_payload", grasp0),
        ("arm1_grasp_trash", _grasp(env, grippers[1], t.trash)),
        ("trash_in_trash_bin", lambda: bool(t.trash_in_trash_bin)),
        ("arm1_grasp_payload", _grasp(env, grippers[1], t.payload.handle_geoms)),
        ("payload_in_target_bin", lambda: bool(t.payload_in_target_bin)),
        # not robosuite's: arm 0 holds the hammer 5 cm above the start bin's walls (where its carry
        # to the hand-over may be replayed without the bridge turning the hammer inside the bin)
        ("arm0_lift_payload", lambda: grasp0() and t.payload_pos[2] > env.table_offsets[0][2] + env.bin_size[2] + 0.05),
        # not robosuite's: arm 0's grip site 9 cm from the hammer's centre, not touching it (after the
        # hand-over: its fingers are clear, so arm 1 may carry the hammer off without a tug)
        ("arm0_clear_payload", lambda: not grasp0() and env._gripper_to_target(
            grippers[0], t.payload.root_body, target_type="body", return_distance=True) > 0.09),
    ]


#: Task -> builder of its subtask signals, all robosuite's own checks. Tasks not listed
#: (Door, Wipe, TwoArmPegInHole: robosuite has no sub-step check for them) have none.
SUBTASK_SIGNALS: dict[str, Callable[..., _Signals]] = {
    "Lift": _lift_signals,
    "Stack": _stack_signals,
    **{n: _nut_signals for n in ("NutAssembly", "NutAssemblySingle", "NutAssemblySquare", "NutAssemblyRound")},
    **{
        n: _pick_place_signals
        for n in ("PickPlace", "PickPlaceSingle", "PickPlaceMilk", "PickPlaceBread", "PickPlaceCereal", "PickPlaceCan")
    },
    "ToolHang": _tool_hang_signals,
    "TwoArmLift": _two_arm_lift_signals,
    "TwoArmHandover": _handover_signals,
    "TwoArmTransport": _transport_signals,
}


#: Part controllers robosuite lists but cannot build (checked with robosuite 1.5.2).
BROKEN_CONTROLLERS: dict[str, str] = {
    "JOINT_VELOCITY": "its JointVelocityController assigns to the read-only property torque_compensation "
    "(AttributeError at construction)",
}


class RobosuiteEnv(RobozooEnv):
    """One robosuite task as an unbatched (``batch_size=[]``) robozoo env.

    Build it with :func:`make_robosuite_env` (or ``make_env("robosuite:<Env>", ...)``), which
    checks the options and makes the robosuite env; this class wraps an already made one.

    Args:
        rs_env: a ``robosuite`` ``ManipulationEnv`` made with ``ignore_done=True`` (this
            wrapper counts the ``horizon`` itself, so robosuite never refuses a step).
        name: the robosuite env name, e.g. ``"Lift"``.
        horizon: episode length in env steps; ``truncated`` is set at the last one.
        object_obs: append robosuite's ``object-state`` to ``observation``.
        camera_names: cameras stacked into ``pixels`` (empty for no ``pixels``).
        camera_size: height and width of each camera image in ``pixels``.
        render_camera: the default camera of :meth:`render_frame`.
        device: where the output tensors live.
        options: the options as given to :func:`make_robosuite_env`, kept for :meth:`env_args`.
    """

    def __init__(
        self,
        rs_env: Any,
        name: str,
        *,
        horizon: int,
        object_obs: bool = True,
        camera_names: Sequence[str] = (),
        camera_size: int = 84,
        render_camera: str = "agentview",
        device: Any = "cpu",
        options: dict[str, Any] | None = None,
        ik: Any = None,
    ):
        super().__init__(device=device, batch_size=[])
        self._env = rs_env
        self._ik = ik  # a MinkArms: robozoo delta-pose arm actions -> robosuite joint targets
        self.name = name
        self.spec = f"robosuite:{name}"
        self.options = dict(options or {})
        self.language = LANGUAGE.get(name, f"robosuite {name}")
        self.horizon = int(horizon)
        self.camera_names = tuple(camera_names)
        self.camera_size = int(camera_size)
        self.render_camera = render_camera
        self._hard_reset = bool(rs_env.hard_reset)
        self._t = 0

        obs = rs_env.reset()
        self._bind_sim()
        n_robots = len(rs_env.robots)
        self._obs_keys = [f"robot{i}_proprio-state" for i in range(n_robots)]
        if object_obs and "object-state" in obs:
            self._obs_keys.append("object-state")
        # (name, slice) of every observable inside `observation`, in robosuite's order.
        self.observation_layout: list[tuple[str, slice]] = []
        start = 0
        self._obs_slices = []  # public as observation_groups
        for key in self._obs_keys:
            modality = key[: -len("-state")]
            key_start = start
            for obs_name, observable in rs_env._observables.items():
                if observable.modality == modality and observable.is_enabled() and observable.is_active():
                    size = int(np.size(obs[obs_name]))
                    self.observation_layout.append((obs_name, slice(start, start + size)))
                    start += size
            if start - key_start != np.size(obs[key]):
                raise RuntimeError(
                    f"robosuite's {key!r} has {np.size(obs[key])} entries but its observables add up to "
                    f"{start - key_start}: this robosuite version orders observations differently than "
                    "robozoo expects (1.5.x); pin robosuite==1.5.2"
                )
            self._obs_slices.append((key, slice(key_start, start)))
        self._obs_dim = start
        self.observation_groups: list[tuple[str, slice]] = list(self._obs_slices)

        n_arms = len(self.arm_names)
        self._g_dim = max((len(ix) for ix in self._gripper_qpos), default=0)
        n_obj, G = len(self.object_names), self._g_dim
        # One float32 buffer per step: observation | eef poses | object poses | gripper | reward.
        sizes = {"observation": self._obs_dim, "eef_pose": n_arms * 16, "object_poses": n_obj * 16}
        if G:
            sizes["gripper"] = n_arms * G
        sizes["reward"] = 1
        self._float_slices, start = {}, 0
        for key, size in sizes.items():
            self._float_slices[key] = slice(start, start + size)
            start += size
        self._float_shapes = {
            "observation": (self._obs_dim,),
            "eef_pose": (n_arms, 4, 4),
            "object_poses": (n_obj, 4, 4),
            "gripper": (n_arms, G),
            "reward": (1,),
        }
        self._buf = np.zeros(start, dtype=np.float32)
        for key in ("eef_pose", "object_poses"):
            view = self._view(key)
            view[:, 3, 3] = 1.0
        # bool buffer: subtask signals | success | terminated | truncated | done
        n_sig = len(self.subtask_names)
        self._bool_buf = np.zeros(n_sig + 4, dtype=bool)
        self._n_sig = n_sig
        self._state_buf = np.zeros(self._sim.get_state().flatten().shape[0], dtype=np.float64)

        action_low, action_high = rs_env.action_spec
        if ik is not None:
            action_low, action_high = ik.action_bounds(action_low, action_high)
        self._build_specs(
            obs_dim=self._obs_dim,
            action_low=torch.as_tensor(action_low, dtype=torch.float32),
            action_high=torch.as_tensor(action_high, dtype=torch.float32),
            action_dim=int(np.size(action_low)),
            state_dim=int(self._state_buf.shape[0]),
            gripper_dim=G,
            pixels_shape=(3 * len(self.camera_names), self.camera_size, self.camera_size)
            if self.camera_names
            else None,
        )
        self._on_cpu = self.device is None or torch.device(self.device).type == "cpu"

    # -- setup -------------------------------------------------------------------------
    def _bind_sim(self) -> None:
        """(Re)resolve ids and checks against the current sim (a hard reset rebuilds it)."""
        env = self._env
        self._sim = env.sim
        model = env.sim.model
        arm_names, site_ids, gripper_qpos, grippers = [], [], [], []
        for i, robot in enumerate(env.robots):
            for arm in robot.arms:
                arm_names.append(f"robot{i}_{arm}")
                site_ids.append(robot.eef_site_id[arm])
                idx = robot._ref_gripper_joint_pos_indexes[arm] if robot.has_gripper[arm] else None
                gripper_qpos.append(np.asarray(idx if idx is not None else [], dtype=np.int64))
                grippers.append(robot.gripper[arm])
        self.arm_names = tuple(arm_names)
        self._site_ids = np.asarray(site_ids, dtype=np.int64)
        self._gripper_qpos = gripper_qpos
        objects = list(env.model.mujoco_objects)
        self.object_names = tuple(obj.name for obj in objects)
        self._body_ids = np.asarray([model.body_name2id(obj.root_body) for obj in objects], dtype=np.int64)
        builder = SUBTASK_SIGNALS.get(self.name)
        signals = builder(env, grippers) if builder is not None else []
        self.subtask_names = tuple(n for n, _ in signals)
        self._signal_fns = [fn for _, fn in signals]

    def _view(self, key: str) -> np.ndarray:
        return self._buf[self._float_slices[key]].reshape(self._float_shapes[key])

    # -- TorchRL API -------------------------------------------------------------------
    def _set_seed(self, seed: int | None) -> None:
        # Reseed robosuite's generator in place: the placement samplers and robot
        # initialisation noise hold references to this very object.
        self._env.rng.bit_generator.state = np.random.default_rng(seed).bit_generator.state

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        obs = self._env.reset()
        if self._hard_reset:
            self._bind_sim()
        self._t = 0
        return self._observe(obs, reward=None, terminated=False)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = self.check_action(tensordict)
        action = (action if self._on_cpu else action.cpu()).numpy()
        if self._ik is not None:
            action = self._ik.to_robosuite(action, self._sim.data)
        obs, reward, rs_done, _ = self._env.step(action)
        self._t += 1
        return self._observe(obs, reward=reward, terminated=bool(rs_done))

    # -- observation -------------------------------------------------------------------
    def _observe(self, obs: dict[str, np.ndarray], *, reward: float | None, terminated: bool) -> TensorDictBase:
        """Write one step's entries into the buffers and wrap them in a TensorDict."""
        buf, data = self._buf, self._sim.data
        # robosuite's last mj_step left the poses one physics substep behind qpos (mj_step
        # computes kinematics before integrating). Bring them up to the state: eef_pose is
        # then the pose the controller starts the next step from (its set_goal runs after a
        # sim.forward()), which MimicGen's commanded target poses are relative to. Physics is
        # unchanged: the next step's sim.forward() recomputes every derived quantity anyway.
        mujoco.mj_kinematics(self._sim.model._model, data._data)
        for key, sl in self._obs_slices:
            buf[sl] = obs[key]
        eef = self._view("eef_pose")
        eef[:, :3, :3] = data.site_xmat[self._site_ids].reshape(-1, 3, 3)
        eef[:, :3, 3] = data.site_xpos[self._site_ids]
        if len(self._body_ids):
            objs = self._view("object_poses")
            objs[:, :3, :3] = data.xmat[self._body_ids].reshape(-1, 3, 3)
            objs[:, :3, 3] = data.xpos[self._body_ids]
        if self._g_dim:
            grip = self._view("gripper")
            qpos = data.qpos
            for a, idx in enumerate(self._gripper_qpos):
                grip[a, : len(idx)] = qpos[idx]
        if reward is not None:
            buf[-1] = reward
        flags, n = self._bool_buf, self._n_sig
        for i, fn in enumerate(self._signal_fns):
            flags[i] = fn()
        flags[n] = self._env._check_success()
        truncated = not terminated and self._t >= self.horizon
        flags[n + 1], flags[n + 2], flags[n + 3] = terminated, truncated, terminated or truncated

        # One copy of each buffer per step; numpy views of the copy become tensors sharing
        # it (torch.from_numpy on a view is cheaper than slicing a tensor).
        floats, bools, from_numpy = buf.copy(), flags.copy(), torch.from_numpy
        shapes = self._float_shapes
        out = {
            key: from_numpy(floats[sl].reshape(shapes[key]))
            for key, sl in self._float_slices.items()
            if key != "reward" or reward is not None
        }
        out["subtask_signals"] = from_numpy(bools[:n])
        out["success"] = from_numpy(bools[n : n + 1])
        out["terminated"] = from_numpy(bools[n + 1 : n + 2])
        out["truncated"] = from_numpy(bools[n + 2 : n + 3])
        out["done"] = from_numpy(bools[n + 3 : n + 4])
        # == sim.get_state().flatten(), without building an MjSimState
        state, nq = self._state_buf, data.qpos.shape[0]
        state[0] = data.time
        state[1 : 1 + nq] = data.qpos
        state[1 + nq :] = data.qvel
        out["state"] = torch.from_numpy(state.copy())
        if self.camera_names:
            out["pixels"] = torch.from_numpy(self._pixels())
        if self._on_cpu:
            return TensorDict._new_unsafe(out, batch_size=_EMPTY, device=self.device)
        return TensorDict(out, batch_size=_EMPTY, device=self.device)

    def _pixels(self) -> np.ndarray:
        size, sim = self.camera_size, self._sim
        imgs = [sim.render(width=size, height=size, camera_name=cam) for cam in self.camera_names]
        img = imgs[0] if len(imgs) == 1 else np.concatenate(imgs, axis=-1)
        return np.ascontiguousarray(img[::-1].transpose(2, 0, 1))  # bottom-up rows -> upright CHW

    # -- demos and videos --------------------------------------------------------------
    def reset_to(self, state: torch.Tensor | np.ndarray) -> TensorDictBase:
        """Set the simulator to a stored flat ``state`` ``[S]`` (e.g. a demo's) and observe it.

        ``state`` is ``[time, qpos, qvel]`` as in the ``state`` key and robomimic's
        ``states``. The controllers' goals are reset to the new pose and the step counter
        restarts at 0 (an episode replayed from here gets the full ``horizon``). Only the
        physics state is restored: the model (e.g. Lift's cube size, drawn when the env was
        made) stays this env's, so replay in an env made with the same ``seed``.

        Args:
            state: float64 ``[S]``, ``S = 1 + nq + nv``.

        Returns:
            the observation entries and done flags (all ``False``) of the restored state.
        """
        state = np.asarray(state, dtype=np.float64).reshape(-1)
        expected = self.observation_spec["state"].shape[-1]
        if state.shape[0] != expected:
            raise ValueError(
                f"reset_to got a state of {state.shape[0]} entries, {self.spec} needs {expected} "
                "([time, qpos, qvel]); was it recorded in another task or robot?"
            )
        sim = self._sim
        sim.set_state_from_flattened(state)
        sim.forward()
        for robot in self._env.robots:
            robot.composite_controller.update_state()
            robot.composite_controller.reset()
        self._t = 0
        return self._observe(self._env._get_observations(force_update=True), reward=None, terminated=False)

    def render_frame(self, camera_name: str | None = None, height: int = 256, width: int = 256) -> np.ndarray:
        """An upright RGB ``[height, width, 3]`` uint8 frame rendered offscreen, for videos.

        Args:
            camera_name: a camera of the task's model (default: ``render_camera``, the first of
                the ``camera_names`` option).
            height, width: image size in pixels.
        """
        from robosuite.utils.binding_utils import MjRenderContextOffscreen

        sim = self._sim
        if sim._render_context_offscreen is None:
            MjRenderContextOffscreen(sim, device_id=-1)  # registers itself with the sim
        camera = camera_name or self.render_camera
        if camera not in sim.model.camera_names:
            raise ValueError(
                f"render_frame: no camera {camera!r} in {self.spec}; its cameras are {sim.model.camera_names}"
            )
        frame = sim.render(width=width, height=height, camera_name=camera)
        return np.ascontiguousarray(frame[::-1])  # MuJoCo returns rows bottom-up

    def controller_frames(self) -> list[dict[str, Any]]:
        """How each arm's action drives it, per arm in ``arm_names`` order, for demo generation.

        Each entry: ``pose`` and ``gripper`` (``[start, end)`` of the arm's pose delta and
        gripper command inside the flat action; ``gripper`` ``None`` without one), and for a
        delta-pose controller (OSC_POSE) ``base_rotation`` (the world rotation of the frame
        the deltas are read in: the arm's base with robosuite 1.5's ``input_ref_frame="base"``,
        the identity for ``"world"``), ``pos_scale`` and ``rot_scale`` (metres / radians per
        unit action, from ``output_max``). MimicGen maps commanded poses to actions and back
        with them (:mod:`robozoo.collectors.mimicgen.poses`).

        Raises:
            ValueError: an arm's controller is not an absolute-scale delta pose controller.
        """
        if self._ik is not None:
            return self._ik.frames()
        frames, offset = [], 0
        for robot in self._env.robots:
            cc = robot.composite_controller
            for arm in robot.arms:
                ctrl = cc.part_controllers[arm]
                start, end = cc._action_split_indexes[arm]
                grip = cc._action_split_indexes.get(f"{arm}_gripper")
                entry: dict[str, Any] = {
                    "pose": [offset + start, offset + end],
                    "gripper": None if grip is None else [offset + grip[0], offset + grip[1]],
                }
                if getattr(ctrl, "input_type", None) != "delta" or end - start != 6:
                    raise ValueError(
                        f"{self.spec}: arm {arm!r} uses {type(ctrl).__name__} (input_type "
                        f"{getattr(ctrl, 'input_type', None)!r}, {end - start} action dims); demo generation needs a "
                        "6-D delta pose controller: make the env with controller='OSC_POSE'"
                    )
                scale = (np.asarray(ctrl.output_max) - np.asarray(ctrl.output_min)) / (
                    np.asarray(ctrl.input_max) - np.asarray(ctrl.input_min)
                )
                if not (np.allclose(scale[:3], scale[0]) and np.allclose(scale[3:], scale[3])):
                    raise ValueError(f"{self.spec}: arm {arm!r} scales its axes unequally ({scale.tolist()})")
                base = np.asarray(ctrl.origin_ori) if ctrl.input_ref_frame == "base" else np.eye(3)
                entry.update(base_rotation=base.tolist(), pos_scale=float(scale[0]), rot_scale=float(scale[3]))
                frames.append(entry)
            offset += robot.action_dim
        return frames

    def dataset_meta(self) -> dict[str, Any]:
        meta = super().dataset_meta()
        try:
            meta["controller_frames"] = self.controller_frames()
        except ValueError:  # not a delta pose controller: nothing for MimicGen to record
            pass
        return meta

    @property
    def robosuite_env(self) -> Any:
        """The wrapped robosuite env (for code that needs simulator access; experts do not)."""
        return self._env


def _as_list(value: str | Sequence[str], what: str) -> list[str]:
    if isinstance(value, str):
        return [value]
    if isinstance(value, (list, tuple)) and all(isinstance(v, str) for v in value):
        return list(value)
    raise EnvOptionError(f"{what} must be a string or a list of strings, got {value!r}")


def _controller_config(robot: str, controller: str) -> dict[str, Any]:
    """robosuite 1.5 composite config: the robot's default one with ``controller`` on every arm.

    robosuite 1.5 replaced per-arm ``controller_configs`` by composite configs
    (``body_parts``: ``right``/``left`` arms, each with its ``gripper``, plus torso, base...).
    """
    from robosuite import load_composite_controller_config, load_part_controller_config

    config = load_composite_controller_config(robot=robot)
    if controller == "MINK_IK":  # joint targets from robozoo's mink IK (envs/mink_arms.py)
        config["type"] = "BASIC"
        for arm in ("right", "left"):
            if arm in config["body_parts"]:
                part = load_part_controller_config(default_controller="JOINT_POSITION")
                old = config["body_parts"][arm]
                if old.get("type") == "JOINT_POSITION":  # the robot's own stiffness (GR1: kp 1000), but
                    part["kp"] = old.get("kp", part.get("kp"))  # critically damped: GR1's kd 200 is ~4x that
                part.update(input_type="absolute", interpolation=None)  # and tracked 22 % of a step's goal
                part["gripper"] = old.get("gripper", {"type": "GRIP"})
                config["body_parts"][arm] = part
        return config
    for arm in ("right", "left"):
        if arm in config["body_parts"]:
            part = load_part_controller_config(default_controller=controller)
            part["gripper"] = config["body_parts"][arm].get("gripper", {"type": "GRIP"})
            config["body_parts"][arm] = part
    return config


def make_robosuite_env(
    name: str,
    *,
    robots: str | Sequence[str] | None = None,
    controller: str = "OSC_POSE",
    reward_shaping: bool = False,
    sparse: bool | None = None,
    horizon: int = 200,
    control_freq: int = 20,
    camera_obs: bool = False,
    camera_names: str | Sequence[str] = ("agentview",),
    camera_size: int = 84,
    env_configuration: str | None = None,
    object_obs: bool = True,
    hard_reset: bool = False,
    init_qpos: Sequence[Sequence[float] | None] | None = None,
    base_offset: Sequence[Sequence[float] | None] | None = None,
    object_rotation: Sequence[float] | None = None,
    seed: int | None = None,
    device: Any = "cpu",
) -> RobosuiteEnv:
    """Factory behind ``make_env("robosuite:<Env>")``.

    Args:
        name: a robosuite env, one of ``robosuite.ALL_ENVIRONMENTS`` (``"Lift"``, ``"Stack"``,
            ``"TwoArmLift"``, ...).
        robots: robot name(s) from ``robosuite.ALL_ROBOTS``. Default ``"Panda"``; two-arm
            tasks (``TwoArm*``) take two robots (default ``["Panda", "Panda"]``) or one
            bimanual robot (``"Baxter"``).
        controller: the arm part-controller of every arm, one of
            ``robosuite.ALL_PART_CONTROLLERS`` (``"OSC_POSE"``: 6-dim delta pose in the robot
            base frame, scaled to 5 cm and 0.5 rad per step, then 1 gripper entry, -1 open,
            +1 close), or ``"MINK_IK"``: the same delta-pose action, turned into the arms'
            joint targets by mink IK (:mod:`robozoo.envs.mink_arms`; the humanoid GR1's arms).
        reward_shaping: robosuite's dense reward; sparse (success only) by default.
        sparse: the option name every robozoo family shares; when given it sets
            ``reward_shaping = not sparse``.
        horizon: episode length in env steps (``truncated`` at the last).
        control_freq: policy steps per simulated second.
        camera_obs: add ``pixels`` uint8 ``[3 * len(camera_names), camera_size, camera_size]``.
        camera_names: camera(s) for ``pixels`` (and the default of ``render_frame``).
        camera_size: height and width of each camera image.
        env_configuration: two-arm tasks with two robots: ``"opposed"`` (robosuite's
            default) or ``"parallel"``.
        object_obs: include robosuite's ``object-state`` in ``observation``.
        init_qpos: one joint configuration (or ``None``: the robot's own) per robot, where each
            reset puts it (before robosuite's initialization noise). DexMimicGen's
            PandaDexRH/LH TwoArmLift starts the hands 12 cm higher than robosuite's Panda pose,
            whose long fingers would hang inside the pot's handles.
        base_offset: one world-frame shift (m, or ``None``) per fixed-base robot, applied to its
            base body once the model is built. robosuite places GR1ArmsOnly 55 cm behind
            TwoArmLift's pot, out of its hands' reach; DexMimicGen's GR1 tasks stand it closer.
        object_rotation: ``(low, high)`` yaw range (rad) of robosuite's placement sampler for the
            task's objects (TwoArmLift's pot: ``(2π/3, 4π/3)``). With GR1 in front of the pot the
            handles must face its hands: DexMimicGen's GR1 lift turns the pot little.
        hard_reset: rebuild the MuJoCo model at every reset as robosuite does by default
            (slow; re-draws model-level randomness such as Lift's cube size). Off by default:
            the model is built once, from ``seed``.
        seed: seed of robosuite's generator at construction (model randomness and the first
            placements); ``env.set_seed`` reseeds the placements later. ``None`` draws it from
            numpy's global RNG (robosuite itself would take OS entropy), so after
            ``seed_everything`` the same code builds the same model (a resumed run's replay
            and a repeated run depend on it).
        device: where the output tensors live.

    Returns:
        a :class:`RobosuiteEnv` with ``batch_size=[]``.

    Raises:
        EnvOptionError: for an unknown env, robot or controller (listing the valid ones), a
            robot count the task does not take, or another option robosuite rejects.
    """
    if sparse is not None:
        reward_shaping = not sparse
    import robosuite
    from robosuite.environments.base import REGISTERED_ENVS
    from robosuite.environments.manipulation.two_arm_env import TwoArmEnv
    from robosuite.utils.robot_utils import check_bimanual

    if name not in robosuite.ALL_ENVIRONMENTS:
        raise EnvOptionError(
            f"unknown robosuite env {name!r}: expected one of {sorted(robosuite.ALL_ENVIRONMENTS)} "
            "(e.g. 'robosuite:Lift')"
        )
    two_arm = issubclass(REGISTERED_ENVS[name], TwoArmEnv)
    robot_list = _as_list(robots if robots is not None else (["Panda", "Panda"] if two_arm else "Panda"), "robots")
    unknown = [r for r in robot_list if r not in robosuite.ALL_ROBOTS]
    if unknown:
        raise EnvOptionError(
            f"unknown robosuite robot(s) {unknown} for {name!r}: expected names from {sorted(robosuite.ALL_ROBOTS)}"
        )
    if two_arm:
        if len(robot_list) == 1 and not check_bimanual(robot_list[0]):
            raise EnvOptionError(
                f"{name!r} is a two-arm task: got the single one-arm robot {robot_list}; pass two robots "
                "(e.g. robots=['Panda', 'Panda']) or one bimanual robot (robots='Baxter')"
            )
        if len(robot_list) not in (1, 2):
            raise EnvOptionError(
                f"{name!r} is a two-arm task: it takes 2 robots or 1 bimanual robot, "
                f"got {len(robot_list)}: {robot_list}"
            )
        if env_configuration not in (None, "default", "opposed", "parallel"):
            raise EnvOptionError(
                f"env_configuration for {name!r} must be 'opposed', 'parallel' or None (robosuite's default, "
                f"'opposed'), got {env_configuration!r}"
            )
        if env_configuration not in (None, "default") and len(robot_list) == 1:
            raise EnvOptionError(
                f"env_configuration={env_configuration!r} places two robots; {name!r} with the single bimanual "
                f"robot {robot_list[0]!r} takes env_configuration=None"
            )
    else:
        if len(robot_list) != 1:
            raise EnvOptionError(
                f"{name!r} is a one-robot task: got {len(robot_list)} robots {robot_list}; pass one, e.g. "
                "robots='Panda' (two-arm tasks are the TwoArm* envs)"
            )
        if env_configuration is not None:
            raise EnvOptionError(
                f"env_configuration only applies to two-arm tasks (TwoArm*); {name!r} got {env_configuration!r}: "
                "leave it None"
            )
    if controller not in robosuite.ALL_PART_CONTROLLERS and controller != "MINK_IK":
        raise EnvOptionError(
            f"unknown arm controller {controller!r}: expected one of {list(robosuite.ALL_PART_CONTROLLERS)} "
            "(robosuite part-controller names) or 'MINK_IK' (robozoo's delta-pose IK, for humanoid arms)"
        )
    if controller in BROKEN_CONTROLLERS:
        working = [c for c in robosuite.ALL_PART_CONTROLLERS if c not in BROKEN_CONTROLLERS]
        raise EnvOptionError(
            f"arm controller {controller!r} does not build in robosuite {robosuite.__version__}: "
            f"{BROKEN_CONTROLLERS[controller]}; use one of {working}"
        )
    for opt, value in (("horizon", horizon), ("control_freq", control_freq), ("camera_size", camera_size)):
        if not isinstance(value, (int, np.integer)) or isinstance(value, bool) or value < 1:
            raise EnvOptionError(f"{opt} must be a positive integer, got {value!r}")
    cams = _as_list(camera_names, "camera_names")
    if camera_obs and not cams:
        raise EnvOptionError("camera_obs=True needs at least one camera in camera_names, got none")

    if seed is None:
        seed = int(np.random.randint(2**31))
    kwargs: dict[str, Any] = dict(
        robots=robot_list if len(robot_list) > 1 else robot_list[0],
        controller_configs=[_controller_config(r, controller) for r in robot_list],
        reward_shaping=reward_shaping,
        horizon=horizon,
        control_freq=control_freq,
        ignore_done=True,  # the wrapper counts the horizon; robosuite would refuse steps past it
        hard_reset=hard_reset,
        has_renderer=False,
        has_offscreen_renderer=camera_obs,
        use_camera_obs=False,  # pixels are rendered by the wrapper (one sim.render per camera per step)
        use_object_obs=object_obs,
        seed=seed,
    )
    if two_arm and env_configuration is not None:
        kwargs["env_configuration"] = env_configuration
    try:
        rs_env = robosuite.make(name, **kwargs)
    except (ValueError, AssertionError, KeyError) as err:
        raise EnvOptionError(
            f"robosuite.make({name!r}) rejected the options (robots={robot_list}, controller={controller!r}, "
            f"env_configuration={env_configuration!r}): {type(err).__name__}: {err}"
        ) from err
    if init_qpos is not None:
        if len(init_qpos) != len(rs_env.robots):
            raise EnvOptionError(f"init_qpos gives {len(init_qpos)} configuration(s) for {len(rs_env.robots)} robot(s) "
                                 f"{robot_list}: give one per robot (None keeps a robot's own)")
        for robot, q in zip(rs_env.robots, init_qpos):
            if q is None:
                continue
            n = len(robot.init_qpos)
            if len(q) != n or not np.isfinite(np.asarray(q, dtype=float)).all():
                raise EnvOptionError(f"init_qpos for {robot.name} must be {n} finite joint angles, got {list(q)}")
            robot.init_qpos = np.asarray(q, dtype=float)  # read by every robot.reset()
        init_qpos = [None if q is None else [float(v) for v in q] for q in init_qpos]
    if base_offset is not None:
        if len(base_offset) != len(rs_env.robots):
            raise EnvOptionError(f"base_offset gives {len(base_offset)} shift(s) for {len(rs_env.robots)} robot(s) "
                                 f"{robot_list}: give one per robot (None keeps a robot where robosuite puts it)")
        if hard_reset:
            raise EnvOptionError("base_offset moves the built model's bodies, which hard_reset=True rebuilds every "
                                 "reset: use one or the other")
        model = rs_env.sim.model
        for robot, shift in zip(rs_env.robots, base_offset):
            if shift is None:
                continue
            if len(shift) != 3 or not np.isfinite(np.asarray(shift, dtype=float)).all():
                raise EnvOptionError(f"base_offset for {robot.name} must be 3 finite numbers (m), got {list(shift)}")
            body = model.body_name2id(robot.robot_model.root_body)
            if model.body_parentid[body] != 0:
                raise EnvOptionError(f"base_offset: {robot.name}'s base is not attached to the world")
            model.body_pos[body] += np.asarray(shift, dtype=float)
        rs_env.sim.forward()
        base_offset = [None if v is None else [float(x) for x in v] for v in base_offset]
    if object_rotation is not None:
        sampler = getattr(rs_env, "placement_initializer", None)
        if sampler is None or not hasattr(sampler, "rotation"):
            raise EnvOptionError(f"object_rotation: {name!r} has no placement sampler with a rotation range")
        lo, hi = (float(v) for v in object_rotation)
        if not (np.isfinite([lo, hi]).all() and lo <= hi):
            raise EnvOptionError(f"object_rotation must be (low, high) finite radians with low <= high, got "
                                 f"{list(object_rotation)}")
        sampler.rotation = (lo, hi)  # read by every reset's placement
        object_rotation = [lo, hi]
    unknown_cams = [c for c in cams if c not in rs_env.sim.model.camera_names]
    if camera_obs and unknown_cams:
        raise EnvOptionError(
            f"unknown camera(s) {unknown_cams} for {name!r} with robots {robot_list}: its cameras are "
            f"{list(rs_env.sim.model.camera_names)}"
        )

    options = dict(
        robots=robot_list if len(robot_list) > 1 else robot_list[0],
        controller=controller,
        reward_shaping=reward_shaping,
        horizon=horizon,
        control_freq=control_freq,
        camera_obs=camera_obs,
        camera_names=cams,
        camera_size=camera_size,
        env_configuration=env_configuration,
        object_obs=object_obs,
        hard_reset=hard_reset,
        seed=seed,
    )
    if init_qpos is not None:
        options["init_qpos"] = init_qpos
    if base_offset is not None:
        options["base_offset"] = base_offset
    if object_rotation is not None:
        options["object_rotation"] = object_rotation
    if str(device) != "cpu":
        options["device"] = str(device)
    ik = None
    if controller == "MINK_IK":
        from .mink_arms import MinkArms

        ik = MinkArms(rs_env)
    return RobosuiteEnv(
        rs_env,
        name,
        ik=ik,
        horizon=horizon,
        object_obs=object_obs,
        camera_names=cams if camera_obs else (),
        camera_size=camera_size,
        render_camera=cams[0] if cams else "agentview",
        device=device,
        options=options,
    )
