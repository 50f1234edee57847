"""DexMimicGen (Jiang et al., ICRA 2025): MimicGen for several arms, with the three kinds of subtasks.

Each arm (end effector) has its own subtask list (:class:`MultiArmSpec`), segmented,
selected and re-targeted exactly as single-arm MimicGen does (one :class:`~.generate.MimicGenPolicy`
per arm builds the waypoints). What is new is *when* each arm may start its next subtask,
decided by one :class:`Scheduler` for every arm:

- **parallel** (the default): each arm pops one waypoint per env step; an arm whose queue is
  empty starts its next subtask at once, while the others carry on.
- **coordination** (:class:`Coordination` ``((A, i), (B, j))``): both subtasks start on the same
  step, with the same source demo and one transform Δ, set from A's object when they start:
  ``transform`` (Δ = T_obj,now · T_obj,src⁻¹), ``translate`` (its translation only) or
  ``replay`` (Δ = I, for objects the arms hold themselves). The shorter segment is padded at
  its start with holds, so the pair **ends on the same step** (DexMimicGen: the longer one
  starts first, ``synchronous_steps = min(len_A, len_B)``).
- **sequential** (:class:`Ordering` ``(A, i) → (B, j)``): B's subtask j may not start until A's
  subtask i has ended (plus ``min_time_diff`` steps).

An arm that may not start holds its last commanded pose (or, before its first subtask, where
it is). Constraints naming a subtask that does not exist, orderings that form a cycle (through
coordinations and each arm's own order), and an arm count that does not match the env's are
refused before any env step (:meth:`MultiArmSpec.check`). Finger joints of dexterous hands
are part of each arm's gripper command and are copied from the source, never transformed.
"""

from __future__ import annotations

import dataclasses
from typing import Literal, Sequence

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from .generate import MimicGenPolicy
from .poses import action_from_target
from .source import SourceDemo
from .spec import Subtask, TaskSpec

__all__ = ["Coordination", "Ordering", "MultiArmSpec", "Scheduler", "MultiArmPolicy", "simulate_schedule",
           "MULTI_ARM_TASKS", "multi_arm_spec"]

Ref = tuple[int, int]  # (arm, subtask)


@dataclasses.dataclass(frozen=True)
class Coordination:
    """Subtasks ``a = (arm, i)`` and ``b = (arm, j)`` run together (same source, one Δ, same end step)."""

    a: Ref
    b: Ref
    mode: Literal["transform", "translate", "replay"] = "transform"

    def __post_init__(self):
        if self.mode not in ("transform", "translate", "replay"):
            raise ValueError(f"Coordination mode must be transform, translate or replay, got {self.mode!r}")
        if self.a[0] == self.b[0]:
            raise ValueError(f"a coordination pairs two arms' subtasks, got {self.a} and {self.b} on one arm")


@dataclasses.dataclass(frozen=True)
class Ordering:
    """Subtask ``after`` may not start before subtask ``before`` has ended (+ ``min_time_diff`` steps)."""

    before: Ref
    after: Ref
    min_time_diff: int = 0

    def __post_init__(self):
        if self.min_time_diff < 0:
            raise ValueError(f"Ordering min_time_diff must be >= 0, got {self.min_time_diff}")


@dataclasses.dataclass(frozen=True)
class MultiArmSpec:
    """Per-arm subtask lists and the constraints between them.

    Attributes:
        env: the env spec the sources were recorded in.
        arms: one subtask tuple per arm (env ``arm_names`` order); each as a single-arm
            :class:`~.spec.TaskSpec`'s subtasks (the last ends with the demo).
        coordination, ordering: the constraints.
        select_src_per_arm: each arm picks its own source demo (default: one per attempt).
        select_src_per_subtask: a new pick for every subtask (coordinated pairs still share one).
        env_kwargs: options of ``make_env(env, ...)`` the task needs (robots, their start pose),
            used to record the sources; generation then rebuilds the env from the sources' file.
        horizon: env steps an attempt (and a source demo) may take: the recipes' default.
    """

    env: str
    arms: tuple[tuple[Subtask, ...], ...]
    coordination: tuple[Coordination, ...] = ()
    ordering: tuple[Ordering, ...] = ()
    select_src_per_arm: bool = False
    select_src_per_subtask: bool = False
    env_kwargs: dict = dataclasses.field(default_factory=dict, hash=False)
    horizon: int = 300

    def __post_init__(self):
        self.arm_specs  # each arm's list is a valid single-arm spec
        refs = [c.a for c in self.coordination] + [c.b for c in self.coordination] + \
               [o.before for o in self.ordering] + [o.after for o in self.ordering]
        for arm, i in refs:
            if not (0 <= arm < len(self.arms) and 0 <= i < len(self.arms[arm])):
                raise ValueError(f"a constraint names subtask {i} of arm {arm}, which does not exist (arms have "
                                 f"{[len(a) for a in self.arms]} subtasks)")
        paired = [r for c in self.coordination for r in (c.a, c.b)]
        if len(paired) != len(set(paired)):
            raise ValueError(f"a subtask is in more than one coordination: {paired}")
        cycle = _find_cycle(self)
        if cycle:
            raise ValueError("the ordering constraints form a cycle (through each arm's own order and the "
                             f"coordinations): {' -> '.join(map(str, cycle))}; no schedule can satisfy them")

    @property
    def arm_specs(self) -> list[TaskSpec]:
        """Each arm's subtasks as a single-arm :class:`~.spec.TaskSpec` (``arm`` set)."""
        return [TaskSpec(self.env, tuple(subs), select_src_per_subtask=self.select_src_per_subtask, arm=a)
                for a, subs in enumerate(self.arms)]

    def check(self, object_names: Sequence[str], subtask_names: Sequence[str], n_arms: int) -> None:
        """Raise a ValueError naming what the env lacks (objects, signals) or an arm-count mismatch."""
        if n_arms != len(self.arms):
            raise ValueError(f"{self.env}: the spec has subtasks for {len(self.arms)} arm(s) but the env has {n_arms}; "
                             "give one subtask list per arm, in the env's arm_names order")
        for spec in self.arm_specs:
            spec.check_env(object_names, subtask_names, n_arms)


def _find_cycle(spec: MultiArmSpec) -> list[Ref] | None:
    """A cycle of 'must start after' edges, coordinated pairs merged into one node; None if none."""
    rep = {}
    for c in spec.coordination:
        rep[c.b] = c.a
    node = lambda r: rep.get(r, r)  # noqa: E731
    edges: dict[Ref, set[Ref]] = {}
    for arm, subs in enumerate(spec.arms):
        for i in range(len(subs) - 1):
            edges.setdefault(node((arm, i)), set()).add(node((arm, i + 1)))
    for o in spec.ordering:
        edges.setdefault(node(o.before), set()).add(node(o.after))
    state: dict[Ref, int] = {}
    stack: list[Ref] = []

    def visit(u: Ref) -> list[Ref] | None:
        state[u] = 1
        stack.append(u)
        for v in edges.get(u, ()):
            if state.get(v) == 1:
                return stack[stack.index(v):] + [v]
            if v not in state:
                found = visit(v)
                if found:
                    return found
        state[u] = 2
        stack.pop()
        return None

    for u in list(edges):
        if u not in state:
            found = visit(u)
            if found:
                return found
    return None


class Scheduler:
    """When each arm may start its next subtask (module docstring); one step at a time.

    Use: ``groups = s.startable(t)`` (lists of arms that start together now), plan their
    segments, ``pads = s.start(lengths)`` (hold steps to prepend, so coordinated pairs end
    together), then ``s.advance(t)`` once per env step.
    """

    def __init__(self, n_subtasks: Sequence[int], coordination: Sequence[Coordination] = (),
                 ordering: Sequence[Ordering] = ()):
        self.n = list(n_subtasks)
        self.next = [0] * len(self.n)  # the subtask each arm runs (or starts next)
        self.left = [0] * len(self.n)  # waypoints left in it
        self.ended: dict[Ref, int] = {}  # (arm, i) -> the step it ended on
        self.partner = {c.a: c.b for c in coordination} | {c.b: c.a for c in coordination}
        self.after: dict[Ref, list[Ordering]] = {}
        for o in ordering:
            self.after.setdefault(o.after, []).append(o)

    @property
    def done(self) -> bool:
        return all(k >= n and left == 0 for k, n, left in zip(self.next, self.n, self.left))

    def _free(self, arm: int, t: int) -> bool:
        """The arm is idle, has a subtask left, and its orderings allow it at step ``t``."""
        ref = (arm, self.next[arm])
        if self.left[arm] or self.next[arm] >= self.n[arm]:
            return False
        return all(o.before in self.ended and t >= self.ended[o.before] + o.min_time_diff
                   for o in self.after.get(ref, ()))

    def startable(self, t: int) -> list[list[int]]:
        groups = []
        for arm in range(len(self.n)):
            if not self._free(arm, t):
                continue
            other = self.partner.get((arm, self.next[arm]))
            if other is None:
                groups.append([arm])
            elif other[0] > arm and self.next[other[0]] == other[1] and self._free(other[0], t):
                groups.append([arm, other[0]])  # both ready: they start together
        return groups

    def start(self, lengths: dict[int, int]) -> dict[int, int]:
        """Start the arms of one group with segments of these lengths; returns the holds to prepend."""
        longest = max(lengths.values())
        pads = {arm: longest - n for arm, n in lengths.items()}
        for arm in lengths:
            self.left[arm] = longest
        return pads

    def advance(self, t: int) -> None:
        """Step ``t`` executed: every running arm used one waypoint; finished subtasks end at ``t + 1``."""
        for arm in range(len(self.n)):
            if self.left[arm]:
                self.left[arm] -= 1
                if self.left[arm] == 0:
                    self.ended[(arm, self.next[arm])] = t + 1
                    self.next[arm] += 1


def simulate_schedule(lengths: Sequence[Sequence[int]], coordination: Sequence[Coordination] = (),
                      ordering: Sequence[Ordering] = (), max_steps: int = 10_000) -> dict[Ref, tuple[int, int]]:
    """The ``(start, end)`` step of every subtask for segments of the given lengths per arm (no env)."""
    s = Scheduler([len(x) for x in lengths], coordination, ordering)
    out: dict[Ref, tuple[int, int]] = {}
    for t in range(max_steps):
        for group in s.startable(t):
            pads = s.start({a: lengths[a][s.next[a]] for a in group})
            for a in group:
                out[(a, s.next[a])] = (t + pads[a], t + pads[a] + lengths[a][s.next[a]])
        if s.done:
            return out
        s.advance(t)
    raise RuntimeError("simulate_schedule: the schedule did not finish (a deadlock?)")


class MultiArmPolicy(TensorDictModuleBase):
    """One DexMimicGen attempt: per-arm MimicGen lanes under one :class:`Scheduler`.

    Args mirror :class:`~.generate.MimicGenPolicy`; ``sources`` is one list per arm
    (:func:`~.source.load_sources` with each arm's ``spec.arm_specs[a]``: same demos, that arm's
    subtask ends).
    """

    in_keys, out_keys = ["eef_pose", "object_poses"], ["action"]

    def __init__(self, sources: Sequence[Sequence[SourceDemo]], spec: MultiArmSpec, object_names: Sequence[str],
                 frames: Sequence[dict], action_dim: int, rng: np.random.Generator):
        super().__init__()
        self.spec, self.rng, self.frames, self.action_dim = spec, rng, frames, action_dim
        self.lanes = [MimicGenPolicy(src, s, object_names, frames, action_dim, rng)
                      for src, s in zip(sources, spec.arm_specs)]
        self.reset()

    def reset(self) -> None:
        for lane in self.lanes:
            lane.reset()
        self.scheduler = Scheduler([len(a) for a in self.spec.arms], self.spec.coordination, self.spec.ordering)
        self.t, self.shared_src = 0, None
        self.held: list = [None] * len(self.lanes)  # the pose and gripper each arm holds while it waits
        self.partner = {c.a: c for c in self.spec.coordination} | {c.b: c for c in self.spec.coordination}

    @property
    def finished(self) -> bool:
        return self.scheduler.done

    @property
    def src_demo_inds(self) -> list[list[int]]:
        return [lane.src_demo_inds for lane in self.lanes]

    def _pick(self, arm: int, eef: np.ndarray, objects: np.ndarray) -> int:
        """The source shared by the arms (or by a coordinated pair): picked by ``arm``'s subtask."""
        lane = self.lanes[arm]
        i = lane.subtask
        obj_now = None if lane.object_index[i] is None else objects[lane.object_index[i]]
        if self.spec.select_src_per_arm or self.spec.select_src_per_subtask or self.shared_src is None:
            j = lane.select(i, eef, obj_now)
            if not self.spec.select_src_per_arm:
                self.shared_src = j
            return j
        return self.shared_src

    def _delta(self, c: Coordination, j: int, objects: np.ndarray) -> np.ndarray:
        """The coordination's one transform, from arm ``c.a``'s subtask object."""
        lane = self.lanes[c.a[0]]
        k = lane.object_index[c.a[1]]
        if c.mode == "replay" or k is None:
            return np.eye(4)
        src = lane.sources[j].object_poses[lane.bounds[j][c.a[1]][0], k]  # the object where the source's pair began
        if c.mode == "translate":  # the object's displacement alone: p_now - p_src (not R_now R_src^T's lever arm)
            delta = np.eye(4)
            delta[:3, 3] = objects[k][:3, 3] - src[:3, 3]
            return delta
        return objects[k] @ np.linalg.inv(src)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        eefs = tensordict.get("eef_pose").double().numpy()
        objects = tensordict.get("object_poses").double().numpy()
        for group in self.scheduler.startable(self.t):
            c = self.partner.get((group[0], self.lanes[group[0]].subtask)) if len(group) == 2 else None
            shared = c is not None or not self.spec.select_src_per_arm
            j = self._pick(group[0], eefs[group[0]], objects) if shared else None  # None: the lane picks its own
            delta = None if c is None else self._delta(c, j, objects)
            lengths = {}
            for arm in group:
                lane = self.lanes[arm]
                lane._plan(eefs[arm], objects, src=j, delta=delta)
                lengths[arm] = len(lane.queue)
            for arm, pad in self.scheduler.start(lengths).items():
                lane = self.lanes[arm]
                first = lane.queue[0]
                hold = self.held[arm] or (eefs[arm], first[1])
                lane.queue.extendleft([(hold[0], hold[1], 0.0)] * pad)
        action = np.zeros(self.action_dim)
        for arm, lane in enumerate(self.lanes):
            if lane.queue:
                target, grip, sigma = lane.queue.popleft()
                self.held[arm] = (target, grip)
            elif self.held[arm] is not None:
                target, grip, sigma = *self.held[arm], 0.0
            else:
                continue  # not started: zero action (the delta controller holds the arm)
            a = np.clip(action_from_target(eefs[arm], target, lane.frame), -1.0, 1.0)
            if sigma > 0:
                a = np.clip(a + sigma * self.rng.standard_normal(6), -1.0, 1.0)
            action[lane.pose_slice[0]:lane.pose_slice[1]] = a
            if lane.grip_slice is not None:
                action[lane.grip_slice[0]:lane.grip_slice[1]] = grip
        self.scheduler.advance(self.t)
        self.t += 1
        return tensordict.set("action", torch.as_tensor(action, dtype=torch.float32))



#: PandaDexRH/LH's start pose for TwoArmLift: robosuite's Panda pose with the hand 12 cm higher and
#: turned the same (found by minimising the grip site's error from that goal by Nelder-Mead on the
#: model), so the 15 cm fingers start clear of the pot's handles.
_DEX_START = [0.0, -0.1346, 0.0, -2.6001, 0.0, 2.5951, 0.7854]


def _nn(**kw) -> dict:
    return dict(selection="nearest_neighbor_object", nn_k=3, **kw)


#: Built-in multi-arm specs (DexMimicGen's), for the tasks robozoo has scripted source experts for.
MULTI_ARM_TASKS: dict[str, MultiArmSpec] = {
    # each arm grasps its handle on its own (parallel), then both lift the pot with one transform
    "TwoArmLift": MultiArmSpec(
        "robosuite:TwoArmLift",
        ((Subtask("pot", "arm0_grasp_handle0", (5, 10), **_nn()), Subtask("pot")),
         (Subtask("pot", "arm1_grasp_handle1", (5, 10), **_nn()), Subtask("pot"))),
        coordination=(Coordination((0, 1), (1, 1), "transform"),),
    ),
    # the same with dexterous hands (robosuite-models' PandaDexRH / PandaDexLH: Panda arms with Inspire
    # hands, 6 finger commands each, replayed from the source): each hand hooks its handle, then both lift
    "TwoArmLiftDex": MultiArmSpec(
        "robosuite:TwoArmLift",
        ((Subtask("pot", "arm0_grasp_handle0", (5, 10), **_nn()), Subtask("pot")),
         (Subtask("pot", "arm1_grasp_handle1", (5, 10), **_nn()), Subtask("pot"))),
        coordination=(Coordination((0, 1), (1, 1), "transform"),),
        env_kwargs=dict(robots=["PandaDexRH", "PandaDexLH"], init_qpos=[_DEX_START, _DEX_START]),
    ),
    # the humanoid: GR1 (arms only, Fourier hands) lifts the pot with both hands, arms by mink IK
    # (envs/mink_arms.py says why not robosuite's WHOLE_BODY_IK), stood 20 cm closer than robosuite
    # puts it and the pot turned at most 0.2 rad from facing it, so both handles are in reach
    "TwoArmLiftGR1": MultiArmSpec(
        "robosuite:TwoArmLift",
        ((Subtask("pot", "arm0_grasp_handle0", (3, 6), **_nn()), Subtask("pot")),
         (Subtask("pot", "arm1_grasp_handle1", (3, 6), **_nn()), Subtask("pot"))),
        coordination=(Coordination((0, 1), (1, 1), "transform"),),
        env_kwargs=dict(robots="GR1ArmsOnly", controller="MINK_IK", base_offset=[[0.2, 0.0, 0.0]],
                        object_rotation=[np.pi - 0.2, np.pi + 0.2]),
    ),
    # arm 0 picks the hammer up (relative to the hammer) while arm 1 waits; the hand-over is a coordinated
    # pair replayed where it happened (arm 0 carries and holds, arm 1 comes in and grasps the handle: they
    # end together at arm 1's grasp); arm 0 may let go only once arm 1 holds it (ordering); arm 1 lifts
    "TwoArmHandover": MultiArmSpec(
        "robosuite:TwoArmHandover",
        ((Subtask("hammer", "arm0_grasp_hammer", (5, 10), **_nn()), Subtask("hammer", "arm1_grasp_handle"),
          Subtask(None)),
         (Subtask(None, "arm0_grasp_hammer"), Subtask(None, "arm1_grasp_handle"), Subtask(None))),
        coordination=(Coordination((0, 1), (1, 1), "replay"),),
        ordering=(Ordering((0, 0), (1, 1)), Ordering((1, 1), (0, 2))),
    ),
    # the paper's Transport, all three kinds in one task. In parallel: arm 0 takes the lid off (relative
    # to the lid), grasps the hammer in the start bin (relative to the hammer) and lifts it clear of the
    # walls (relative to the hammer again, so the bridge into the replayed carry turns it in the air, not
    # in the bin); arm 1 grasps the trash (relative to it) and drops it in the trash bin (relative to
    # that bin). Coordinated: the hand-over, replayed where it happened (both end at arm 1's grasp).
    # Ordered: arm 0 lets go only once arm 1 holds it. Then arm 1 puts it in the target bin (relative to
    # that bin) only once arm 0's fingers are clear of the hammer (ordering: without it, a place
    # segment from one source and a release from another pulled the hammer out of a closing hand,
    # 19 of 52 attempts), while arm 0 backs off.
    "TwoArmTransport": MultiArmSpec(
        "robosuite:TwoArmTransport",
        ((Subtask("transport_start_bin_lid", "arm0_grasp_lid", (5, 10), **_nn()),
          Subtask("payload", "arm0_grasp_payload", (5, 10), **_nn()),
          Subtask("payload", "arm0_lift_payload", **_nn()),
          Subtask("payload", "arm1_grasp_payload", **_nn()), Subtask(None, "arm0_clear_payload"), Subtask(None)),
         (Subtask("trash", "arm1_grasp_trash", (5, 10), **_nn()),
          Subtask("transport_trash_bin", "trash_in_trash_bin"),
          Subtask("payload", "arm1_grasp_payload"), Subtask("transport_target_bin"))),
        coordination=(Coordination((0, 3), (1, 2), "replay"),),  # --coordination transform: Δ from the hammer
        ordering=(Ordering((1, 2), (0, 4)), Ordering((0, 4), (1, 3))),
        # a new pick per subtask, by the hammer for the hammer's: it lies head to +y or to -y, and a
        # segment from a source whose hammer lay the other way turns the hand half a turn about it
        # (measured: picked at random, the hand-over pair handed the hammer over head first; 4/24)
        select_src_per_subtask=True,
        horizon=500,  # the sources take 300-460 steps
    ),
}


def multi_arm_spec(task: str | MultiArmSpec, *, mode: str | None = None, ordering: bool = True,
                   **overrides) -> MultiArmSpec:
    """A built-in spec by name, with every coordination's ``mode`` replaced (an ablation), the
    orderings dropped (``ordering=False``, the other ablation) and ``overrides`` applied to every subtask."""
    if isinstance(task, MultiArmSpec):
        spec = task
    else:
        name = task.split(":", 1)[-1]
        if name not in MULTI_ARM_TASKS:
            raise KeyError(f"no multi-arm spec for {task!r}: built-in specs exist for {sorted(MULTI_ARM_TASKS)}")
        spec = MULTI_ARM_TASKS[name]
    arms = tuple(tuple(dataclasses.replace(s, **overrides) for s in subs) for subs in spec.arms) if overrides else spec.arms
    coordination = tuple(dataclasses.replace(c, mode=mode) for c in spec.coordination) if mode else spec.coordination
    return dataclasses.replace(spec, arms=arms, coordination=coordination, ordering=spec.ordering if ordering else ())
