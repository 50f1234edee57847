"""Source demos for MimicGen: their datagen info, their subtask boundaries, and ``prepare``.

MimicGen reads, per source demo and step (its ``datagen_info``): the controller site's
pose ``eef_pose``, the commanded ``target_pose``, every ``object_poses/<name>``, the
``subtask_term_signals/<name>`` and the ``gripper_action``. robozoo's episodes carry the
first, third and fourth as env keys; :func:`add_target_poses` adds the commanded pose from
the action and the controller frame (not the achieved pose: the generated motion would
lag a step and lose the controller's tracking offset), and :func:`prepare` adds all of it
to a robomimic file recorded elsewhere by replaying its states.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Sequence

import numpy as np
import torch
from tensordict import TensorDictBase

from .poses import ControllerFrame, target_from_action
from .spec import TaskSpec

__all__ = ["SourceDemo", "SourceError", "add_target_poses", "subtask_ends", "load_sources", "prepare"]


class SourceError(ValueError):
    """A source demo that MimicGen cannot use; the message names the demo and the fix."""


def add_target_poses(episode: TensorDictBase, frames: Sequence[dict]) -> TensorDictBase:
    """Set ``target_pose [T, n_arms, 4, 4]``: the pose each step's action commands.

    Args:
        episode: an episode TensorDict with ``eef_pose [T, n_arms, 4, 4]`` (the pose when the
            step's action is applied) and ``action [T, A]``.
        frames: ``env.controller_frames()`` (per arm: ``pose`` action slice and the frame).
    """
    eef = episode.get("eef_pose").double().numpy()
    action = episode.get("action").double().numpy()
    if eef.shape[1] != len(frames):
        raise SourceError(f"the episode has {eef.shape[1]} arm pose(s) but {len(frames)} controller frame(s)")
    target = np.stack([target_from_action(eef[:, i], action[:, f["pose"][0] : f["pose"][1]],
                                          ControllerFrame.from_dict(f)) for i, f in enumerate(frames)], 1)
    episode.set("target_pose", torch.as_tensor(target, dtype=torch.float32))
    return episode


def subtask_ends(signals: np.ndarray, names: Sequence[str], spec: TaskSpec, demo: str = "demo") -> np.ndarray:
    """Exclusive end index of every subtask, before the per-attempt offsets.

    Subtask ``i`` (``i`` < last) ends just after the first step ``t >= start_i`` where its
    signal rises (``sig[t] = 1``, and ``t = 0`` or ``sig[t - 1] = 0``); the next starts
    there; the last ends at ``T``.

    Raises:
        SourceError: a signal that never rises after the previous subtask's end (names the
            demo and the subtask).
    """
    signals = np.asarray(signals).astype(bool)
    T = signals.shape[0]
    ends, start = [], 0
    for i, sub in enumerate(spec.subtasks[:-1]):
        if sub.signal not in names:
            raise SourceError(f"{demo}: subtask {i} ends on signal {sub.signal!r}, but the demo's signals are "
                              f"{list(names)}")
        sig = signals[:, list(names).index(sub.signal)]
        rising = sig & ~np.concatenate([[False], sig[:-1]])
        hits = np.nonzero(rising[start:])[0]
        if not len(hits) or start + hits[0] + 1 >= T:
            raise SourceError(f"{demo}: the signal {sub.signal!r} of subtask {i} never turns on after step {start} "
                              f"(of {T}); the demo does not complete that subtask: drop it or fix the signal")
        start = start + int(hits[0]) + 1
        ends.append(start)
    ends.append(T)
    return np.asarray(ends, dtype=np.int64)


@dataclasses.dataclass
class SourceDemo:
    """One source demo's datagen info, as numpy (world frame, float64 poses).

    Attributes:
        name: the demo's name in its file (e.g. ``demo_3``).
        eef_pose, target_pose: ``[T, n_arms, 4, 4]``.
        object_poses: ``[T, n_obj, 4, 4]``, in ``object_names`` order.
        gripper_action: ``[T, n_arms, g]`` the gripper command(s) from the action.
        state: ``[S]``, the simulator state of its first step (for the Demo-Noise baseline).
        actions: ``[T, A]``.
        ends: ``[n_subtasks]`` exclusive subtask ends (:func:`subtask_ends`).
    """

    name: str
    eef_pose: np.ndarray
    target_pose: np.ndarray
    object_poses: np.ndarray
    gripper_action: np.ndarray
    state: np.ndarray
    actions: np.ndarray
    ends: np.ndarray

    @property
    def T(self) -> int:
        return self.eef_pose.shape[0]

    def bounds(self, spec: TaskSpec, rng: np.random.Generator) -> list[tuple[int, int]]:
        """``[(start, end)]`` per subtask for one attempt: each end moved by ``randint(lo, hi)``
        and kept at least one step after the previous end and before ``T``."""
        out, start = [], 0
        for i, (sub, end) in enumerate(zip(spec.subtasks, self.ends)):
            if i < len(self.ends) - 1:
                lo, hi = sub.term_offset
                end = int(np.clip(end + rng.integers(lo, hi + 1), start + 1, self.T - 1))
            out.append((start, int(end)))
            start = int(end)
        return out


def load_sources(path: str | Path, spec: TaskSpec, frames: Sequence[dict] | None = None,
                 demos: Sequence[str] | None = None) -> tuple[list[SourceDemo], dict]:
    """Read a robomimic/robozoo HDF5 file's demos as :class:`SourceDemo` s.

    Args:
        path: the file; it must have ``datagen_info`` with ``target_pose`` (robozoo writes it
            for demos recorded through ``collect_sources``; :func:`prepare` adds it to others).
        spec: the task spec (checked against the file's object and signal names).
        frames: controller frames; default the file's ``robozoo_meta`` ones.
        demos: demo names to use (default: all, in file order).

    Returns:
        (sources, meta): the demos and the file's meta.
    """
    from ...replay import read_demos

    episodes, meta = read_demos(path)
    names = list(meta.get("demos") or [f"demo_{i}" for i in range(len(episodes))])
    if demos is not None:
        missing = sorted(set(demos) - set(names))
        if missing:
            raise SourceError(f"{path}: no demos {missing}; it has {names[:10]}{'...' if len(names) > 10 else ''}")
        keep = [names.index(d) for d in demos]
        episodes, names = [episodes[i] for i in keep], list(demos)
    object_names, signal_names = list(meta.get("object_names", [])), list(meta.get("subtask_names", []))
    n_arms = episodes[0].get("eef_pose").shape[1] if episodes and "eef_pose" in episodes[0].keys() else 0
    spec.check_env(object_names, signal_names, max(n_arms, 1))
    frames = frames if frames is not None else meta.get("controller_frames")
    out = []
    for name, ep in zip(names, episodes):
        if "target_pose" not in ep.keys() or "eef_pose" not in ep.keys():
            raise SourceError(
                f"{path}, {name}: no datagen_info/target_pose (the commanded pose MimicGen re-targets): the file was "
                "not recorded with datagen info. Prepare it: `python -m robozoo.collectors.mimicgen.source "
                f"{path}` (prepare() replays the states and adds it), or record sources with collect_sources"
            )
        g = [] if not frames else [f["gripper"] for f in frames]
        action = ep.get("action").double().numpy()
        grip = np.stack([action[:, s:e] for s, e in g], 1) if g and all(x is not None for x in g) else \
            np.zeros((ep.batch_size[0], n_arms, 0))
        out.append(SourceDemo(
            name=name,
            eef_pose=ep.get("eef_pose").double().numpy(),
            target_pose=ep.get("target_pose").double().numpy(),
            object_poses=ep.get("object_poses").double().numpy(),
            gripper_action=grip,
            state=ep.get("state")[0].double().numpy(),
            actions=action,
            ends=subtask_ends(ep.get("subtask_signals").numpy(), signal_names, spec, demo=f"{path}, {name}"),
        ))
    if not out:
        raise SourceError(f"{path}: no demos to use as sources")
    return out, meta


def prepare(path: str | Path, env=None) -> Path:
    """Add MimicGen's datagen info to a robomimic file recorded elsewhere, in place (atomically).

    Replays every demo's ``states`` in the file's env (``env_args``, or ``env``): at each
    step it resets to the stored state and reads the env's keys (eef and object poses,
    subtask signals, gripper), then adds the commanded ``target_pose`` from the stored
    action (as NVlabs/mimicgen's ``prepare_src_dataset.py`` does). The file is rewritten
    through :func:`robozoo.replay.write_demos`, so the original stays intact on any error.
    """
    from ...envs import make_env
    from ...replay import read_demos, write_demos

    path = Path(path)
    episodes, meta = read_demos(path)
    if env is None:
        args = meta.get("env_args") or {}
        name = args.get("env_name")
        if not name:
            raise SourceError(f"{path}: no env_args/env_name to rebuild the env from; pass env=make_env(...)")
        if args.get("type") == "robozoo":
            env = make_env(name, **(args.get("env_kwargs") or {}))
        else:  # robomimic's robosuite env_args: the task, and the robots where given (OSC_POSE is robozoo's default)
            robots = (args.get("env_kwargs") or {}).get("robots")
            env = make_env(f"robosuite:{name}", **({"robots": robots} if robots else {}))
    frames = env.controller_frames()
    out = []
    for ep in episodes:
        rows = [env.reset_to(s) for s in ep.get("state")]
        for key in ("eef_pose", "object_poses", "subtask_signals", "gripper"):
            if key in rows[0].keys():
                ep.set(key, torch.stack([r.get(key) for r in rows]))
        out.append(add_target_poses(ep, frames))
    meta = {**meta, **env.dataset_meta()}
    meta.pop("demos", None)
    return write_demos(path, out, meta)


if __name__ == "__main__":  # python -m robozoo.collectors.mimicgen.source FILE [FILE ...]
    import sys

    for p in sys.argv[1:]:
        print(f"prepared {prepare(p)}")
