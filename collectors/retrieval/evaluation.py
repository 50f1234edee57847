"""Evaluating MT3's policies the way MT3 reports them: success per split and skill, and a failure breakdown.

Failed episodes are put in MT3's categories, checked in this order: **wrong retrieval** (seen
split: the retrieved demo is not the task's own), **pose error** (the estimated Δ is > 10 mm
or > 10° from the simulator's truth at the object's origin, modulo the object's symmetry; with
BC alignment, the predicted bottleneck against the retrieved demo's carried by the true Δ),
**alignment failure** (the hand came no closer than 15 mm to the bottleneck it was sent to,
over the alignment's last step and the 5 after it: the arm lags its command by ~3 cm while moving), **interaction failure** (the rest).
"""

from __future__ import annotations

import numpy as np

from ...envs.tabletop import TabletopTask
from .policy import MT3Policy

__all__ = ["failure", "pose_error", "run_episode", "summarise"]


def _symmetry(task: TabletopTask) -> float:
    """The yaw period of the reference object's shape (rad; 0: any yaw)."""
    cls = task.other if task.held else task.obj
    return {"bowl": 0.0, "box": np.pi, "peg": np.pi / 2, "hole": np.pi / 2}.get(cls, 2 * np.pi)


def _yaw(T: np.ndarray) -> float:
    return float(np.arctan2(T[1, 0], T[0, 0]))


def pose_error(task: TabletopTask, delta: np.ndarray, demo_pose: np.ndarray, live_pose: np.ndarray) -> tuple[float, float]:
    """(mm, deg) between the estimated Δ and the true one, at the object's origin, modulo its symmetry."""
    true = live_pose @ np.linalg.inv(demo_pose)
    mm = 1000 * float(np.linalg.norm((delta @ demo_pose)[:3, 3] - live_pose[:3, 3]))
    period = _symmetry(task)
    d = _yaw(delta) - _yaw(true)
    deg = 0.0 if period == 0 else float(np.degrees(abs((d + period / 2) % period - period / 2)))
    return mm, deg


def run_episode(env, policy, task: TabletopTask, demo_poses: dict) -> dict:
    """One evaluation episode, with the failure breakdown's evidence."""
    policy.task = task.name
    td = env.reset()
    live = td["object_poses"][1 if task.held else 0].double().numpy()
    aligned_error = None  # the closest the hand comes to the bottleneck from the end of alignment on (5 steps)
    for _ in range(env.max_steps):
        td = env.step(policy(td))
        nxt = td["next"]
        if isinstance(policy, MT3Policy) and 0 <= policy.steps_since_alignment < 6:
            gap = 1000 * float(np.linalg.norm(nxt["eef_pose"][0, :3, 3].double().numpy()
                                              - policy.info["bottleneck"][:3, 3]))
            aligned_error = gap if aligned_error is None else min(aligned_error, gap)
        if nxt["done"].item():
            break
        td = nxt
    out = dict(task=task.id, skill=task.skill, success=bool(nxt["success"].item()), alignment_error_mm=aligned_error)
    if isinstance(policy, MT3Policy):
        info = policy.info
        out.update(demo_task_id=info["demo_task_id"], seconds=info["seconds"])
        if policy.alignment == "bc":  # the predicted bottleneck against the retrieved demo's, carried by the truth
            true = live @ np.linalg.inv(demo_poses[info["demo"]]) @ policy.library[info["demo"]].bottleneck
            used = info["bottleneck"]
            yaw = np.arctan2(used[1, 0], used[0, 0]) - np.arctan2(true[1, 0], true[0, 0])
            out["pose_error_mm"] = 1000 * float(np.linalg.norm(used[:3, 3] - true[:3, 3]))
            out["pose_error_deg"] = float(np.degrees(abs((yaw + np.pi / 2) % np.pi - np.pi / 2)))  # gripper: mod pi
        elif "delta" in info:
            out["pose_error_mm"], out["pose_error_deg"] = pose_error(task, info["delta"],
                                                                     demo_poses[info["demo"]], live)
    return out


def failure(ep: dict, split: str) -> str | None:
    """MT3's failure categories, checked in this order."""
    if ep["success"]:
        return None
    if split == "seen" and ep.get("demo_task_id") not in (None, ep["task"]):
        return "wrong retrieval"
    if ep.get("pose_error_mm", 0) > 10 or ep.get("pose_error_deg", 0) > 10:
        return "pose error"
    if ep.get("alignment_error_mm") is not None and ep["alignment_error_mm"] > 15:
        return "alignment failure"
    return "interaction failure"


def summarise(episodes: list[dict], split: str) -> dict:
    by_skill: dict[str, list[bool]] = {}
    for ep in episodes:
        by_skill.setdefault(ep["skill"], []).append(ep["success"])
    fails: dict[str, int] = {}
    for ep in episodes:
        f = failure(ep, split)
        if f:
            fails[f] = fails.get(f, 0) + 1
    s = dict(success=float(np.mean([e["success"] for e in episodes])), episodes=len(episodes),
             tasks=len({e["task"] for e in episodes}),
             per_skill={k: float(np.mean(v)) for k, v in by_skill.items()}, failures=fails)
    for key in ("pose_error_mm", "pose_error_deg", "seconds"):
        vals = [e[key] for e in episodes if e.get(key) is not None]
        if vals:
            s[key] = dict(median=float(np.median(vals)), mean=float(np.mean(vals)), p90=float(np.quantile(vals, 0.9)),
                          max=float(np.max(vals)))
    if split == "seen" and episodes and "demo_task_id" in episodes[0]:
        s["retrieval_accuracy"] = float(np.mean([e["demo_task_id"] == e["task"] for e in episodes]))
    return s
