"""MT3's demo library: one scripted demo per task (or K), recorded on ``zoo:tabletop``, kept in HDF5.

:func:`record_demo` runs the task's expert once and cuts the episode at its bottleneck
(:class:`~.demo.MT3Demo`); the poses kept are the *commanded* grip-site poses (what the
controller was told to reach, as MimicGen's ``target_pose``), so a replay commands the same
motion. :func:`write_library` / :func:`read_library` keep demos in a robomimic-style file
(written atomically)::

    data/                       attrs: format = "robozoo-mt3", total, env_args (JSON)
      demo_<i>/                 attrs: language, task_id, bottleneck_index, num_samples
        actions (T, 5)   obs/observation (T, 12)   states (T, S)
        mt3/cloud (N, 3)        the reference object's segmented cloud at the start, world frame
        mt3/target_poses (T + 1, 4, 4)   mt3/gripper (T + 1,)   commanded poses and gripper (> 0 closed)
        mt3/object_pose (4, 4)  the reference object's true pose at the start (for measuring pose error)

The actions and observations are what the BC baselines train on; MT3 itself uses the
``mt3/`` group.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Sequence

import h5py
import numpy as np

from ...envs import make_env
from ...envs.tabletop import TabletopTask, topdown_pose
from ...replay.hdf5 import DatasetError, atomic_hdf5
from .demo import MT3Demo

__all__ = ["record_demo", "build_library", "write_library", "read_library"]

FORMAT = "robozoo-mt3"


def record_demo(env, expert=None, *, attempts: int = 3) -> MT3Demo:
    """One successful expert episode on ``env`` (a ``zoo:tabletop`` env), as an :class:`MT3Demo`.

    ``meta`` holds ``task_id``, ``observations`` ``[T, 12]``, ``actions`` ``[T, 5]``, ``states``,
    ``target_poses``/``gripper_commands`` (the whole commanded trajectory), ``bottleneck_index`` and
    ``object_pose`` (the reference object's true start pose).

    Raises:
        RuntimeError: the expert failed ``attempts`` times in a row (each try is a new reset).
    """
    from ..experts.tabletop import TabletopExpert  # here: the expert itself imports retrieval's demo record

    expert = expert if expert is not None else TabletopExpert(env.task)
    for _ in range(attempts):
        td = env.reset()
        cloud = td["cloud"][td["cloud_valid"]].double().numpy()
        ref = td["object_poses"][1 if env.task.held else 0].double().numpy()
        obs, acts, states = [], [], []
        for _ in range(env.max_steps):
            td = expert(td)
            obs.append(td["observation"].numpy()), acts.append(td["action"].numpy()), states.append(td["state"].numpy())
            td = env.step(td)
            nxt = td["next"]
            if nxt["done"].item():
                break
            td = nxt
        if not nxt["success"].item():
            continue
        obs_all = np.concatenate([np.stack(obs), nxt["observation"].numpy()[None]])
        poses = np.stack([topdown_pose(o[6:9], float(o[9])) for o in obs_all.astype(np.float64)])
        gripper = obs_all[:, 10].astype(np.float64)
        b = min(expert.bottleneck_index + 1, len(poses) - 2)  # the command reaches plan[k] after step k
        return MT3Demo.from_trajectory(
            env.task.name, cloud, poses, gripper, b, task_id=env.task.id, observations=np.stack(obs),
            actions=np.stack(acts), states=np.stack(states), target_poses=poses, gripper_commands=gripper,
            object_pose=ref)
    raise RuntimeError(f"record_demo: the expert failed {attempts} times on {env.task.id!r}")


def build_library(tasks: Sequence[TabletopTask], demos_per_task: int = 1, *, seed: int = 0,
                  **env_options) -> list[MT3Demo]:
    """``demos_per_task`` demos of every task (each task's env seeded ``seed + index``)."""
    from ..experts.tabletop import TabletopExpert

    out = []
    for i, task in enumerate(tasks):
        env = make_env("zoo:tabletop", task=task, **env_options)
        env.set_seed(seed + i)
        expert = TabletopExpert(task)
        out += [record_demo(env, expert) for _ in range(demos_per_task)]
        env.close()
    return out


def write_library(path: str | os.PathLike, demos: Sequence[MT3Demo], env_options: dict | None = None) -> Path:
    """Write ``demos`` (from :func:`record_demo`) to ``path`` atomically (the layout above)."""
    path = Path(path)
    if not demos:
        raise DatasetError(f"{path}: no demos to write")
    with atomic_hdf5(path) as f:
        data = f.create_group("data")
        data.attrs.update(format=FORMAT, total=len(demos), env_args=json.dumps(dict(env_name="zoo:tabletop",
                                                                                     env_kwargs=env_options or {})))
        for i, d in enumerate(demos):
            g = data.create_group(f"demo_{i}")
            m = d.meta
            g.attrs.update(language=d.task, task_id=m["task_id"], bottleneck_index=int(m["bottleneck_index"]),
                           num_samples=len(m["actions"]))
            g["actions"], g["obs/observation"], g["states"] = m["actions"], m["observations"], m["states"]
            g["mt3/cloud"], g["mt3/target_poses"], g["mt3/gripper"] = d.cloud, m["target_poses"], m["gripper_commands"]
            g["mt3/object_pose"] = m["object_pose"]
    return path


def read_library(path: str | os.PathLike) -> list[MT3Demo]:
    """The demos of a library file, validated; a :class:`~robozoo.replay.DatasetError` names the
    demo and the key that is missing or malformed (e.g. a library written without its clouds)."""
    path = Path(path)
    fix = "rebuild it: python recipes/mt3.py --build-library (or collectors.retrieval.write_library)"
    if not path.is_file():
        raise DatasetError(f"{path}: demo library not found. Fix: {fix}")
    try:
        f = h5py.File(path, "r")
    except OSError as e:
        raise DatasetError(f"{path}: not a readable HDF5 file ({e}). Fix: {fix}") from e
    demos = []
    with f:
        if "data" not in f or f["data"].attrs.get("format") != FORMAT:
            raise DatasetError(f"{path}: not an MT3 demo library (no data group with format={FORMAT!r}). Fix: {fix}")
        names = sorted(f["data"].keys(), key=lambda n: int(n.split("_")[-1]))
        if not names:
            raise DatasetError(f"{path}: the library holds no demos. Fix: {fix}")
        for name in names:
            g = f["data"][name]
            for key in ("mt3/cloud", "mt3/target_poses", "mt3/gripper", "actions", "obs/observation"):
                if key not in g:
                    raise DatasetError(f"{path}, demo '{name}': missing '{key}'"
                                       + (" (the library has no point clouds: MT3 cannot retrieve or estimate "
                                          "pose without them)" if key == "mt3/cloud" else "") + f". Fix: {fix}")
            cloud, poses, grip = g["mt3/cloud"][()], g["mt3/target_poses"][()], g["mt3/gripper"][()]
            if cloud.ndim != 2 or cloud.shape[1] != 3 or len(cloud) == 0 or not np.isfinite(cloud).all():
                raise DatasetError(f"{path}, demo '{name}', key 'mt3/cloud': expected [N >= 1, 3] finite points, got "
                                   f"shape {cloud.shape}. Fix: {fix}")
            b = int(g.attrs["bottleneck_index"])
            demo = MT3Demo.from_trajectory(
                str(g.attrs["language"]), cloud, poses, grip, b, task_id=str(g.attrs["task_id"]),
                observations=g["obs/observation"][()], actions=g["actions"][()],
                states=g["states"][()] if "states" in g else None, target_poses=poses, gripper_commands=grip,
                object_pose=g["mt3/object_pose"][()] if "mt3/object_pose" in g else None)
            demos.append(demo)
    return demos

