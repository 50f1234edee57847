"""Episode iteration shared by evaluation and demo collection.

One stepping loop (TorchRL's ``step_and_maybe_reset``, as its Collector uses) serves
batched and unbatched envs. Every batch slot runs a fixed quota of episodes, so short
episodes (often the successful ones) are not over-counted in batched evaluation.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Iterator

import torch
from tensordict import TensorDictBase
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type

__all__ = ["Episode", "run_episodes", "random_policy", "observation_stats"]


@dataclass
class Episode:
    """One finished episode.

    Attributes:
        ret: undiscounted return.
        length: number of steps.
        success: ``success`` was true at some step (robomimic's convention).
        steps: the episode as a TensorDict of batch ``[T]`` (only when kept).
        frames: RGB frames ``[H, W, 3]`` (only when rendering).
    """

    ret: float
    length: int
    success: bool
    steps: TensorDictBase | None = None
    frames: list = field(default_factory=list)


def random_policy(env: EnvBase) -> Callable[[TensorDictBase], TensorDictBase]:
    """A policy that samples the action spec uniformly."""

    def policy(td: TensorDictBase) -> TensorDictBase:
        return td.set("action", env.action_spec.rand())

    return policy


def observation_stats(env: EnvBase, num_steps: int = 1000, key: str = "observation") -> tuple[torch.Tensor, torch.Tensor]:
    """Mean and std of ``key`` over ``num_steps`` random-policy env steps (episodes auto-reset).

    What TorchRL's ``ObservationNorm.init_stats`` computes, returned as plain tensors so a
    network can own the normalisation (:class:`robozoo.agents.networks.ObservationNormalizer`)
    and offline data needs no transform. Random actions keep the stats independent of any
    prior data, so agents with and without demos normalise alike.

    Returns:
        ``(loc [|S|], scale [|S|])``.
    """
    if num_steps < 2:
        raise ValueError(f"observation_stats: num_steps must be >= 2, got {num_steps}")
    batch = 1 if len(env.batch_size) == 0 else env.batch_size[0]
    td = env.rollout(max(2, -(-num_steps // batch)), break_when_any_done=False)
    obs = td.get(key).reshape(-1, td.get(key).shape[-1]).float()
    if not torch.isfinite(obs).all():
        raise ValueError(f"observation_stats: {key!r} has NaN/inf values under random actions; fix the env first")
    return obs.mean(0), obs.std(0)


def run_episodes(
    env: EnvBase,
    policy: Callable[[TensorDictBase], TensorDictBase],
    episodes: int,
    *,
    keep_steps: bool = False,
    render: int = 0,
    deterministic: bool = True,
    max_env_steps: int | None = None,
    stop_on_success: bool = False,
) -> Iterator[Episode]:
    """Run ``policy`` in ``env`` until ``episodes`` episodes have finished.

    Args:
        env: a TorchRL env, unbatched (``batch_size=[]``) or with one batch dim.
        policy: maps a TensorDict to one with ``action`` set (a TensorDictModule).
        episodes: how many episodes to yield.
        keep_steps: attach each episode's steps (batch ``[T]``) to the result.
        render: render frames of the first ``render`` episodes of slot 0 (needs
            ``env.render_frame()``).
        deterministic: run the policy under ``ExplorationType.DETERMINISTIC``.
        max_env_steps: safety cap on total env steps (an error if hit, so a policy
            that never finishes an episode cannot hang evaluation).
        stop_on_success: end an episode at its first success (robomimic's rollouts do:
            robosuite tasks never terminate by themselves, so a solved episode would run
            on to the horizon); unbatched envs only. Its return counts to that step.

    Yields:
        :class:`Episode` s, in the order they finish.
    """
    if len(env.batch_size) > 1:
        raise ValueError(f"run_episodes expects an env with at most one batch dim, got batch_size={env.batch_size}")
    unbatched = len(env.batch_size) == 0
    if stop_on_success and not unbatched:
        raise ValueError(f"run_episodes: stop_on_success needs an unbatched env, got batch_size={env.batch_size}; "
                         "make the env without num_envs")
    B = 1 if unbatched else env.batch_size[0]
    quota = [episodes // B + (i < episodes % B) for i in range(B)]
    done_count = [0] * B
    ret = torch.zeros(B)
    length = [0] * B
    success = torch.zeros(B, dtype=torch.bool)
    steps: list[list[TensorDictBase]] = [[] for _ in range(B)]
    frames: list = []
    rendered = 0
    total, cap = 0, max_env_steps
    mode = ExplorationType.DETERMINISTIC if deterministic else ExplorationType.RANDOM
    with set_exploration_type(mode), torch.no_grad():
        td = env.reset()
        while sum(done_count) < episodes:
            td = policy(td)
            td, td_next = env.step_and_maybe_reset(td)
            nxt = td.get("next")
            ret += nxt.get("reward").reshape(B).float()
            success |= nxt.get("success").reshape(B) if "success" in nxt.keys() else False
            done = nxt.get("done").reshape(B)
            if stop_on_success and bool(success[0]) and not bool(done[0]):
                done = torch.ones_like(done)
                td_next = env.reset()  # unbatched: the episode ends here, the next starts fresh
            if render and rendered < render:
                frames.append(env.render_frame())
            for i in range(B):
                if done_count[i] >= quota[i]:
                    continue
                length[i] += 1
                if keep_steps:
                    steps[i].append((td if unbatched else td[i]).clone())
                if done[i]:
                    ep = Episode(float(ret[i]), length[i], bool(success[i]))
                    if keep_steps:
                        ep.steps = torch.stack(steps[i])
                    if i == 0 and render and rendered < render:
                        ep.frames, frames = frames, []
                        rendered += 1
                    done_count[i] += 1
                    yield ep
                    ret[i], length[i], success[i], steps[i] = 0.0, 0, False, []
            total += B
            if cap is not None and total >= cap:
                raise RuntimeError(
                    f"run_episodes hit max_env_steps={cap} with {sum(done_count)}/{episodes} episodes done: "
                    "the policy never ends its episodes; check the env's max_steps/horizon"
                )
            td = td_next
