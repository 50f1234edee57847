"""``make_env(spec, **options)``: one entry point for every environment family.

A spec is ``"<family>:<name>"``. Families are registered lazily by module path, so
importing :mod:`robozoo.envs` does not import robosuite (seconds of numba compilation)
unless a robosuite task is asked for.
"""

from __future__ import annotations

import importlib
import inspect
from typing import Any, Callable

from .base import EnvOptionError

__all__ = ["make_env", "FAMILIES", "ZOO_TASKS", "parse_spec"]

#: robozoo's own tasks, ``zoo:<task>``: task name -> "module:factory" (one line per task).
ZOO_TASKS: dict[str, str] = {
    "reach-2dof": "robozoo.envs.zoo_arm:ZooReachEnv",
    "reach-3dof": "robozoo.envs.zoo_arm:ZooReachEnv",
    "reach-4dof": "robozoo.envs.zoo_arm:ZooReachEnv",
    "kinova-reach": "robozoo.envs.kinova:KinovaReachEnv",
    "place-2d": "robozoo.envs.zoo_arm:ZooPlaceEnv",
    "tabletop": "robozoo.envs.tabletop:TabletopEnv",
}

#: family prefix -> "module:factory", or a table task name -> "module:factory". Each factory
#: is ``factory(name, **options)`` (a function, or an env class whose ``__init__`` takes the
#: name and keyword-only options).
FAMILIES: dict[str, str | dict[str, str]] = {
    "zoo": ZOO_TASKS,
    "dmc": "robozoo.envs.dmc:DMCEnv",
    "robosuite": "robozoo.envs.robosuite_env:make_robosuite_env",
    "twin": "robozoo.hardware.env:make_twin_env",  # the Braccio's MuJoCo twin behind the real driver
    "real": {"braccio": "robozoo.hardware.env:make_real_env",  # the Braccio on a serial port
             "kinova": "robozoo.hardware.kinova_env:make_kinova_env"},  # the Gen3 on its network
}

_EXAMPLES = "'zoo:reach-2dof', 'dmc:reacher-easy', 'robosuite:Lift'"


def parse_spec(spec: str) -> tuple[str, str]:
    """Split ``"family:name"``; raise :class:`EnvOptionError` naming the valid families.

    >>> parse_spec("dmc:reacher-easy")
    ('dmc', 'reacher-easy')
    """
    if not isinstance(spec, str):
        raise EnvOptionError(f"env spec must be a string like {_EXAMPLES}, got {spec!r}")
    family, sep, name = spec.partition(":")
    if not sep or family not in FAMILIES or not name:
        raise EnvOptionError(
            f"unknown env spec {spec!r}: expected '<family>:<name>' with family one of "
            f"{sorted(FAMILIES)}, e.g. {_EXAMPLES}"
        )
    return family, name


def _factory(family: str, name: str) -> Callable[..., Any]:
    entry = FAMILIES[family]
    if isinstance(entry, dict):  # a family of separate tasks: dispatch on the task name
        if name not in entry:
            valid = [f"{family}:{task}" for task in entry]
            raise EnvOptionError(f"unknown {family} task {name!r}: valid {family} tasks are {valid}")
        entry = entry[name]
    module, _, attr = entry.partition(":")
    return getattr(importlib.import_module(module), attr)


def make_env(spec: str, **options: Any):
    """Build a TorchRL env from a spec string.

    Args:
        spec: ``"zoo:<task>"`` (a :data:`ZOO_TASKS` entry), ``"dmc:<domain>-<task>"`` or
            ``"robosuite:<Env>"``.
        **options: family options (see each factory's docstring). Unknown options raise
            :class:`EnvOptionError` listing the valid ones. ``num_envs=K`` works for every
            family: natively batched families (the zoo arms, dm_control) step K copies in
            one call; the others are stacked in a :class:`torchrl.envs.SerialEnv` of K envs.

    Returns:
        a :class:`robozoo.envs.base.RobozooEnv` (a ``torchrl.envs.EnvBase``), or a
        ``SerialEnv`` carrying the same metadata attributes.

    >>> env = make_env("zoo:reach-2dof", num_envs=4)
    >>> tuple(env.batch_size)
    (4,)
    """
    family, name = parse_spec(spec)
    factory = _factory(family, name)
    # An env class: read __init__ (TorchRL's metaclass __call__ hides the signature).
    params = inspect.signature(factory.__init__ if isinstance(factory, type) else factory).parameters
    valid = [p for p in params if p != "name" and params[p].kind is inspect.Parameter.KEYWORD_ONLY]
    native_batch = "num_envs" in valid
    unknown = sorted(set(options) - set(valid) - {"num_envs"})
    if unknown:
        scope = spec if isinstance(FAMILIES[family], dict) else f"{family}:"  # per task where tasks differ
        raise EnvOptionError(
            f"unknown option(s) {unknown} for {spec!r}: valid options for {scope!r} envs are "
            f"{sorted(set(valid) | {'num_envs'})}"
        )
    _check_device(options.get("device", "cpu"))
    if native_batch:
        return factory(name, **options)
    rest = {k: v for k, v in options.items() if k != "num_envs"}
    num_envs = options.get("num_envs")
    if num_envs is None:  # unbatched: the factory takes no num_envs
        return factory(name, **rest)
    if not isinstance(num_envs, int) or num_envs < 1:
        raise EnvOptionError(f"num_envs must be a positive int or None (unbatched), got {num_envs!r}")
    return _serial(factory, name, num_envs, rest)


def _check_device(device: Any) -> None:
    """A device that exists here, or an EnvOptionError naming it and the fix."""
    import torch

    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError) as err:
        raise EnvOptionError(f"device {device!r} is not a torch device ({err}); use e.g. device='cpu'") from err
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise EnvOptionError(f"device {device!r} was asked for but this machine has no CUDA device; use device='cpu'")


def _serial(factory: Callable[..., Any], name: str, num_envs: int, options: dict[str, Any]):
    """``num_envs`` envs in one SerialEnv, with the first env's metadata attributes."""
    from torchrl.envs import SerialEnv

    envs = [factory(name, **options) for _ in range(num_envs)]
    batched = SerialEnv(num_envs, [(lambda e=e: e) for e in envs])
    first = envs[0]
    for attr in ("spec", "has_success", "language", "subtask_names", "object_names", "arm_names"):
        setattr(batched, attr, getattr(first, attr))
    batched.options = dict(options, num_envs=num_envs)
    batched.env_args, batched.dataset_meta = first.env_args, first.dataset_meta
    batched.render_frame = first.render_frame
    return batched
