"""Demo collection: run a (scripted) policy and keep its episodes in the in-memory format."""

from __future__ import annotations

from pathlib import Path
from typing import Callable

from tensordict import TensorDictBase
from torchrl.envs import EnvBase

from .experts import make_expert
from .rollout import run_episodes

__all__ = ["collect_demos", "prior_demos"]


def collect_demos(
    env: EnvBase,
    policy: Callable[[TensorDictBase], TensorDictBase],
    n: int,
    *,
    only_success: bool = True,
    max_attempts: int | None = None,
) -> list[TensorDictBase]:
    """Collect ``n`` episodes of ``policy`` as TensorDicts of batch ``[T]``.

    Args:
        env: a robozoo env (batched envs collect in parallel).
        policy: writes ``action`` (e.g. :func:`robozoo.collectors.make_expert`'s expert).
        n: number of demos to return.
        only_success: keep only successful episodes (MimicGen's filter), as data
            generation does.
        max_attempts: give up after this many episodes (default ``4 * n``) with an error
            that reports the success rate seen, instead of looping forever.

    Returns:
        a list of ``n`` episodes in the in-memory episode format (docs/ARCHITECTURE.md).

    >>> from robozoo.envs import make_env
    >>> from robozoo.collectors import make_expert
    >>> env = make_env("zoo:reach-2dof", num_envs=4)
    >>> demos = collect_demos(env, make_expert(env), 3)
    >>> len(demos), bool(demos[0]["next", "success"][-1])
    (3, True)
    """
    max_attempts = 4 * n if max_attempts is None else max_attempts
    kept: list[TensorDictBase] = []
    tried = 0
    for ep in run_episodes(env, policy, max_attempts, keep_steps=True):
        tried += 1
        if ep.success or not only_success:
            kept.append(ep.steps)
            if len(kept) == n:
                return kept
    spec = getattr(env, "spec", env)
    if only_success and not getattr(env, "has_success", True):
        fix = f"{spec} has no success signal, so no episode counts as one: pass only_success=False to keep them all"
    else:
        fix = "raise max_attempts or check the expert"
    raise RuntimeError(f"collect_demos kept {len(kept)}/{n} demos after {tried} episodes on {spec} "
                       f"(success rate {len(kept) / max(tried, 1):.0%}): {fix}")


def prior_demos(demos: str, make_task: Callable[[], EnvBase], out_dir: str | Path, *, seed: int = 0,
                name: str = "prior.hdf5") -> tuple[list[TensorDictBase], Path]:
    """A recipe's prior data: ``demos`` scripted expert demos (written once to ``out_dir/name``) or an HDF5 file.

    Args:
        demos: a number of scripted demos to generate (``"100"``) or the path of a robomimic /
            MimicGen / robozoo HDF5 file (validated by :func:`robozoo.replay.read_demos`).
        make_task: builds the task env the expert runs in (the recipe's own task options).
        out_dir: the run folder; a resumed run finds its generated file there and reuses it.
        seed: the demo env is seeded ``seed + 10_000``: other episodes than training and evaluation.

    Returns:
        ``(episodes, path)``: the episodes in the in-memory format and the file they came from.
    """
    from ..replay import read_demos, write_demos  # replay does not import collectors; keep it that way

    if demos.isdigit():
        path = Path(out_dir) / name
        if not path.exists():
            env = make_task()
            env.set_seed(seed + 10_000)
            write_demos(path, collect_demos(env, make_expert(env), int(demos)), env.dataset_meta())
    else:
        path = Path(demos)
        if not path.is_file():
            raise FileNotFoundError(f"--demos {demos!r} is neither a number of scripted demos nor an existing HDF5 file")
    episodes, _ = read_demos(path)
    return episodes, path
