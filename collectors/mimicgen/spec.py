"""What MimicGen needs to know about a task: its object-centric subtasks and how to generate.

A task is a sequence of subtasks (Mandlekar et al. 2023, Sec. 3), each a contiguous piece of
a demo whose end-effector motion is fixed relative to one object: *grasp the red cube* is
relative to the red cube, *put it on the green cube* relative to the green one. Subtask
``i`` ends where its ``signal`` (one of ``env.subtask_names``) first turns on after the
previous subtask's end, moved by ``randint(*term_offset)`` on each attempt; the last
subtask ends with the demo.

The built-in :data:`TASKS` follow NVlabs/mimicgen's robosuite templates (offsets (10, 20)
and nearest-neighbour selection for Stack and Square) with the objects as robozoo's envs
name them. A subtask whose object does not move (Square's peg and PickPlace's bin are
fixed in the arena) has ``object=None``: its poses are replayed in the world frame.
"""

from __future__ import annotations

import dataclasses
from typing import Literal, Sequence

__all__ = ["Subtask", "TaskSpec", "TASKS", "SELECTION_STRATEGIES", "task_spec"]

SELECTION_STRATEGIES = ("random", "nearest_neighbor_object", "nearest_neighbor_robot_distance")


@dataclasses.dataclass(frozen=True)
class Subtask:
    """One object-centric subtask.

    Attributes:
        object: the object (a name in ``env.object_names``) the motion is relative to;
            ``None``: the world frame (the segment is replayed where it was).
        signal: the ``subtask_signals`` entry whose first 0 -> 1 edge ends this subtask;
            ``None`` for the last subtask (it ends with the demo).
        term_offset: ``(lo, hi)``: each attempt moves this subtask's end by ``randint(lo, hi)``
            steps (inclusive); must be ``(0, 0)`` for the last one.
        selection: how the source demo is picked (:data:`SELECTION_STRATEGIES`):
            ``random``; ``nearest_neighbor_object``: the sources whose object pose at the
            segment start is nearest the current one; ``nearest_neighbor_robot_distance``:
            those whose transformed first pose is nearest the current end effector.
        nn_k: nearest-neighbour strategies pick uniformly among the ``nn_k`` nearest.
        pos_weight, rot_weight: the pose distance ``w_p ||dp|| + w_r angle`` (m, rad).
        action_noise: σ of the Gaussian noise added to the pose action (MimicGen: 0.05).
        num_interpolation_steps: bridge waypoints from the previous target to this segment.
        num_fixed_steps: extra steps holding the segment's first pose after the bridge.
        noise_during_interpolation: also add ``action_noise`` on the bridge.
    """

    object: str | None
    signal: str | None = None
    term_offset: tuple[int, int] = (0, 0)
    selection: Literal["random", "nearest_neighbor_object", "nearest_neighbor_robot_distance"] = "random"
    nn_k: int = 3
    pos_weight: float = 1.0
    rot_weight: float = 1.0
    action_noise: float = 0.05
    num_interpolation_steps: int = 5
    num_fixed_steps: int = 0
    noise_during_interpolation: bool = False

    def __post_init__(self):
        lo, hi = self.term_offset
        if lo > hi:
            raise ValueError(f"Subtask term_offset must be (lo, hi) with lo <= hi, got {self.term_offset}")
        if self.selection not in SELECTION_STRATEGIES:
            raise ValueError(f"Subtask selection {self.selection!r} is not one of {SELECTION_STRATEGIES}")
        if self.nn_k < 1 or self.action_noise < 0 or self.num_interpolation_steps < 0 or self.num_fixed_steps < 0:
            raise ValueError(f"Subtask needs nn_k >= 1 and action_noise, num_interpolation_steps, "
                             f"num_fixed_steps >= 0, got {self}")


@dataclasses.dataclass(frozen=True)
class TaskSpec:
    """A task's subtasks and the generation options that apply to the whole demo.

    Attributes:
        env: the env spec the sources were recorded in (``make_env(env)``).
        subtasks: in order; the last has ``signal=None``.
        select_src_per_subtask: pick a new source demo for every subtask (MimicGen's
            ``select_src_per_subtask``); ``False`` keeps the first subtask's pick.
        interpolate_from_last_target: start each bridge at the previous segment's last
            commanded pose (MimicGen's default) rather than at the current end effector.
        arm: which arm (index into ``env.arm_names``) the subtasks move.
        settle_tolerance: before a waypoint that changes the gripper command, keep commanding
            the previous waypoint until the end effector is within this distance of it (m),
            for at most ``max_settle_steps`` steps; ``None`` (MimicGen) never waits. Why:
            the OSC controller lags its waypoints, and a copied close/open that fires before
            the arm arrives misses the grasp or drops the object short (docs/RESULTS.md,
            "Why Stack fails").
    """

    env: str
    subtasks: tuple[Subtask, ...]
    select_src_per_subtask: bool = False
    interpolate_from_last_target: bool = True
    arm: int = 0
    settle_tolerance: float | None = None
    max_settle_steps: int = 10

    def __post_init__(self):
        if not self.subtasks:
            raise ValueError("TaskSpec needs at least one subtask")
        *head, last = self.subtasks
        if last.signal is not None or last.term_offset != (0, 0):
            raise ValueError(f"the last subtask ends with the demo: signal=None and term_offset=(0, 0), got {last}")
        missing = [i for i, s in enumerate(head) if s.signal is None]
        if missing:
            raise ValueError(f"subtasks {missing} have no signal: every subtask but the last needs one to end it")

    def check_env(self, object_names: Sequence[str], subtask_names: Sequence[str], n_arms: int) -> None:
        """Raise a ValueError naming what this spec asks for that the env lacks."""
        for i, s in enumerate(self.subtasks):
            if s.object is not None and s.object not in object_names:
                raise ValueError(f"{self.env}: subtask {i} is relative to object {s.object!r}, but the env's objects "
                                 f"are {list(object_names)}; fix the TaskSpec's object names")
            if s.signal is not None and s.signal not in subtask_names:
                raise ValueError(f"{self.env}: subtask {i} ends on signal {s.signal!r}, but the env's subtask "
                                 f"signals are {list(subtask_names)}")
        if not 0 <= self.arm < n_arms:
            raise ValueError(f"{self.env}: arm {self.arm} out of range for {n_arms} arm(s)")


def _nn(**kw) -> dict:
    return dict(selection="nearest_neighbor_object", nn_k=3, **kw)


#: Built-in specs for the robosuite tasks robozoo has scripted source experts for.
TASKS: dict[str, TaskSpec] = {
    "Lift": TaskSpec("robosuite:Lift", (Subtask("cube", "grasp", (5, 10), **_nn()), Subtask("cube"))),
    "Stack": TaskSpec(
        "robosuite:Stack", (Subtask("cubeA", "grasp", (10, 20), **_nn()), Subtask("cubeB", **_nn()))
    ),
    "NutAssemblySquare": TaskSpec(
        "robosuite:NutAssemblySquare",
        (Subtask("SquareNut", "grasp_SquareNut", (10, 20), **_nn()), Subtask(None)),  # the peg is fixed
    ),
    "PickPlaceCan": TaskSpec(
        "robosuite:PickPlaceCan", (Subtask("Can", "grasp_Can", (10, 20), **_nn()), Subtask(None))  # the bin is fixed
    ),
}


def task_spec(task: str | TaskSpec, **overrides) -> TaskSpec:
    """A built-in spec by name (``"Stack"`` or ``"robosuite:Stack"``), or ``task`` itself, with
    ``overrides`` applied to every subtask (e.g. ``selection="random"``, ``action_noise=0``)."""
    if isinstance(task, TaskSpec):
        spec = task
    else:
        name = task.split(":", 1)[-1]
        if name not in TASKS:
            raise KeyError(f"no MimicGen task spec for {task!r}: built-in specs exist for {sorted(TASKS)}; "
                           "pass a TaskSpec for others")
        spec = TASKS[name]
    if overrides:
        spec = dataclasses.replace(spec, subtasks=tuple(dataclasses.replace(s, **overrides) for s in spec.subtasks))
    return spec
