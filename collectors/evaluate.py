"""Evaluation runner: N episodes of a deterministic policy -> success rate, mean return, video."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Callable

import numpy as np
from tensordict import TensorDictBase
from torchrl.envs import EnvBase

from .rollout import run_episodes

__all__ = ["write_demo_video", "evaluate"]


def evaluate(
    env: EnvBase,
    policy: Callable[[TensorDictBase], TensorDictBase],
    episodes: int = 50,
    *,
    deterministic: bool = True,
    video_path: str | Path | None = None,
    video_episodes: int = 1,
    fps: int = 25,
    max_env_steps: int | None = 10_000_000,
    stop_on_success: bool = False,
) -> dict:
    """Evaluate ``policy`` for ``episodes`` episodes.

    Args:
        env: a robozoo env (batched envs run their slots in parallel).
        policy: a TensorDictModule (or any callable) that writes ``action``.
        episodes: number of episodes.
        deterministic: evaluate the policy's mode (``ExplorationType.DETERMINISTIC``).
        video_path: write an MP4 of the first ``video_episodes`` episodes (imageio/ffmpeg).
        fps: video frame rate.
        max_env_steps: safety cap (see :func:`robozoo.collectors.rollout.run_episodes`).
        stop_on_success: end each episode at its first success (unbatched envs; see
            :func:`~robozoo.collectors.rollout.run_episodes`).

    Returns:
        ``{"success_rate", "return_mean", "return_std", "length_mean", "episodes",
        "env_steps", "wall_s"}`` (``success_rate`` is ``None`` when the task defines no
        success, ``env.has_success`` false) and ``"video"`` when one was written.

    >>> from robozoo.envs import make_env
    >>> from robozoo.collectors import make_expert
    >>> env = make_env("zoo:reach-2dof", num_envs=8)
    >>> evaluate(env, make_expert(env), episodes=16)["success_rate"]
    1.0
    """
    t0 = time.perf_counter()
    render = video_episodes if video_path is not None else 0
    eps = list(run_episodes(env, policy, episodes, render=render, deterministic=deterministic, max_env_steps=max_env_steps,
                            stop_on_success=stop_on_success))
    returns = np.array([e.ret for e in eps])
    has_success = getattr(env, "has_success", True)
    out = {
        "success_rate": float(np.mean([e.success for e in eps])) if has_success else None,
        "return_mean": float(returns.mean()),
        "return_std": float(returns.std()),
        "length_mean": float(np.mean([e.length for e in eps])),
        "episodes": len(eps),
        "env_steps": int(sum(e.length for e in eps)),
        "wall_s": time.perf_counter() - t0,
    }
    frames = [f for e in eps for f in e.frames]
    if video_path is not None:
        import imageio.v2 as imageio

        video_path = Path(video_path)
        video_path.parent.mkdir(parents=True, exist_ok=True)
        imageio.mimwrite(video_path, frames, fps=fps, macro_block_size=1)
        out["video"] = str(video_path)
    return out


def write_demo_video(env: EnvBase, episode: TensorDictBase, path: str | Path, *, fps: int = 20) -> Path:
    """An MP4 of a recorded episode (batch ``[T]`` with ``state``), re-rendered by resetting ``env``
    to each step's state (``env.reset_to``) and rendering its frame: how a person checks a generated demo."""
    import imageio.v2 as imageio

    if "state" not in episode.keys():
        raise ValueError("write_demo_video: the episode has no 'state' to re-render from")
    frames = []
    for state in episode.get("state"):
        env.reset_to(state)
        frames.append(env.render_frame())
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    imageio.mimwrite(path, frames, fps=fps, macro_block_size=1)
    return path
