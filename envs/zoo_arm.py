"""``zoo:reach-<N>dof``: robozoo's own MuJoCo reaching arms, natively batched.

The arms follow the Braccio-style arms of the MBRL thesis' numerical studies (see
docs/ARCHITECTURE.md, "zoo arms"). Every number below is the task definition:

============  =======================================  ==================================
arm           joints (axis, range in degrees)          links (m)
============  =======================================  ==================================
reach-2dof    shoulder (x, 0..180), elbow (x, -150..150)  L = 0.125, 0.125; planar in y-z
reach-3dof    base yaw (z, -90..90), shoulder (x, 15..165),  h = 0.07 base, L = 0.125, 0.125
              elbow (x, -90..90)
reach-4dof    reach-3dof + wrist (x, -90..90)          h = 0.07, L = 0.125, 0.125, 0.10
============  =======================================  ==================================

* Zero pose: every link points along +y; pitch joints turn +y towards +z (right hand
  about +x), the yaw joint turns +y towards -x.
* Action: joint deltas ``a in [-1, 1]^N``; the commanded step is ``a * max_delta``
  (default 0.15 rad). Actuation noise: the executed step is
  ``a * max_delta * (1 + eps)``, ``eps ~ U(-noise, noise)`` per joint and step
  (``noise`` in ``[0, 0.2]``, i.e. 0-20 % of the commanded step). The target joint
  angle is clipped to the joint range.
* Dynamics: MuJoCo position servos (kp = 50 N m/rad, critically damped through joint
  damping) track the commanded angle for ``frame_skip`` = 20 steps of 2 ms
  (25 Hz control). Gravity is off: the servos are taken as gravity-compensated.
* Target: a joint configuration drawn uniformly in the joint ranges, mapped through
  forward kinematics, so every target is reachable. Start: another uniform draw.
* Success: end effector within ``tolerance`` (default 0.01 m) of the target.
  Reward: ``-distance`` (dense, default) or ``1[success]`` (``sparse=True``).
  Episodes terminate on success (``terminate_on_success``) and truncate at
  ``max_steps`` (default 50).
* Observation (float32): ``[q (N), eef position (3), target position (3)]``.

One step of the batched env advances all ``num_envs`` arms with a single call to
``mujoco.rollout`` (C loop over arms and substeps), so TorchRL's per-call overhead is
paid once per batch. A batch of one (``num_envs=1`` or unbatched) makes the same MuJoCo
calls as rollout does for it with one ``mj_step(nstep=frame_skip)`` (no per-substep state
copies) and computes its outputs in Python floats with numpy's order of operations; both
give the batched path's bits (``tests/test_zoo.py``). Outputs are made from fresh numpy
arrays (a rollout keeps every step's) with one ``torch.from_numpy`` per key, and the
per-step TorchRL work is RobozooEnv's lean ``step_and_maybe_reset``
(``benchmarks/env_step.py`` measures the overhead).
"""

from __future__ import annotations

import atexit
import math
from dataclasses import dataclass
from typing import Sequence

import mujoco
import numpy as np
import torch
from mujoco import rollout as mj_rollout
from tensordict import TensorDict, TensorDictBase

from .base import EnvOptionError, RobozooEnv

__all__ = ["ArmKinematics", "GantryKinematics", "ARMS", "ZooReachEnv", "ZooPlaceEnv"]


@dataclass(frozen=True)
class ArmKinematics:
    """Kinematic description of one zoo arm; forward kinematics and IK in numpy.

    Args:
        yaw: whether the first joint is a base yaw (about z); the others are pitch (about x).
        base_height: height of the first pitch joint above the base (m).
        links: link lengths (m), one per pitch joint.
        ranges: joint ranges in radians, ``[N, 2]``.
    """

    yaw: bool
    base_height: float
    links: tuple[float, ...]
    ranges: tuple[tuple[float, float], ...]

    @property
    def dof(self) -> int:
        return len(self.ranges)

    @property
    def low(self) -> np.ndarray:
        return np.array([r[0] for r in self.ranges])

    @property
    def high(self) -> np.ndarray:
        return np.array([r[1] for r in self.ranges])

    def fk(self, q: np.ndarray) -> np.ndarray:
        """End-effector poses, world frame.

        Args:
            q: joint angles ``[..., N]``.

        Returns:
            homogeneous poses ``[..., 4, 4]``: rotation ``Rz(yaw) @ Rx(sum of pitches)``,
            translation the link tip.

        >>> arm = ARMS["reach-2dof"]
        >>> np.round(arm.fk(np.array([math.pi / 2, 0.0]))[1:3, 3], 6).tolist()  # straight up: y = 0, z = L1 + L2
        [0.0, 0.25]
        """
        q = np.asarray(q, dtype=np.float64)
        psi = q[..., 0] if self.yaw else np.zeros(q.shape[:-1])
        pitches = q[..., 1:] if self.yaw else q
        phi = np.cumsum(pitches, axis=-1)  # absolute pitch of each link
        L = np.asarray(self.links)
        r = (L * np.cos(phi)).sum(-1)
        z = self.base_height + (L * np.sin(phi)).sum(-1)
        T = np.zeros((*q.shape[:-1], 4, 4))
        cp, sp = np.cos(psi), np.sin(psi)
        ct, st = np.cos(phi[..., -1]), np.sin(phi[..., -1])
        # R = Rz(psi) @ Rx(theta)
        T[..., 0, 0], T[..., 0, 1], T[..., 0, 2] = cp, -sp * ct, sp * st
        T[..., 1, 0], T[..., 1, 1], T[..., 1, 2] = sp, cp * ct, -cp * st
        T[..., 2, 1], T[..., 2, 2] = st, ct
        T[..., 0, 3], T[..., 1, 3], T[..., 2, 3] = -sp * r, cp * r, z
        T[..., 3, 3] = 1.0
        return T

    def _fk_rows(self, q: np.ndarray) -> np.ndarray:
        """:meth:`fk` of float64 ``q [B, N]`` in fewer numpy calls (the env's per-step poses).

        The same floating-point operations in the same order, so the same bits: the last
        link's cosine and sine are read from the cumulative angles' (elementwise, so equal),
        and a missing yaw is the exact ``cos 0 = 1``, ``sin 0 = 0``.
        """
        if self.yaw:
            psi, pitches = q[:, 0], q[:, 1:]
            cp, sp = np.cos(psi), np.sin(psi)
        else:
            pitches, cp, sp = q, 1.0, 0.0
        phi = np.cumsum(pitches, axis=-1)
        c, s = np.cos(phi), np.sin(phi)
        L = np.asarray(self.links)
        r = (L * c).sum(-1)
        z = self.base_height + (L * s).sum(-1)
        ct, st = c[:, -1], s[:, -1]
        T = np.zeros((q.shape[0], 4, 4))
        T[:, 0, 0], T[:, 0, 1], T[:, 0, 2] = cp, -sp * ct, sp * st
        T[:, 1, 0], T[:, 1, 1], T[:, 1, 2] = sp, cp * ct, -cp * st
        T[:, 2, 1], T[:, 2, 2] = st, ct
        T[:, 0, 3], T[:, 1, 3], T[:, 2, 3] = -sp * r, cp * r, z
        T[:, 3, 3] = 1.0
        return T

    def _fk_one(self, q: list[float]) -> list[float]:
        """:meth:`fk` of one configuration as 16 Python floats (row-major), for a batch of one.

        Python floats are IEEE doubles, so with numpy's order of operations (cumulative
        sum, then each reduction ``((0 + a0) + a1) + ...``, elementwise products) and numpy's
        own cosine and sine, the bits are :meth:`fk`'s, without ~20 numpy calls on 1-row
        arrays (``tests/test_zoo.py`` checks it).
        """
        pitches = q[1:] if self.yaw else q
        phi, acc = [], None
        for p in pitches:
            acc = p if acc is None else acc + p
            phi.append(acc)
        angles = [q[0], *phi] if self.yaw else phi
        cos, sin = np.cos(angles).tolist(), np.sin(angles).tolist()
        if self.yaw:
            (cp, *cos), (sp, *sin) = cos, sin
        else:
            cp, sp = 1.0, 0.0  # numpy's cos(0) and sin(0) of the missing yaw, exactly
        r, zs = 0.0, 0.0
        for L, c, s_ in zip(self.links, cos, sin):
            r, zs = r + L * c, zs + L * s_
        ct, st = cos[-1], sin[-1]
        return [cp, -sp * ct, sp * st, -sp * r, sp, cp * ct, -cp * st, cp * r,
                0.0, st, ct, self.base_height + zs, 0.0, 0.0, 0.0, 1.0]

    def ik(self, target: np.ndarray, q_init: np.ndarray, n_sweep: int = 90) -> np.ndarray:
        """Joint angles that put the end effector on ``target``, within the joint ranges.

        Analytic: the yaw faces the target (or leans back over the base), the last two
        pitch links are solved as a 2-link arm; for the redundant 4-DoF arm the absolute
        angle of the last link is swept over ``n_sweep`` values. Of all candidates, the
        one inside the ranges and closest to ``q_init`` wins.

        Args:
            target: positions ``[..., 3]`` (world frame).
            q_init: current joint angles ``[..., N]``.

        Returns:
            ``[..., N]`` joint angles (clipped to the ranges).
        """
        target = np.asarray(target, dtype=np.float64)
        q_init = np.asarray(q_init, dtype=np.float64)
        return _closest_valid(self._ik_candidates(target, n_sweep), q_init, self, target)

    def _ik_candidates(self, target: np.ndarray, n_sweep: int, psi: np.ndarray | None = None) -> list[np.ndarray]:
        """Every closed-form solution ``[..., N]`` (some may violate the ranges)."""
        if len(self.links) == 3:
            # Redundant arm (yaw + 3 pitch links): for each absolute angle phi of the last
            # link, the wrist point it implies, solved as a 2-link arm (both elbows).
            head = ArmKinematics(self.yaw, self.base_height, self.links[:2], self.ranges[:-1])
            L3, out = self.links[-1], []
            yaw = np.arctan2(-target[..., 0], target[..., 1])
            for phi in np.linspace(-np.pi, np.pi, n_sweep, endpoint=False):
                for psi in (yaw, yaw + np.pi):  # facing the target, or leaning back over the base
                    d = L3 * np.cos(phi)  # horizontal reach of the last link along the arm plane
                    offset = np.stack([-np.sin(psi) * d, np.cos(psi) * d, np.full_like(psi, L3 * np.sin(phi))], -1)
                    for qh in head._ik_candidates(target - offset, n_sweep, psi=psi):
                        wrist = (phi - qh[..., 1:].sum(-1) + np.pi) % (2 * np.pi) - np.pi
                        out.append(np.concatenate([qh, wrist[..., None]], -1))
            return out
        x, y, z = target[..., 0], target[..., 1], target[..., 2] - self.base_height
        if self.yaw and psi is not None:  # yaw given: r is the reach along the arm plane
            psi = (psi + np.pi) % (2 * np.pi) - np.pi
            planes = [(psi, -x * np.sin(psi) + y * np.cos(psi))]
        elif self.yaw:  # the planar sub-chain may face the target (r > 0) or lean back over the base
            psi = np.arctan2(-x, y)
            planes = [(psi, np.hypot(x, y)), ((psi + 2 * np.pi) % (2 * np.pi) - np.pi, -np.hypot(x, y))]
        else:
            planes = [(None, y)]
        L1, L2 = self.links
        out = []
        for yaw, r in planes:
            c2 = np.clip((r**2 + z**2 - L1**2 - L2**2) / (2 * L1 * L2), -1.0, 1.0)  # law of cosines
            for sign in (1.0, -1.0):  # elbow up / down
                t2 = sign * np.arccos(c2)
                t1 = np.arctan2(z, r) - np.arctan2(L2 * np.sin(t2), L1 + L2 * np.cos(t2))
                t1 = (t1 + np.pi) % (2 * np.pi) - np.pi
                t1 = np.where(t1 < self.ranges[-2][0] - 1e-9, t1 + 2 * np.pi, t1)
                out.append(np.stack([t1, t2], -1) if yaw is None else np.stack([yaw, t1, t2], -1))
        return out


def _closest_valid(candidates: list[np.ndarray], q_init: np.ndarray, arm: ArmKinematics, target: np.ndarray) -> np.ndarray:
    """Of the candidates, the one inside the joint ranges that reaches ``target``, closest to ``q_init``."""
    best, best_cost = None, None
    for q in candidates:
        err = np.linalg.norm(arm.fk(q)[..., :3, 3] - target, axis=-1)
        outside = ((q < arm.low - 1e-6) | (q > arm.high + 1e-6)).any(-1)
        cost = np.abs(q - q_init).sum(-1) + 1e3 * outside + 1e3 * err
        if best is None:
            best, best_cost = q, cost
        else:
            better = cost < best_cost
            best = np.where(better[..., None], q, best)
            best_cost = np.minimum(cost, best_cost)
    return np.clip(best, arm.low, arm.high)


@dataclass(frozen=True)
class GantryKinematics:
    """A planar Cartesian gantry (two slide joints, x then y) carrying the object of ``zoo:place-2d``.

    The same interface as :class:`ArmKinematics` (``dof``, ``low``, ``high``, ``fk``, ``ik``),
    so the reaching env, the IK expert and the ideal kinematic model serve it unchanged:
    the "joint angles" are the carriage position ``(x, y)`` in metres, the end effector is
    the carried object at height ``height``, and IK is the target's ``(x, y)``.

    Args:
        ranges: the carriage travel per axis (m), ``[2, 2]``.
        height: the object's height above the table (m).
        target: the fixed placing target ``(x, y)`` (m).
    """

    ranges: tuple[tuple[float, float], ...]
    height: float
    target: tuple[float, float]

    dof = property(lambda self: len(self.ranges))
    low = property(lambda self: np.array([r[0] for r in self.ranges]))
    high = property(lambda self: np.array([r[1] for r in self.ranges]))

    def fk(self, q: np.ndarray) -> np.ndarray:
        """Object poses ``[..., 4, 4]``: identity rotation at ``(x, y, height)``.

        >>> np.round(ARMS["place-2d"].fk(np.array([0.2, 0.3]))[:3, 3], 6).tolist()
        [0.2, 0.3, 0.02]
        """
        q = np.asarray(q, dtype=np.float64)
        T = np.broadcast_to(np.eye(4), (*q.shape[:-1], 4, 4)).copy()
        T[..., 0, 3], T[..., 1, 3], T[..., 2, 3] = q[..., 0], q[..., 1], self.height
        return T

    def _fk_one(self, q: list[float]) -> list[float]:
        """:meth:`fk` of one position as 16 Python floats (row-major)."""
        return [1.0, 0.0, 0.0, q[0], 0.0, 1.0, 0.0, q[1], 0.0, 0.0, 1.0, self.height, 0.0, 0.0, 0.0, 1.0]

    def _fk_rows(self, q: np.ndarray) -> np.ndarray:
        """:meth:`fk` of float64 ``q [B, 2]`` (the env's per-step poses)."""
        T = np.zeros((q.shape[0], 4, 4))
        T.reshape(-1, 16)[:, ::5] = 1.0
        T[:, :2, 3] = q
        T[:, 2, 3] = self.height
        return T

    def ik(self, target: np.ndarray, q_init: np.ndarray, n_sweep: int = 0) -> np.ndarray:
        """The carriage position that puts the object on ``target`` (``[..., 3]``), within the travel."""
        return np.clip(np.asarray(target, dtype=np.float64)[..., :2], self.low, self.high)

    def mjcf(self, *, kp: float = 2000.0, mass: float = 0.1, timestep: float = 0.002) -> str:
        """Two stacked slide joints with critically damped position servos, the object box and the target."""
        damping = 2.0 * math.sqrt(kp * (2 * mass + 0.001))  # each axis moves both carriages' mass at most
        (xlo, xhi), (ylo, yhi) = self.ranges
        return f"""<mujoco model="zoo-gantry">
  <option timestep="{timestep}" gravity="0 0 0" integrator="implicitfast"/>
  <worldbody>
    <light pos="0.5 0.5 1.5" dir="0 0 -1"/>
    <geom type="plane" pos="0.5 0.5 0" size="0.6 0.6 0.01" rgba=".9 .9 .9 1" contype="0" conaffinity="0"/>
    <camera name="side" pos="0.5 -0.6 1.2" xyaxes="1 0 0 0 0.8 0.6"/>
    <body name="carriage_x">
      <joint name="x" type="slide" axis="1 0 0" range="{xlo} {xhi}" damping="{damping:.4f}" armature="0.001"/>
      <geom type="box" size="0.01 0.6 0.005" pos="0 0.5 {self.height + 0.03}" mass="{mass}" contype="0" conaffinity="0"/>
      <body name="carriage_y">
        <joint name="y" type="slide" axis="0 1 0" range="{ylo} {yhi}" damping="{damping:.4f}" armature="0.001"/>
        <geom type="box" size="0.015 0.015 0.015" pos="0 0 {self.height}" mass="{mass}" rgba="0.2 0.4 0.9 1"/>
        <site name="eef" pos="0 0 {self.height}" size="0.005"/>
      </body>
    </body>
    <body name="target" mocap="true">
      <geom type="cylinder" size="0.01 0.001" rgba="1 0 0 0.6" contype="0" conaffinity="0"/>
    </body>
  </worldbody>
  <actuator>
    <position joint="x" kp="{kp}" ctrlrange="{xlo} {xhi}"/>
    <position joint="y" kp="{kp}" ctrlrange="{ylo} {yhi}"/>
  </actuator>
</mujoco>
"""


_D = math.radians
#: The zoo arms (see the module docstring for the table), and the placing gantry.
ARMS: dict[str, ArmKinematics | GantryKinematics] = {
    "reach-2dof": ArmKinematics(False, 0.0, (0.125, 0.125), ((0.0, math.pi), (_D(-150), _D(150)))),
    "reach-3dof": ArmKinematics(
        True, 0.07, (0.125, 0.125), ((_D(-90), _D(90)), (_D(15), _D(165)), (_D(-90), _D(90)))
    ),
    "reach-4dof": ArmKinematics(
        True,
        0.07,
        (0.125, 0.125, 0.10),
        ((_D(-90), _D(90)), (_D(15), _D(165)), (_D(-90), _D(90)), (_D(-90), _D(90))),
    ),
    # the thesis' planar placing study: target (500, 500) mm, steps of at most 30 mm per axis
    "place-2d": GantryKinematics(((0.0, 1.0), (0.0, 1.0)), 0.02, (0.5, 0.5)),
}


def arm_mjcf(arm: ArmKinematics | GantryKinematics, *, kp: float = 50.0, timestep: float = 0.002) -> str:
    """The MJCF of one arm (+ a mocap target sphere), built from its kinematics (the gantry builds its own)."""
    if isinstance(arm, GantryKinematics):
        return arm.mjcf(timestep=timestep)
    link_mass = 0.1

    def damping(j: int) -> float:
        """Critical damping 2 sqrt(kp I) for the outstretched inertia I beyond pitch link j."""
        L = arm.links[j:]
        inertia = sum(link_mass * (L[k] ** 2 / 12 + (sum(L[:k]) + L[k] / 2) ** 2) for k in range(len(L)))
        return 2.0 * math.sqrt(kp * (inertia + 0.001))  # + armature

    joints, body, indent, close = [], "", "    ", ""
    axes = (["0 0 1"] if arm.yaw else []) + ["1 0 0"] * len(arm.links)
    offsets = ([0.0] if arm.yaw else []) + [arm.base_height if arm.yaw else 0.0] + list(arm.links[:-1])
    lengths = ([0.0] if arm.yaw else []) + list(arm.links)
    for i, (axis, (lo, hi)) in enumerate(zip(axes, arm.ranges)):
        pos = f"0 0 {offsets[i]}" if (arm.yaw and i == 1) else f"0 {offsets[i] if i else 0.0} 0"
        geom = (
            f'<geom type="capsule" fromto="0 0 0 0 {lengths[i]} 0" size="0.012" mass="{link_mass}"/>'
            if lengths[i] > 0
            else '<geom type="cylinder" size="0.03 0.035" pos="0 0 0.035" mass="0.3"/>'
        )
        body += f'{indent}<body name="link{i}" pos="{pos}">\n'
        body += f'{indent}  <joint name="j{i}" axis="{axis}" range="{lo} {hi}" damping="{damping(max(i - arm.yaw, 0)):.4f}" armature="0.001"/>\n'
        body += f"{indent}  {geom}\n"
        close = f"{indent}</body>\n" + close
        indent += "  "
        joints.append(f"j{i}")
    body += f'{indent}<site name="eef" pos="0 {arm.links[-1]} 0" size="0.01"/>\n'
    actuators = "\n".join(
        f'    <position joint="{j}" kp="{kp}" ctrlrange="{lo} {hi}"/>' for j, (lo, hi) in zip(joints, arm.ranges)
    )
    return f"""<mujoco model="zoo-arm">
  <compiler angle="radian"/>
  <option timestep="{timestep}" gravity="0 0 0" integrator="implicitfast"/>
  <worldbody>
    <light pos="0 0 1.5" dir="0 0 -1"/>
    <geom type="plane" size="0.5 0.5 0.01" rgba=".9 .9 .9 1" contype="0" conaffinity="0"/>
    <camera name="side" pos="0.6 0.12 0.18" xyaxes="0 1 0 -0.25 0 1"/>
{body}{close}    <body name="target" mocap="true">
      <geom type="sphere" size="0.01" rgba="1 0 0 0.6" contype="0" conaffinity="0"/>
    </body>
  </worldbody>
  <actuator>
{actuators}
  </actuator>
</mujoco>
"""


def _max(x: float, y: float) -> float:
    """``np.maximum`` of two floats: ``y`` on ties (so ``max(-0.0, 0.0)`` is ``0.0``), NaN from ``x``."""
    return x if x > y or x != x else y


def _min(x: float, y: float) -> float:
    """``np.minimum`` of two floats: ``y`` on ties, NaN from ``x``."""
    return x if x < y or x != x else y


def _close_renderer(renderer: mujoco.Renderer) -> None:
    """Free a renderer's GL context at exit, tolerating an EGL display already terminated.

    dm_control registers its own ``eglTerminate`` at import; when it is imported after a
    zoo renderer exists, it runs first, and freeing the context then raises. The context
    dies with the process either way, so drop it instead of printing a traceback.
    """
    try:
        renderer.close()
    except Exception:  # OpenGL's EGLError (EGL_NOT_INITIALIZED) during interpreter exit
        gl = getattr(renderer, "_gl_context", None)
        if gl is not None:
            gl._context = None
        renderer._gl_context = renderer._mjr_context = None


class ZooReachEnv(RobozooEnv):
    """Batched reaching arm (see the module docstring for the task definition).

    Args:
        arm: an entry of :data:`ARMS`.
        num_envs: number of arms stepped together (``batch_size=[num_envs]``);
            ``None`` gives an unbatched env (``batch_size=[]``).
        noise: uniform actuation noise level in ``[0, 0.2]`` (fraction of the step).
        max_delta: joint step (rad) for an action of 1.
        tolerance: success radius (m).
        max_steps: episode length before truncation.
        sparse: reward ``1[success]`` instead of ``-distance``.
        terminate_on_success: end the episode when the target is reached.
        frame_skip: MuJoCo steps per env step.
        render_size: image side for :meth:`render_frame`.
    """

    # frame_skip is done inside _step (one rollout call); tells TorchRL not to wrap the env
    # in a FrameSkipTransform, which it does for any env with a ``frame_skip`` attribute.
    _has_frame_skip = True
    # _step returns every key in its spec's shape: RobozooEnv's lean step_and_maybe_reset applies
    _lean_step = True

    def __init__(
        self,
        name: str,
        *,
        num_envs: int | None = None,
        noise: float = 0.0,
        max_delta: float = 0.15,
        tolerance: float = 0.01,
        max_steps: int = 50,
        sparse: bool = False,
        terminate_on_success: bool = True,
        frame_skip: int = 20,
        render_size: int = 240,
        device: str = "cpu",
    ):
        if name not in ARMS:
            raise EnvOptionError(f"unknown zoo task {name!r}: valid zoo tasks are {['zoo:' + k for k in ARMS]}")
        if not 0.0 <= noise <= 0.2:
            raise EnvOptionError(f"noise must be in [0, 0.2] (0-20 % of the commanded step), got {noise}")
        if num_envs is not None and (not isinstance(num_envs, int) or num_envs < 1):
            raise EnvOptionError(f"num_envs must be a positive int or None (unbatched), got {num_envs!r}")
        for opt, val in (("max_delta", max_delta), ("tolerance", tolerance), ("max_steps", max_steps), ("frame_skip", frame_skip)):
            if not val > 0:
                raise EnvOptionError(f"{opt} must be > 0, got {val!r}")
        super().__init__(device=device, batch_size=[] if num_envs is None else [num_envs])
        self.spec, self.arm = f"zoo:{name}", ARMS[name]
        self.options = dict(
            num_envs=num_envs, noise=noise, max_delta=max_delta, tolerance=tolerance, max_steps=max_steps,
            sparse=sparse, terminate_on_success=terminate_on_success, frame_skip=frame_skip,
        )
        self.noise, self.max_delta, self.tolerance, self.max_steps = noise, max_delta, tolerance, max_steps
        self.sparse, self.terminate_on_success, self.frame_skip = sparse, terminate_on_success, frame_skip
        self.render_size = render_size
        self.language = "move the end effector to the red target"
        self.subtask_names, self.object_names, self.arm_names = ("reached",), ("target",), ("arm",)

        self.model = mujoco.MjModel.from_xml_string(arm_mjcf(self.arm))
        self.data = mujoco.MjData(self.model)
        self._nstate = mujoco.mj_stateSize(self.model, mujoco.mjtState.mjSTATE_FULLPHYSICS)
        self._nb = 1 if num_envs is None else num_envs
        n = self.arm.dof
        self._state = np.zeros((self._nb, self._nstate))
        self._out = np.zeros((self._nb, frame_skip, self._nstate))  # rollout's output buffer
        self._ctrl = np.zeros((self._nb, frame_skip, n))
        self._roller = mj_rollout.Rollout(nthread=0)
        self._models, self._datas = [self.model] * self._nb, [self.data]
        # One arm: mj_step(nstep) on data set up as rollout sets it up (state, zero warm start,
        # ctrl; applied forces zero, mocap at the model's) gives rollout's bits without its
        # per-substep state copies (~20 % of the physics at this size).
        self._data1 = mujoco.MjData(self.model) if self._nb == 1 else None
        self._full_spec = int(mujoco.mjtState.mjSTATE_FULLPHYSICS)
        self._ctrl_spec = int(mujoco.mjtState.mjSTATE_CTRL)
        self._target = np.zeros((self._nb, 3))
        self._t = np.zeros(self._nb, dtype=np.int64)
        self._rng = np.random.default_rng()
        self._low, self._high = self.arm.low, self.arm.high
        self._low_list, self._high_list = self._low.tolist(), self._high.tolist()
        self._renderer = None
        self._nb_dims = num_envs is not None
        lead = (1,) if self._nb_dims else ()  # the shapes of _observe_one's entries
        self._one_pose_shape = (*lead, 1, 4, 4)
        self._flag_rows = {"terminated": 2, "truncated": 3, "done": 4}
        self._build_specs(obs_dim=n + 6, action_low=-1.0, action_high=1.0, action_dim=n, state_dim=self._nstate + 3)

    @property
    def q(self) -> np.ndarray:
        """Joint angles ``[num_envs, N]`` (a view into the state)."""
        return self._state[:, 1 : 1 + self.arm.dof]

    # -- TorchRL API -----------------------------------------------------------------
    def _set_seed(self, seed: int | None) -> None:
        self._rng = np.random.default_rng(seed)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        mask = None if tensordict is None else tensordict.get("_reset", None)
        idx = np.arange(self._nb) if mask is None else np.flatnonzero(mask.reshape(self._nb).numpy())
        k, n = len(idx), self.arm.dof
        q0 = self._rng.uniform(self._low, self._high, size=(k, n))
        self._target[idx] = self._sample_targets(k)
        st = np.zeros((k, self._nstate))
        st[:, 1 : 1 + n] = q0  # time 0, qpos q0, qvel 0
        self._state[idx] = st
        self._t[idx] = 0
        zeros = np.zeros(self._nb, dtype=bool)
        return self._observe({"done": zeros, "terminated": zeros, "truncated": zeros})

    def _sample_targets(self, k: int) -> np.ndarray:
        """``k`` targets ``[k, 3]``: forward kinematics of uniform joint draws, so every target is reachable."""
        return self.arm._fk_rows(self._rng.uniform(self._low, self._high, size=(k, self.arm.dof)))[:, :3, 3]

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        self.check_action(tensordict)
        if self._data1 is not None and self.noise == 0:
            return self._step_one(tensordict)
        n = self.arm.dof
        a = tensordict.get("action").numpy().reshape(self._nb, n).astype(np.float64)
        # = np.clip(a, -1, 1) * max_delta, and below np.clip(q + step, low, high): clip is
        # min(max(x, low), high), written with out= to skip np.clip's Python wrapper
        step = np.minimum(np.maximum(a, -1.0, out=a), 1.0, out=a)
        step *= self.max_delta
        if self.noise > 0:  # uniform actuation noise, a fraction of the commanded step
            step = step * (1.0 + self._rng.uniform(-self.noise, self.noise, size=step.shape))
        ctrl = np.add(self.q, step, out=step)
        ctrl = np.minimum(np.maximum(ctrl, self._low, out=ctrl), self._high, out=ctrl)
        if self._data1 is not None:
            d, state = self._data1, self._state[0]
            mujoco.mj_setState(self.model, d, state, self._full_spec)
            d.qacc_warmstart[:] = 0.0
            d.ctrl[:] = ctrl[0]
            mujoco.mj_step(self.model, d, self.frame_skip)
            mujoco.mj_getState(self.model, d, state, self._full_spec)
        else:
            # One C call steps every arm frame_skip times (no Python loop over arms or substeps).
            self._ctrl[:] = ctrl[:, None, :]
            self._roller.rollout(
                self._models, self._datas, self._state, self._ctrl, skip_checks=True, nstep=self.frame_skip,
                control_spec=self._ctrl_spec, state=self._out, initial_warmstart=None, sensordata=None, chunk_size=None,
            )
            # in place: EnvBase is an nn.Module, whose __setattr__ costs more than the copy
            self._state[:] = self._out[:, -1]
        self._t[:] += 1
        return self._observe(None)

    def _step_one(self, tensordict: TensorDictBase) -> TensorDictBase:
        """:meth:`_step` for one arm without noise, in Python floats: numpy's maximum/minimum
        (so np.clip) return the second operand on ties and propagate a NaN first operand,
        which ``_max``/``_min`` repeat; the rest is the same IEEE arithmetic."""
        d, state, delta = self._data1, self._state[0], self.max_delta
        q = state[1 : 1 + self.arm.dof].tolist()
        action = tensordict.get("action").tolist()  # float32 -> float: exact, as astype(float64)
        ctrl = [
            _min(_max(qi + _min(_max(ai, -1.0), 1.0) * delta, lo), hi)
            for ai, qi, lo, hi in zip(action[0] if self._nb_dims else action, q, self._low_list, self._high_list)
        ]
        mujoco.mj_setState(self.model, d, state, self._full_spec)
        d.qacc_warmstart[:] = 0.0
        d.ctrl[:] = ctrl
        mujoco.mj_step(self.model, d, self.frame_skip)
        mujoco.mj_getState(self.model, d, state, self._full_spec)
        self._t[:] += 1
        return self._observe_one(None)

    def _step_proc_data(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        # EnvBase reshapes the reward and fills missing done keys here; _observe already
        # returns every key in its spec's shape, so skip it unless type checks are on.
        if self.run_type_checks:
            return super()._step_proc_data(next_tensordict)
        return next_tensordict

    def _observe(self, flags: dict[str, np.ndarray] | None) -> TensorDictBase:
        """The output TensorDict; ``flags`` gives done flags (reset), ``None`` computes them (step).

        Every array is made for this call (a rollout keeps every step's), in its key's final
        shape, so each tensor is one ``torch.from_numpy`` (no copy, no reshape).
        """
        if self._nb == 1:
            return self._observe_one(flags)
        nb, n, target = self._nb, self.arm.dof, self._target
        q = self.q
        T = self.arm._fk_rows(q)
        eef = T[:, :3, 3]
        diff = eef - target
        dist = np.sqrt(np.add.reduce(diff * diff, axis=-1))  # = np.linalg.norm(diff, axis=-1)
        success = dist < self.tolerance
        obs = np.empty((nb, n + 6), dtype=np.float32)
        obs[:, :n], obs[:, n : n + 3], obs[:, n + 3 :] = q, eef, target
        target_pose = np.zeros((nb, 1, 4, 4), dtype=np.float32)
        target_pose.reshape(nb, 16)[:, ::5] = 1.0
        target_pose[:, 0, :3, 3] = target
        # MuJoCo's FULLPHYSICS state (time, qpos, qvel, ...) followed by the target.
        state = np.empty((nb, self._nstate + 3))
        state[:, : self._nstate], state[:, self._nstate :] = self._state, target
        bools = np.empty((5, nb, 1), dtype=bool)  # subtask_signals, success, terminated, truncated, done
        bools[0, :, 0] = bools[1, :, 0] = success
        out = {
            "observation": obs,
            "eef_pose": T.astype(np.float32).reshape(nb, 1, 4, 4),
            "object_poses": target_pose,
            "subtask_signals": bools[0],
            "success": bools[1],
            "state": state,
        }
        if flags is None:
            terminated = bools[2, :, 0]
            terminated[:] = success if self.terminate_on_success else False
            truncated = bools[3, :, 0]
            np.greater_equal(self._t, self.max_steps, out=truncated)
            truncated &= ~terminated
            np.logical_or(terminated, truncated, out=bools[4, :, 0])
            reward = success.astype(np.float32) if self.sparse else -dist.astype(np.float32)
            out.update(reward=reward.reshape(nb, 1), terminated=bools[2], truncated=bools[3], done=bools[4])
        else:
            for k, v in flags.items():
                out[k] = v.reshape(nb, 1).copy()
        # The unsafe constructor skips per-key validation (shapes are ours), and the env's own
        # device avoids a copy when TorchRL sets this under "next".
        if self._nb_dims:
            return TensorDict._new_unsafe(
                {k: torch.from_numpy(v) for k, v in out.items()}, batch_size=self.batch_size, device=self.device
            )
        return TensorDict._new_unsafe(
            {k: torch.from_numpy(v[0]) for k, v in out.items()}, batch_size=self.batch_size, device=self.device
        )

    def _observe_one(self, flags: dict[str, np.ndarray] | None) -> TensorDictBase:
        """:meth:`_observe` for one arm, in Python floats (the same IEEE operations and order).

        Two fresh arrays hold every float32 and every bool entry; each key's tensor is a
        contiguous view of one of them.
        """
        n = self.arm.dof
        q = self._state[0, 1 : 1 + n].tolist()
        target = self._target[0].tolist()
        T = self.arm._fk_one(q)
        eef = [T[3], T[7], T[11]]
        dx, dy, dz = eef[0] - target[0], eef[1] - target[1], eef[2] - target[2]
        dist = math.sqrt(0.0 + dx * dx + dy * dy + dz * dz)  # = np.linalg.norm's add.reduce and sqrt
        success = dist < self.tolerance
        tx, ty, tz = target
        if flags is None:
            terminated = success and self.terminate_on_success
            truncated = bool(self._t[0] >= self.max_steps) and not terminated
            reward = float(success) if self.sparse else -dist
        else:  # a reset's flags, all False
            terminated = truncated = False
            reward = 0.0
        # [observation (n + 6) | eef pose (16) | target pose (16) | reward], float32
        f = np.array(q + eef + target + T + [1.0, 0.0, 0.0, tx, 0.0, 1.0, 0.0, ty, 0.0, 0.0, 1.0, tz, 0.0, 0.0, 0.0, 1.0, reward],
                     dtype=np.float32)
        b = np.array([success, success, terminated, truncated, terminated or truncated])
        shape_pose = self._one_pose_shape
        m = n + 6
        # batched (num_envs=1) entries get the leading 1; unbatched ones are already shaped
        t = torch.from_numpy if not self._nb_dims else (lambda a: torch.from_numpy(a.reshape(1, *a.shape)))
        out = {
            "observation": t(f[:m]),
            "eef_pose": torch.from_numpy(f[m : m + 16].reshape(shape_pose)),
            "object_poses": torch.from_numpy(f[m + 16 : m + 32].reshape(shape_pose)),
            "subtask_signals": t(b[0:1]),
            "success": t(b[1:2]),
            # MuJoCo's FULLPHYSICS state (time, qpos, qvel, ...) followed by the target.
            "state": t(np.concatenate((self._state[0], self._target[0]))),
        }
        if flags is None:
            out["reward"] = t(f[m + 32 :])
            out["terminated"], out["truncated"], out["done"] = t(b[2:3]), t(b[3:4]), t(b[4:5])
        else:
            for k in flags:  # the reset's order: done, terminated, truncated (all False)
                i = self._flag_rows[k]
                out[k] = t(b[i : i + 1])
        return TensorDict._new_unsafe(out, batch_size=self.batch_size, device=self.device)

    # -- helpers ---------------------------------------------------------------------
    def reset_to(self, state: torch.Tensor | np.ndarray) -> TensorDictBase:
        """Reset every arm to a stored ``state`` (``[num_envs, S]`` or ``[S]``), e.g. a demo's."""
        state = np.asarray(state, dtype=np.float64).reshape(-1, self._nstate + 3)
        state = np.broadcast_to(state, (self._nb, self._nstate + 3))
        self._state, self._target = state[:, :-3].copy(), state[:, -3:].copy()
        self._t[:] = 0
        zeros = np.zeros(self._nb, dtype=bool)
        return self._observe({"done": zeros, "terminated": zeros, "truncated": zeros})

    def render_frame(self, index: int = 0) -> np.ndarray:
        """An RGB ``[H, W, 3]`` uint8 image of arm ``index`` from the side camera."""
        if self._renderer is None:
            self._renderer = mujoco.Renderer(self.model, self.render_size, self.render_size)
            atexit.register(_close_renderer, self._renderer)
        mujoco.mj_setState(self.model, self.data, self._state[index], mujoco.mjtState.mjSTATE_FULLPHYSICS)
        self.data.mocap_pos[0] = self._target[index]
        mujoco.mj_forward(self.model, self.data)
        self._renderer.update_scene(self.data, camera="side")
        return self._renderer.render().copy()


class ZooPlaceEnv(ZooReachEnv):
    """``zoo:place-2d``: carry an object on a planar gantry to the fixed target (the thesis' placing study).

    Everything is :class:`ZooReachEnv` on :class:`GantryKinematics` (table in
    docs/ARCHITECTURE.md, "The zoo arms"): the object starts uniformly in the 1 m × 1 m
    travel, the target is ``(0.5, 0.5)`` m, an action ``a ∈ [-1, 1]²`` commands a carriage step
    of ``a · max_delta`` (default 0.03 m: the thesis' ±30 mm), with the same uniform actuation
    noise, tolerance (1 cm), sparse/dense rewards and episode length. The observation keeps
    the arms' layout ``[q (2) = carriage x, y, object xyz (3), target xyz (3)]``, so planners,
    the IK expert and the ideal model read it as they read the arms'.

    >>> from robozoo.envs import make_env
    >>> env = make_env("zoo:place-2d")
    >>> td = env.reset()
    >>> td["observation"].shape, td["observation"][5:].tolist()
    (torch.Size([8]), [0.5, 0.5, 0.019999999552965164])
    """

    def __init__(self, name: str = "place-2d", *, num_envs: int | None = None, noise: float = 0.0,
                 max_delta: float = 0.03, tolerance: float = 0.01, max_steps: int = 50, sparse: bool = False,
                 terminate_on_success: bool = True, frame_skip: int = 20, render_size: int = 240,
                 device: str = "cpu") -> None:
        if name not in ARMS or not isinstance(ARMS[name], GantryKinematics):
            raise EnvOptionError(f"ZooPlaceEnv: {name!r} is not a placing task; valid: "
                                 f"{['zoo:' + k for k, v in ARMS.items() if isinstance(v, GantryKinematics)]}")
        super().__init__(name, num_envs=num_envs, noise=noise, max_delta=max_delta, tolerance=tolerance,
                         max_steps=max_steps, sparse=sparse, terminate_on_success=terminate_on_success,
                         frame_skip=frame_skip, render_size=render_size, device=device)
        self.language = "place the blue block on the red target"
        self.object_names = ("target",)

    def _sample_targets(self, k: int) -> np.ndarray:
        """The fixed target (thesis: (500, 500) mm) at the object's height, ``[k, 3]``."""
        return np.tile([*self.arm.target, self.arm.height], (k, 1))
